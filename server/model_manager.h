// ModelManager: the models a server serves, each in versions, and their
// lifecycle. Either one fixed model (--model_dir, the embedded default:
// AddFixed) or a model repository (server/model_repository.h: Reload):
//   LOADING -> WARMING -> SERVING -> RETIRED -> unloaded
//                 \-> FAILED (reason kept; the versions serving stay)
// A reload scans the repository, verifies, loads and warms the versions the
// model's VersionPolicy selects off the serving path, then switches them
// in under one lock: from then on new episodes start on the newest serving
// version. A version the policy no longer selects is RETIRED: it takes no
// new episodes but continues those whose EpisodeState names its
// fingerprint, until it has had no request for `retired_idle` (or has been
// retired for `retired_retention`), and is unloaded once no request routed
// to it is left (a request holds its ServedVersion). Unloading takes a
// version out of List(), Route() and /metrics in one locked step; its
// weights are freed after that, outside the lock. A version that fails
// is FAILED and the policy is applied again without it, so the version
// that served before keeps serving. The maintenance thread (StartMaintenance)
// owns the lifecycle after start-up: it polls the repository, runs the
// reloads ReloadModels asks for (RequestReload: requests made while one
// runs share the next one) and unloads retired versions. A model entry is
// created, with its metric series, in one locked step of a reload; it is
// erased, and its series removed from /metrics, only once the model has
// left the repository and its last version is unloaded.
// A version counts as used (Touch) only by a request whose episode state
// verified (the caller Touch()es after the decoder accepted it), never by
// what an unverified blob names, so forged states cannot keep a retired
// version loaded.
// Thread-safety: Route, Info, List, PublishMetrics, RequestReload and the
// aggregates may be called from any thread at any time; Reload and
// UnloadRetired are serialized with each other (the lifecycle lock);
// AddFixed, Warmup before serving; Stop once, from any thread.
#ifndef GCVLA_SERVER_MODEL_MANAGER_H_
#define GCVLA_SERVER_MODEL_MANAGER_H_

#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "gcvla/v1/policy.pb.h"
#include "models/policy_model.h"
#include "models/precision.h"
#include "server/model_repository.h"
#include "server/parsed_episode_state.h"
#include "server/served_version.h"
#include "server/server_metrics.h"

namespace gcvla {

class ModelManager {
 public:
  // Loads and verifies the package in a version's directory, in
  // `precision`: the one the model's batching.json names, or nullopt for the
  // server's own (gcvla_server --precision).
  using Loader = std::function<absl::StatusOr<std::unique_ptr<PolicyModel>>(
      const std::string& dir, std::optional<Precision> precision)>;

  // What gcvla_server's repository flags set.
  struct RepositoryOptions {
    // Empty: a fixed model (AddFixed), no reloads.
    std::string directory;
    // For models without a version_policy file.
    VersionPolicy default_policy;
    // The model a request without a name gets; empty: the only model, and
    // with several, every request must name one.
    std::string default_model;
    // How often the maintenance thread scans the repository for new and
    // removed versions; zero: only at start and on ReloadModels.
    absl::Duration poll_interval = absl::Seconds(5);
    // A retired version is unloaded once it has had no request for
    // retired_idle, or retired_retention after it retired, whichever comes
    // first; a step of its episodes is FAILED_PRECONDITION after that.
    absl::Duration retired_idle = absl::Seconds(60);
    absl::Duration retired_retention = absl::Minutes(30);

    // INVALID_ARGUMENT naming a negative duration.
    absl::Status Validate() const;
  };

  struct Options {
    RepositoryOptions repository;
    // Every version's queue, limits and keys; runner.series is set per
    // model here.
    ServedVersion::Options version;
    ServerMetrics* metrics = nullptr;  // not owned; required
  };

  ModelManager(const Options& options, Loader loader);
  ~ModelManager();  // Stop()s

