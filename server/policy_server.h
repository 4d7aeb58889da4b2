// PolicyServer: one serving process's parts wired together: the
// ModelManager with the served model versions (one fixed PolicyModel, or a
// model repository it reloads: server/model_manager.h), each with its own
// decoder, BatchScheduler and ModelRunner, the PolicyService, and the
// grpc::Server (TLS or mTLS when configured) with the standard health service
// and, when on, reflection, plus the metrics Registry and, when metrics_address
// is set, the HTTP side port
// (/metrics, /healthz, /readyz = serving()).
// Lifecycle: Start() (models loaded, listening, health NOT_SERVING) ->
// Warmup() (SERVING; the repository is polled from then on) -> Drain()
// (NOT_SERVING, new calls UNAVAILABLE, in-flight calls answered,
// schedulers stopped). While a batch has been in
// the model longer than stall_timeout_ms the server reports NOT_SERVING too
// (StallWatchdog), and SERVING again once the batch returns.
// Thread-safety: Drain() may be called from any thread, once; the rest from
// the owning thread.
#ifndef GCVLA_SERVER_POLICY_SERVER_H_
#define GCVLA_SERVER_POLICY_SERVER_H_

#include <grpcpp/grpcpp.h>

#include <memory>
#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "metrics/metrics_http_server.h"
#include "metrics/registry.h"
#include "models/policy_model.h"
#include "scheduler/batch_scheduler.h"
#include "server/act_task.h"
#include "server/model_manager.h"
#include "server/model_runner.h"
#include "server/policy_service.h"
#include "server/request_decoder.h"
#include "server/rollout_log.h"
#include "server/server_metrics.h"
#include "server/stall_watchdog.h"

namespace gcvla {

class PolicyServer {
 public:
  struct Options {
    // host:port; port 0 picks a free one (see port()).
    std::string listen_address = "127.0.0.1:50051";
    BatchScheduler<ActTask>::Options batching;
    RequestLimits limits;
    // Largest request or response message, in bytes; at least 1. Three
    // 224x224 JPEGs are ~50 KB, three raw 640x480 RGB8 frames 2.8 MB.
    int max_message_bytes = 4 << 20;
    // Concurrent calls (streams) one HTTP/2 connection may carry; at least 1.
    int max_concurrent_streams = 64;
    // A connection without calls for this long is closed; at least 1.
    int64_t max_connection_idle_ms = 5 * 60 * 1000;
    // Connections are closed (GOAWAY) this old, after max_connection_age
    // _grace_ms for their calls to finish, so clients spread over replicas
    // again; 0: never.
    int64_t max_connection_age_ms = 60 * 60 * 1000;
    int64_t max_connection_age_grace_ms = 5 * 60 * 1000;
    // Most requests decoded at once (PolicyService::Options).
    int max_concurrent_decodes = 4;
    // A batch in the model longer than this marks the server stalled:
    // NOT_SERVING on health and /readyz, gcvla_model_stalled 1, one log
    // line, until the batch returns. 0: no watchdog.
    int64_t stall_timeout_ms = 30000;
    // host:port of the HTTP side port; port 0 picks a free one (see
    // metrics_port()); empty serves no HTTP.
    std::string metrics_address;
    // One stderr line per answered request (errors are always logged).
    bool access_log = false;
    // Transport security and bearer tokens (docs/SECURITY.md), read at
    // Start(): a bad file fails Start() naming the field and the path.
    // PEM certificate chain and its key, both or neither; neither:
    // plaintext. With tls_client_ca_file too, clients must present a
    // certificate that CA signed (mTLS).
    std::string tls_cert_file;
    std::string tls_key_file;
    std::string tls_client_ca_file;
    // One `<token> <role>[,<role>...]` per line (server/auth_tokens.h); set,
    // every gcvla.v1.PolicyService call needs a bearer token. Health, and
    // reflection when on, need none.
    std::string auth_token_file;
    // One hex HMAC-SHA256 key per line (server/episode_state_keys.h): the
    // first signs EpisodeStates, all verify. Empty: states carry a sha256
    // checksum only, so a client may edit its own (docs/SECURITY.md).
    std::string state_key_file;
    // gRPC server reflection; unset: on without auth_token_file, off with
    // it (reflection lists every method to anyone who can connect).
    std::optional<bool> reflection;
    // Stage 4 (server/rollout_log.h): set, one record per computed request
    // and per ReportOutcome call goes to shards in this directory.
    std::string rollout_log_dir;
    // > 0 (needs rollout_log_dir): collection mode, every request samples
    // its residual latent z = mu + rollout_sigma * eps instead of the
    // value-guided selection (ActOptions::latent_sigma).
    float rollout_sigma = 0.f;
    // The model repository (server/model_repository.h) for Start() with a
    // loader; unused by Start() with a fixed model.
    std::string model_repository;
    VersionPolicy version_policy;  // for models without a version_policy file
    std::string default_model;     // empty: the only model
    // How often the repository is scanned for new and removed versions;
    // zero: only at start and on ReloadModels.
    absl::Duration repository_poll_interval = absl::Seconds(5);
    // A retired version is unloaded once it has had no request for
    // retired_idle, or retired_retention after it retired, whichever comes
    // first; a step of its episodes is FAILED_PRECONDITION after that.
    absl::Duration retired_idle = absl::Seconds(60);
    absl::Duration retired_retention = absl::Minutes(30);
    bool reflection_enabled() const {
      return reflection.value_or(auth_token_file.empty());
    }
  };

