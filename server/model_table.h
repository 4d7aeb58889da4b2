// ModelTable: the models a server serves, each with its versions' entries
// (state, reason, the loaded ServedVersion), what unloaded versions were and
// their stats, all under one lock, mu(). ModelLifecycle writes it; ModelRouter
// and ModelMetricsPublisher read it. A model entry is created with its metric
// series in one locked step (Entry); a version leaves the table, List() and
// /metrics in one locked step (TakeOut). Thread-safety: any thread; the
// methods that take no lock say which they need.
#ifndef GCVLA_SERVER_MODEL_TABLE_H_
#define GCVLA_SERVER_MODEL_TABLE_H_

#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "gcvla/v1/policy.pb.h"
#include "server/model_repository.h"
#include "server/served_version.h"
#include "server/server_metrics.h"

namespace gcvla {

class ModelTable {
 public:
  struct VersionEntry {
    v1::ModelVersionState state = v1::MODEL_VERSION_STATE_LOADING;
    std::string reason;
    std::string signature;  // the files it was loaded or failed from
    absl::Time since;
    absl::Time retired_at = absl::InfinitePast();
    std::shared_ptr<ServedVersion> served;  // WARMING, SERVING, RETIRED
    bool warmed = false;                    // its warm-up batches have run
  };
  // Created with its series (never null) in one locked step (Entry).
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
  using Models = std::map<std::string, ModelEntry>;

  // `default_model`: the model a request without a name gets (empty: the
  // only one). `metrics` (not owned) holds every model's series.
  ModelTable(std::string default_model, ServerMetrics* metrics);

  absl::Mutex& mu() const ABSL_LOCK_RETURNED(mu_) { return mu_; }
  Models& mutable_models() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return models_;
  }
  const Models& models() const ABSL_SHARED_LOCKS_REQUIRED(mu_) {
    return models_;
  }
  // The entry of model `name`, created with its series when missing.
  ModelEntry& Entry(const std::string& name) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Sets a version's state (creating its entry), reason and `since`.
  void SetState(const std::string& name, int64_t version,
                v1::ModelVersionState state, const std::string& reason)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Takes version `it` of model `name` out of the table (erased: `it`
  // then names the next one), out of /metrics and out of every later
  // List/Route in this one step, recorded as gone with its stats kept;
  // returns its ServedVersion, to be freed outside the lock.
  std::shared_ptr<ServedVersion> TakeOut(
      const std::string& name, std::map<int64_t, VersionEntry>::iterator& it)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // The newest unloaded version with this fingerprint, or null.
  const GoneVersion* FindGone(absl::string_view fingerprint) const
      ABSL_SHARED_LOCKS_REQUIRED(mu_);
  // The stats of every version taken out so far.
  const ActScheduler::Stats& unloaded_stats() const
      ABSL_SHARED_LOCKS_REQUIRED(mu_) {
    return unloaded_stats_;
  }
  const std::string& default_model_option() const { return default_model_; }
  // default_model, else the only model, else "".
  std::string DefaultModel() const ABSL_SHARED_LOCKS_REQUIRED(mu_);
  // Every loaded version (takes the lock).
  std::vector<std::shared_ptr<ServedVersion>> Loaded() const
      ABSL_LOCKS_EXCLUDED(mu_);
  // ListModels' answer (takes the lock).
  v1::ListModelsResponse List() const ABSL_LOCKS_EXCLUDED(mu_);

  // The version new episodes get: the newest SERVING one, or null.
  static const VersionEntry* NewestServing(const ModelEntry& model);
  // "version 1 SERVING; version 2 FAILED (reason)", for errors.
  static std::string Describe(const std::string& name, const ModelEntry& model);

 private:
  const std::string default_model_;
  ServerMetrics* const metrics_;
  mutable absl::Mutex mu_;
  Models models_ ABSL_GUARDED_BY(mu_);
  std::deque<GoneVersion> gone_ ABSL_GUARDED_BY(mu_);  // the last few
  ActScheduler::Stats unloaded_stats_ ABSL_GUARDED_BY(mu_);
};

// Adds `s` into `total`, counter by counter.
void AddStats(ActScheduler::Stats* total, const ActScheduler::Stats& s);

}  // namespace gcvla

#endif  // GCVLA_SERVER_MODEL_TABLE_H_