  // The fixed model, as version 1 of `model.config().name`, SERVING (its
  // warm-up runs in Warmup()).
  absl::Status AddFixed(std::unique_ptr<PolicyModel> model);
  // Scans the repository and applies every model's policy (see above).
  // `warm`: load, warm and switch in (hot reload); false (start-up): switch
  // in what loaded and leave its warm-up to Warmup(). `retry_failed`: try
  // FAILED versions again even if their files did not change. Fails only when
  // the repository cannot be scanned (NOT_FOUND / INVALID_ARGUMENT) or, at
  // start-up, when a model named by default_model is missing or has no
  // version that loads.
  absl::Status Reload(bool warm, bool retry_failed);
  // Runs the warm-up of every loaded version not warmed yet (start-up).
  absl::Status Warmup();
  // What ReloadModels calls. Asks the maintenance thread for a Reload(warm,
  // retry_failed); `done` runs on that thread with its status once a
  // reload that began after this call has finished (requests made while
  // one runs share the next one: retries coalesce). At once, on this
  // thread: FAILED_PRECONDITION without a repository, UNAVAILABLE before
  // StartMaintenance or after Stop. `done` must not block.
  using ReloadDone = std::function<void(const absl::Status&)>;
  void RequestReload(ReloadDone done);
  // Reload requests waiting for the next reload to begin.
  size_t pending_reloads() const;

  // Where Route() sends a request.
  struct Routing {
    std::shared_ptr<ServedVersion> version;
    // Not OK when the request's state names no loaded version: the answer
    // (FAILED_PRECONDITION, naming the version serving now) once the state
    // verifies under `version`'s codec; a state that does not verify is
    // refused as edited or forged instead.
    absl::Status state_gone;
  };
  // The version a request runs on: the version its EpisodeState names
  // (`state` non-empty and well formed; the fingerprint it names, NOT
  // verified: the routed version's codec verifies it), else (an episode
  // start, or a malformed state, which that version's decoder refuses) the
  // one `spec` names, else
  // the model's newest serving version. INVALID_ARGUMENT "episode_id: ..."
  // for an id that is empty or over max_episode_id_bytes, checked first.
  // NOT_FOUND "model.name: ..." / "model.version: ..." for a model or
  // version not served; FAILED_PRECONDITION for a state naming no loaded
  // version while the model has no serving version, or for a version that
  // takes no new episodes; INVALID_ARGUMENT for a bad spec or a spec that
  // contradicts the state; UNAVAILABLE when the model has no serving
  // version. Runs no HMAC and marks nothing used: the caller does both
  // after admission (PolicyService::Submit).
  absl::StatusOr<Routing> Route(const v1::ModelSpec& spec,
                                const ParsedEpisodeState& state,
                                const std::string& episode_id) const;
  absl::StatusOr<v1::ModelInfo> Info(const v1::ModelSpec& spec) const;
  v1::ListModelsResponse List() const;

  bool has_repository() const { return !options_.repository.directory.empty(); }
  const RequestLimits& limits() const { return options_.version.limits; }

  // Polls the repository every repository.poll_interval (zero: never) and
  // unloads retired versions; on its own thread until Stop().
  void StartMaintenance();
  // Unloads the retired versions that are idle or past retention and hold
  // no request, and erases (with their series) the models gone from the
  // repository that have no version left; what the maintenance thread
  // does every tick.
  void UnloadRetired(absl::Time now) ABSL_LOCKS_EXCLUDED(reload_mu_);
  // The maintenance thread's id (default-constructed before
  // StartMaintenance), so tests can tell which thread ran a reload.
  std::thread::id maintenance_thread_id() const {
    return maintenance_.get_id();
  }
  // Stops the maintenance thread, then every version's queue (queued requests
  // run). Idempotent.
  void Stop();

  // Over every loaded version (and, for stats, those unloaded before).
  size_t queue_depth() const;
  absl::Time oldest_in_flight_batch_start() const;
  ActScheduler::Stats scheduler_stats() const;
  // Sets the per-model gauges (queue depth, versions by state).
  void PublishMetrics() const;

 private:
  struct VersionEntry {
    v1::ModelVersionState state = v1::MODEL_VERSION_STATE_LOADING;
    std::string reason;
    std::string signature;  // the files it was loaded or failed from
    absl::Time since;
    absl::Time retired_at = absl::InfinitePast();
    std::shared_ptr<ServedVersion> served;  // WARMING, SERVING, RETIRED
    bool warmed = false;                    // its warm-up batches have run
  };
  // Created with its series (never null) in one locked step (EntryLocked).
  struct ModelEntry {
    VersionPolicy policy;
    ModelSeries* series = nullptr;
    // In the repository's last scan (a fixed model always): such an entry
    // is never erased, so a reload working on it finds it whole.
    bool listed = true;
    std::map<int64_t, VersionEntry> versions;
  };
  // What a gone version was, for the error its episodes get.
  struct GoneVersion {
    std::string model;
    int64_t version;
    std::string fingerprint;
  };

