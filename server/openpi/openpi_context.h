// OpenpiContext: what every openpi websocket session shares with the front
// door that made it: the options, the server parts it calls, the
// observation decoder, the connection counts, the drain flag and the
// registry of live sessions Drain() reaches. Owned by OpenpiFrontDoor,
// which outlives its sessions; thread-safe (atomics, and mu for the
// registry).
#ifndef GCVLA_SERVER_OPENPI_OPENPI_CONTEXT_H_
#define GCVLA_SERVER_OPENPI_OPENPI_CONTEXT_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>

#include "absl/container/flat_hash_map.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "server/auth_tokens.h"
#include "server/model_manager.h"
#include "server/openpi/observation_decoder.h"
#include "server/policy_service.h"
#include "server/server_metrics.h"

namespace gcvla::openpi {

struct OpenpiContext {
  // From OpenpiFrontDoor::Options.
  int64_t max_message_bytes = 0;
  int max_connections = 0;
  absl::Duration request_timeout;
  absl::Duration handshake_timeout;
  absl::Duration idle_timeout;  // InfiniteDuration: never
  // The server's parts; none owned.
  PolicyService* service = nullptr;
  const ModelManager* models = nullptr;
  ServerMetrics* metrics = nullptr;
  std::shared_ptr<const AuthTokens> auth_tokens;  // null: no tokens
  std::function<bool()> serving;                  // GET /healthz
  std::optional<ObservationDecoder> decoder;
  std::string episode_prefix;  // "openpi-<16 hex>-"
  std::atomic<int64_t> episodes{0};
  std::atomic<int> sessions{0};  // live TCP connections
  std::atomic<bool> draining{false};

  // A fresh default episode id: episode_prefix + a counter.
  std::string NewEpisodeId() {
    return episode_prefix + std::to_string(episodes.fetch_add(1) + 1);
  }

  // Live sessions, by id, each with what asks it to drain (posted to its
  // strand). Sessions add themselves when they start and remove themselves
  // when they end.
  absl::Mutex mu;
  absl::CondVar ended;  // signalled as each session ends
  absl::flat_hash_map<int64_t, std::function<void()>> drain_hooks
      ABSL_GUARDED_BY(mu);
  int64_t next_session_id ABSL_GUARDED_BY(mu) = 0;
};

}  // namespace gcvla::openpi

#endif  // GCVLA_SERVER_OPENPI_OPENPI_CONTEXT_H_
