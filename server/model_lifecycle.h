// ModelLifecycle: the version state machine over a ModelTable (not owned):
//   LOADING -> WARMING -> SERVING -> RETIRED -> unloaded
//                 \-> FAILED (reason kept; the versions serving stay)
// Loads, verifies and warms versions outside the table's lock and switches
// them in under it. Reload and UnloadRetired are serialized with each other
// by the lifecycle lock (taken before the table's); AddFixed and Warmup run
// before serving; after start-up only the maintenance thread calls it.
#ifndef GCVLA_SERVER_MODEL_LIFECYCLE_H_
#define GCVLA_SERVER_MODEL_LIFECYCLE_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "models/policy_model.h"
#include "models/precision.h"
#include "server/model_repository.h"
#include "server/model_table.h"
#include "server/served_version.h"
#include "server/server_metrics.h"

namespace gcvla {

class ModelLifecycle {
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

  // `table` is not owned and must outlive the lifecycle.
  ModelLifecycle(const Options& options, Loader loader, ModelTable* table);

  bool has_repository() const { return !options_.repository.directory.empty(); }
  // FAILED_PRECONDITION: what a reload of a fixed model (no repository) gets.
  static absl::Status NoRepositoryError();

  // The fixed model, as version 1 of `model.config().name`, SERVING (its
  // warm-up runs in Warmup()).
  absl::Status AddFixed(std::unique_ptr<PolicyModel> model);
  // Scans the repository and applies every model's VersionPolicy: loads
  // (and, with `warm`, warms) the versions it selects off the serving path,
  // then switches them in under one lock (new episodes start on the newest
  // serving version) and retires the loaded ones it no longer selects. A
  // version that fails is FAILED and the policy is applied again without
  // it, so the version that served before keeps serving. `warm` false
  // (start-up): leave the warm-up to Warmup(). `retry_failed`: try FAILED
  // versions again even if their files did not change. Fails only when the
  // repository cannot be scanned (NOT_FOUND / INVALID_ARGUMENT) or, at
  // start-up, when a model named by default_model is missing or has no
  // version that loads.
  absl::Status Reload(bool warm, bool retry_failed)
      ABSL_LOCKS_EXCLUDED(reload_mu_);
  // Runs the warm-up of every loaded version not warmed yet (start-up).
  absl::Status Warmup();
  // Unloads the RETIRED versions that have had no request for
  // retired_idle (or were retired retired_retention ago) and that no
  // request holds (a request routed to one holds its ServedVersion): out of
  // the table in one locked step (ModelTable::TakeOut), their weights freed
  // after that, outside the lock. Then erases (with their series) the
  // models gone from the repository that have no version left.
  void UnloadRetired(absl::Time now) ABSL_LOCKS_EXCLUDED(reload_mu_);

 private:
  using ModelEntry = ModelTable::ModelEntry;
  using VersionEntry = ModelTable::VersionEntry;
  using Unloaded =
      std::vector<std::pair<std::string, std::shared_ptr<ServedVersion>>>;

  // One model of a scan: listed, its policy applied until nothing new loads.
  void ReloadModel(const RepositoryModel& repo_model, bool warm,
                   bool retry_failed) ABSL_EXCLUSIVE_LOCKS_REQUIRED(reload_mu_);
  // Marks the model listed with its policy and drops the versions whose
  // directory is gone and that hold nothing.
  void ListModel(const RepositoryModel& repo_model)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(table_.mu());
  // The versions the policy selects (FAILED ones skipped once tried or
  // unchanged), and in `to_load` those of them not loaded.
  std::vector<int64_t> Select(const RepositoryModel& repo_model,
                              const std::set<int64_t>& tried, bool retry_failed,
                              std::vector<int64_t>* to_load) const
      ABSL_SHARED_LOCKS_REQUIRED(table_.mu());
  // At start-up: the default model is there and has a version that loaded.
  absl::Status CheckStartup(const std::set<std::string>& present) const
      ABSL_SHARED_LOCKS_REQUIRED(table_.mu());
  // Loads (and, with `warm`, warms) one version outside the lock; FAILED
  // with the reason on failure.
  void LoadVersion(const std::string& name, int64_t version,
                   const RepositoryVersion& files, bool warm)
      ABSL_LOCKS_EXCLUDED(table_.mu());
  // The version built (and warmed), or why not; runs no lock but SetState's.
  absl::StatusOr<std::shared_ptr<ServedVersion>> BuildVersion(
      const std::string& name, int64_t version, const RepositoryVersion& files,
      ModelSeries* series, bool warm) ABSL_LOCKS_EXCLUDED(table_.mu());
  // Makes the selected loaded versions SERVING and retires the loaded ones
  // not selected.
  void Publish(const std::string& name, const std::vector<int64_t>& selected)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(table_.mu());
  // Retires every version of a model gone from the repository.
  void RetireModel(ModelEntry& model, absl::Time now)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(table_.mu());
  // Takes the versions due out of the table into `unload`, and the models
  // left empty after leaving the repository into `erased`.
  void TakeOutDue(absl::Time now, Unloaded* unload,
                  std::vector<std::string>* erased)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(table_.mu());
  // Frees a version TakeOutDue took out, hands the heap back and logs
  // "unloaded".
  static void Unload(const std::string& name,
                     std::shared_ptr<ServedVersion> served);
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

  const Options options_;
  const Loader loader_;
  ModelTable& table_;
  // The lifecycle lock: one Reload or UnloadRetired at a time (before the
  // table's).
  absl::Mutex reload_mu_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_MODEL_LIFECYCLE_H_