  // Loads (and, with `warm`, warms) one version outside the lock; FAILED
  // with the reason on failure.
  void LoadVersion(const std::string& name, int64_t version,
                   const RepositoryVersion& files, bool warm);
  void SetState(const std::string& name, int64_t version,
                v1::ModelVersionState state, const std::string& reason)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Makes the selected loaded versions SERVING and retires the loaded ones
  // not selected.
  void Publish(const std::string& name, const std::vector<int64_t>& selected)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Retires every version of a model gone from the repository.
  void RetireModel(ModelEntry& model, absl::Time now)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Frees a version UnloadRetired took out of the map (and, in the same
  // locked step, out of the listing and /metrics, recorded as gone with
  // its stats kept), hands the heap back and logs "unloaded".
  void Unload(const std::string& name, std::shared_ptr<ServedVersion> served)
      ABSL_LOCKS_EXCLUDED(mu_);
  // The entry of model `name`, created with its series when missing.
  ModelEntry& EntryLocked(const std::string& name)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // The maintenance thread's wake-up condition.
  bool MaintenanceDueLocked() const ABSL_SHARED_LOCKS_REQUIRED(mu_) {
    return stopped_ || !reload_waiters_.empty();
  }
  // One pass of the maintenance thread: the reload asked for or due, then
  // UnloadRetired.
  void MaintenanceStep(std::vector<ReloadDone> waiters, bool poll_due);
  std::string DefaultModelLocked() const ABSL_SHARED_LOCKS_REQUIRED(mu_);
  absl::StatusOr<const ModelEntry*> FindModelLocked(const v1::ModelSpec& spec,
                                                    std::string* name) const
      ABSL_SHARED_LOCKS_REQUIRED(mu_);
  // The version new episodes get: the newest SERVING one.
  static const VersionEntry* NewestServing(const ModelEntry& model);
  static std::string Describe(const std::string& name, const ModelEntry& model);
  absl::StatusOr<std::shared_ptr<ServedVersion>> ForNewEpisode(
      const std::string& name, const ModelEntry& model, int64_t version) const
      ABSL_SHARED_LOCKS_REQUIRED(mu_);
  // The loaded version whose fingerprint the episode state names, else the
  // serving version that verifies it and why it cannot continue.
  absl::StatusOr<Routing> ForEpisodeState(const std::string& name,
                                          const ModelEntry& model,
                                          const v1::ModelSpec& spec,
                                          absl::string_view fingerprint) const
      ABSL_SHARED_LOCKS_REQUIRED(mu_);
  // What a version loads with: options_.version recording into its series,
  // with the model's batching.json put over its queue, and the precision
  // that file names (nullopt: none, or the file does not set it).
  struct VersionSettings {
    ServedVersion::Options served;
    std::optional<Precision> precision;
  };
  // The settings for a version of a model whose `batching_file` is given
  // (empty: none); the file's read error, or INVALID_ARGUMENT naming its
  // line and field.
  absl::StatusOr<VersionSettings> VersionSettingsOf(
      ModelSeries* series, const std::string& batching_file) const;
  absl::StatusOr<std::unique_ptr<ServedVersion>> CreateVersion(
      const std::string& name, int64_t version,
      std::unique_ptr<PolicyModel> model,
      const ServedVersion::Options& version_options) const;

  const Options options_;
  const Loader loader_;
  // The lifecycle lock: one Reload or UnloadRetired at a time (before mu_).
  absl::Mutex reload_mu_;
  mutable absl::Mutex mu_;
  std::map<std::string, ModelEntry> models_ ABSL_GUARDED_BY(mu_);
  std::deque<GoneVersion> gone_ ABSL_GUARDED_BY(mu_);  // the last few
  ActScheduler::Stats unloaded_stats_ ABSL_GUARDED_BY(mu_);
  bool stopped_ ABSL_GUARDED_BY(mu_) = false;
  bool maintenance_started_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<ReloadDone> reload_waiters_ ABSL_GUARDED_BY(mu_);
  std::thread maintenance_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_MODEL_MANAGER_H_
