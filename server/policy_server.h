// PolicyServer: one serving process's parts wired together: the
// ModelManager with the served model versions (one fixed PolicyModel, or a
// model repository it reloads: server/model_manager.h), each with its own
// decoder, ModelRunner and queue in the server's one ActScheduler (which
// PolicyServer owns, with its worker pool), the PolicyService, and the
// grpc::Server (TLS or mTLS when configured) with the standard health service
// and, when on, reflection, plus the metrics Registry and, when metrics_address
// is set, the HTTP side port
// (/metrics, /healthz, /readyz = serving()).
// Lifecycle: Start() (models loaded, listening, health NOT_SERVING) ->
// Warmup() (SERVING; the repository is polled from then on) -> Drain()
// (NOT_SERVING, new calls UNAVAILABLE, in-flight calls answered,
// schedulers stopped). With Options::openpi, the openpi websocket front
// door (server/openpi/openpi_front_door.h) serves on its own port too. While a
// batch has been in the model longer than stall_timeout_ms the server reports
// NOT_SERVING too (StallWatchdog), and SERVING again once the batch returns.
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
#include "server/act_task.h"
#include "server/grpc_transport.h"
#include "server/model_manager.h"
#include "server/model_runner.h"
#include "server/openpi/openpi_front_door.h"
#include "server/policy_service.h"
#include "server/request_decoder.h"
#include "server/rollout_log.h"
#include "server/server_metrics.h"
#include "server/server_security.h"
#include "server/stall_watchdog.h"

namespace gcvla {

class PolicyServer {
 public:
  // Whether the server reports itself healthy, and where it says so.
  struct HealthOptions {
    // host:port of the HTTP side port (/metrics, /healthz, /readyz); port 0
    // picks a free one (see metrics_port()); empty serves no HTTP.
    std::string metrics_address;
    // A batch in the model longer than this marks the server stalled:
    // NOT_SERVING on health and /readyz, gcvla_model_stalled 1, one log
    // line, until the batch returns. 0: no watchdog. At least 0.
    int64_t stall_timeout_ms = 30000;
  };

  // One group per room, each passed whole to the part that uses it; a
  // flag of gcvla_server sets one field of one group.
  struct Options {
    TransportOptions transport;  // the gRPC port (server/grpc_transport.h)
    // TLS, tokens, state keys, reflection, read at Start(): a bad file
    // fails Start() naming the field and the path.
    SecurityOptions security;
    // The model repository, for Start() with a loader; Start() with a
    // fixed model uses only its retirement settings (none apply).
    ModelManager::RepositoryOptions repository;
    // The one scheduler: its workers, each level's queue policy and the
    // tenants' bounds (Start() adds each token file tenant's weight).
    ActScheduler::Options scheduling;
    // Every version's queue (a model's settings file overrides it).
    ActScheduler::QueueOptions batching;
    RequestLimits limits;  // every version's decoder
    PolicyService::Options service;
    // Stage 4 (server/rollout_log.h): with a directory, one record per
    // computed request and per ReportOutcome call; fingerprint is set here.
    RolloutLog::Options rollout;
    HealthOptions health;
    // The openpi websocket front door (server/openpi/): off with an empty
    // listen_address. Its idle timeout is service.stream_idle_timeout_ms;
    // its TLS and tokens are security's.
    openpi::OpenpiFrontDoor::Options openpi;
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
  // For tests that drive the lifecycle (UnloadRetired at a chosen time).
  ModelManager& models() { return *models_; }
  // Scans the repository now, on this thread, as ReloadModels does on the
  // maintenance thread; FAILED_PRECONDITION for a fixed model.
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
  ActScheduler::Stats scheduler_stats() const {
    return models_->scheduler_stats();
  }
  // The scheduler's worker threads (--num_workers, 0 resolved).
  int num_workers() const { return scheduler_->num_workers(); }
  // The openpi websocket port; 0 when openpi.listen_address is empty.
  int openpi_port() const { return openpi_ ? openpi_->port() : 0; }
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
  // INVALID_ARGUMENT naming the first field of a group out of range.
  static absl::Status Validate(const Options& options);
  // The stall watchdog and the HTTP side port, per options_.health.
  absl::Status StartHealthReporting();
  // Sets health and serving() from warmed_, drained_ and stalled_.
  void UpdateHealth();
  void OnStallChange(bool stalled, absl::Duration running);
  absl::Status StartGrpc(const ServerSecurity& security);
  absl::Status StartOpenpi(const ServerSecurity& security);

  Options options_;
  metrics::Registry registry_;
  std::unique_ptr<ServerMetrics> metrics_;
  std::unique_ptr<RolloutLog> rollout_log_;
  // Before models_: its queues (in the versions) go first.
  std::unique_ptr<ActScheduler> scheduler_;
  std::unique_ptr<ModelManager> models_;
  std::string state_description_;
  std::unique_ptr<PolicyService> service_;
  // After service_ (goes first); stopped in Drain() once the schedulers
  // have answered every observation it submitted.
  std::unique_ptr<openpi::OpenpiFrontDoor> openpi_;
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