  // Serves `model` alone, as version 1 of its config's name.
  static absl::StatusOr<std::unique_ptr<PolicyServer>> Start(
      const Options& options, std::unique_ptr<PolicyModel> model);
  // Serves options.model_repository, loading each version with `loader`;
  // fails when the repository cannot be read or its default model has no
  // version that loads.
  static absl::StatusOr<std::unique_ptr<PolicyServer>> Start(
      const Options& options, ModelManager::Loader loader);
  ~PolicyServer();

  // Runs every loaded version on synthetic batches, then reports SERVING
  // and starts polling the repository.
  absl::Status Warmup();
  // NOT_SERVING, refuse new work (UNAVAILABLE), stop the scheduler (queued
  // requests run), keep answering late calls UNAVAILABLE until none has
  // arrived for 100 ms, then shut gRPC down; all within `grace`, after
  // which open calls are cancelled. Idempotent.
  void Drain(absl::Duration grace);
  // Blocks until the grpc::Server has shut down (after Drain()).
  void Wait();

  int port() const { return port_; }
  const ModelManager& models() const { return *models_; }
  // Scans the repository now (ReloadModels); FAILED_PRECONDITION for a
  // fixed model.
  absl::Status Reload() { return models_->Reload(true, true); }
  // One sentence for the start-up log: how episode states are protected.
  const std::string& episode_state_description() const {
    return state_description_;
  }
  // Warmed up, not draining and not stalled.
  bool serving() const;
  bool stalled() const { return stalled_; }
  // Requests waiting for a batch.
  size_t queue_depth() const { return models_->queue_depth(); }
  // Every request the scheduler accepted, ran and rejected so far; after
  // Drain(), accepted == tasks_run + rejected_* (nothing left queued).
  BatchScheduler<ActTask>::Stats scheduler_stats() const {
    return models_->scheduler_stats();
  }
  // The HTTP side port; 0 when metrics_address is empty.
  int metrics_port() const { return http_ ? http_->port() : 0; }
  // What GET /metrics answers: every series, the queue depth sampled now.
  std::string MetricsText() const;

 private:
  PolicyServer() = default;
  // Everything but the models; `add_models` fills models_ before the
  // service starts.
  static absl::StatusOr<std::unique_ptr<PolicyServer>> StartWith(
      const Options& options, ModelManager::Loader loader,
      const std::string& rollout_fingerprint,
      const std::function<absl::Status(ModelManager&)>& add_models);
  // Sets health and serving() from warmed_, drained_ and stalled_.
  void UpdateHealth();
  void OnStallChange(bool stalled, absl::Duration running);
  absl::Status StartGrpc();

  Options options_;
  metrics::Registry registry_;
  std::unique_ptr<ServerMetrics> metrics_;
  std::unique_ptr<RolloutLog> rollout_log_;
  std::unique_ptr<ModelManager> models_;
  std::string state_description_;
  std::unique_ptr<PolicyService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<metrics::MetricsHttpServer> http_;
  int port_ = 0;
  std::atomic<bool> warmed_{false};
  std::atomic<bool> drained_{false};
  std::atomic<bool> stalled_{false};
  absl::Mutex health_mu_;  // orders UpdateHealth()'s updates
  std::atomic<bool> serving_{false};
  // Last: stopped first, as its callback reads the parts above.
  std::unique_ptr<StallWatchdog> watchdog_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_POLICY_SERVER_H_
