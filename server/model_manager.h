// ModelManager: the models a server serves, each in versions; the owner that
// composes the parts (each file says the rules it keeps): the table of
// versions under one lock (model_table.h), the version lifecycle
// (model_lifecycle.h), routing episode -> version (model_router.h), the
// per-model metrics (model_metrics_publisher.h) and the maintenance thread
// (model_maintenance.h). Thread-safety: Route, Info, List, PublishMetrics,
// RequestReload and the aggregates from any thread at any time; Reload and
// UnloadRetired are serialized with each other; AddFixed, Warmup before
// serving; Stop once, from any thread.
#ifndef GCVLA_SERVER_MODEL_MANAGER_H_
#define GCVLA_SERVER_MODEL_MANAGER_H_

#include <atomic>
#include <cstddef>
#include <memory>
#include <string>
#include <thread>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "gcvla/v1/policy.pb.h"
#include "models/policy_model.h"
#include "server/model_lifecycle.h"
#include "server/model_maintenance.h"
#include "server/model_metrics_publisher.h"
#include "server/model_router.h"
#include "server/model_table.h"
#include "server/parsed_episode_state.h"
#include "server/served_version.h"

namespace gcvla {

class ModelManager {
 public:
  using Loader = ModelLifecycle::Loader;
  using RepositoryOptions = ModelLifecycle::RepositoryOptions;
  using Options = ModelLifecycle::Options;
  using Routing = ModelRouter::Routing;
  using ReloadDone = ModelMaintenance::ReloadDone;

  ModelManager(const Options& options, Loader loader);
  ~ModelManager();  // Stop()s

  // The version lifecycle: ModelLifecycle.
  absl::Status AddFixed(std::unique_ptr<PolicyModel> model) {
    return lifecycle_.AddFixed(std::move(model));
  }
  absl::Status Reload(bool warm, bool retry_failed) {
    return lifecycle_.Reload(warm, retry_failed);
  }
  absl::Status Warmup() { return lifecycle_.Warmup(); }
  void UnloadRetired(absl::Time now) { lifecycle_.UnloadRetired(now); }

  // What ReloadModels calls: a hot Reload(warm, retry_failed) on the
  // maintenance thread (ModelMaintenance::RequestReload);
  // FAILED_PRECONDITION at once without a repository.
  void RequestReload(ReloadDone done);
  size_t pending_reloads() const { return maintenance_.pending_reloads(); }
  // Polls the repository every repository.poll_interval (zero: never) and
  // unloads retired versions; on its own thread until Stop().
  void StartMaintenance() { maintenance_.Start(); }
  // So tests can tell which thread ran a reload.
  std::thread::id maintenance_thread_id() const {
    return maintenance_.thread_id();
  }
  // Stops the maintenance thread, then every version's queue (queued
  // requests run). Idempotent.
  void Stop();

  // Routing: ModelRouter.
  absl::StatusOr<Routing> Route(const v1::ModelSpec& spec,
                                const ParsedEpisodeState& state,
                                const std::string& episode_id) const {
    return router_.Route(spec, state, episode_id);
  }
  absl::StatusOr<v1::ModelInfo> Info(const v1::ModelSpec& spec) const {
    return router_.Info(spec);
  }
  v1::ListModelsResponse List() const { return table_.List(); }

  bool has_repository() const { return lifecycle_.has_repository(); }
  const RequestLimits& limits() const { return limits_; }

  // Metrics: ModelMetricsPublisher.
  size_t queue_depth() const { return publisher_.queue_depth(); }
  absl::Time oldest_in_flight_batch_start() const {
    return publisher_.oldest_in_flight_batch_start();
  }
  ActScheduler::Stats scheduler_stats() const {
    return publisher_.scheduler_stats();
  }
  void PublishMetrics() const { publisher_.PublishMetrics(); }

 private:
  const RequestLimits limits_;
  ModelTable table_;
  ModelLifecycle lifecycle_;
  ModelRouter router_;
  ModelMetricsPublisher publisher_;
  // Last: its thread, which calls lifecycle_, is joined first.
  ModelMaintenance maintenance_;
  std::atomic<bool> stopped_{false};
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_MODEL_MANAGER_H_
