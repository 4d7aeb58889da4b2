#include "server/model_table.h"

#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "models/precision.h"
#include "proto/enum_names.h"

namespace gcvla {
namespace {

// How many unloaded versions the errors of their episodes can still name.
constexpr size_t kGoneVersionsRemembered = 64;

}  // namespace

void AddStats(ActScheduler::Stats* total, const ActScheduler::Stats& s) {
  total->accepted += s.accepted;
  total->tasks_run += s.tasks_run;
  total->batches_run += s.batches_run;
  total->refused_overload += s.refused_overload;
  total->refused_expired += s.refused_expired;
  total->refused_draining += s.refused_draining;
  total->rejected_expired += s.rejected_expired;
  total->rejected_cancelled += s.rejected_cancelled;
  total->refused_tenant += s.refused_tenant;
  total->pushed_out += s.pushed_out;
}

ModelTable::ModelTable(std::string default_model, ServerMetrics* metrics)
    : default_model_(std::move(default_model)), metrics_(metrics) {}

ModelTable::ModelEntry& ModelTable::Entry(const std::string& name) {
  ModelEntry& entry = models_[name];
  if (entry.series == nullptr) entry.series = metrics_->ForModel(name);
  return entry;
}

void ModelTable::SetState(const std::string& name, int64_t version,
                          v1::ModelVersionState state,
                          const std::string& reason) {
  VersionEntry& v = Entry(name).versions[version];
  v.state = state;
  v.reason = reason;
  v.since = absl::Now();
}

std::shared_ptr<ServedVersion> ModelTable::TakeOut(
    const std::string& name, std::map<int64_t, VersionEntry>::iterator& it) {
  std::shared_ptr<ServedVersion> served = std::move(it->second.served);
  it = models_.at(name).versions.erase(it);
  // Gone from the listing, from /metrics and from routing in this one
  // step, so a step of its episodes is told so (and a scrape no longer
  // shows it) even while its weights are being freed.
  AddStats(&unloaded_stats_, served->queue().stats());
  gone_.push_back({name, served->version(), served->fingerprint()});
  if (gone_.size() > kGoneVersionsRemembered) gone_.pop_front();
  metrics_->RemoveModelVersion(
      name, served->version(), served->fingerprint(),
      served->model().config().name,
      std::string(PrecisionName(served->model().precision())));
  return served;
}

const ModelTable::GoneVersion* ModelTable::FindGone(
    absl::string_view fingerprint) const {
  for (auto it = gone_.rbegin(); it != gone_.rend(); ++it) {
    if (it->fingerprint == fingerprint) return &*it;
  }
  return nullptr;
}

std::string ModelTable::DefaultModel() const {
  if (!default_model_.empty()) return default_model_;
  if (models_.size() == 1) return models_.begin()->first;
  return "";
}

std::vector<std::shared_ptr<ServedVersion>> ModelTable::Loaded() const {
  std::vector<std::shared_ptr<ServedVersion>> loaded;
  absl::ReaderMutexLock lock(&mu_);
  for (const auto& [name, model] : models_) {
    for (const auto& [version, v] : model.versions) {
      if (v.served) loaded.push_back(v.served);
    }
  }
  return loaded;
}

v1::ListModelsResponse ModelTable::List() const {
  v1::ListModelsResponse response;
  absl::ReaderMutexLock lock(&mu_);
  const std::string default_name = DefaultModel();
  for (const auto& [name, model] : models_) {
    v1::ModelStatus* status = response.add_models();
    status->set_name(name);
    status->set_default_model(name == default_name);
    status->set_version_policy(model.policy.ToString());
    const VersionEntry* serving = NewestServing(model);
    for (const auto& [version, v] : model.versions) {
      v1::ModelVersionStatus* vs = status->add_versions();
      vs->set_version(version);
      vs->set_state(v.state);
      if (v.served != nullptr) {
        vs->set_fingerprint(v.served->fingerprint());
        *vs->mutable_batching() = v.served->batching();
        vs->set_precision(
            std::string(PrecisionName(v.served->model().precision())));
      }
      vs->set_reason(v.reason);
      vs->set_state_since_unix_us(absl::ToUnixMicros(v.since));
      vs->set_default_version(&v == serving);
    }
  }
  return response;
}

const ModelTable::VersionEntry* ModelTable::NewestServing(
    const ModelEntry& model) {
  for (auto it = model.versions.rbegin(); it != model.versions.rend(); ++it) {
    if (it->second.state == v1::MODEL_VERSION_STATE_SERVING) {
      return &it->second;
    }
  }
  return nullptr;
}

std::string ModelTable::Describe(const std::string& name,
                                 const ModelEntry& model) {
  std::vector<std::string> parts;
  for (const auto& [version, v] : model.versions) {
    std::string part =
        absl::StrCat("version ", version, " ", WireName(v.state));
    if (!v.reason.empty()) absl::StrAppend(&part, " (", v.reason, ")");
    parts.push_back(std::move(part));
  }
  if (parts.empty()) return absl::StrCat(name, " has no versions");
  return absl::StrJoin(parts, "; ");
}

}  // namespace gcvla
