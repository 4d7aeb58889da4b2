#include "server/model_router.h"

#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "proto/enum_names.h"
#include "server/log_text.h"

namespace gcvla {

absl::StatusOr<const ModelTable::ModelEntry*> ModelRouter::FindModel(
    const v1::ModelSpec& spec, std::string* name) const {
  if (spec.version() < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "model.version: must be >= 0 (0: the serving version), got ",
        spec.version()));
  }
  const ModelTable::Models& models = table_.models();
  std::vector<std::string> names;
  for (const auto& [model_name, model] : models) names.push_back(model_name);
  *name = spec.name().empty() ? table_.DefaultModel() : spec.name();
  if (name->empty()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "model.name: required: this server serves several models (",
        absl::StrJoin(names, ", "), ") and has no default (--default_model)"));
  }
  auto it = models.find(*name);
  if (it == models.end()) {
    const std::string shown =
        spec.name().size() > 64 ? spec.name().substr(0, 64) + "..." : *name;
    return absl::NotFoundError(
        absl::StrCat("model.name: this server serves no model \"", shown,
                     "\" (it serves ", absl::StrJoin(names, ", "), ")"));
  }
  return &it->second;
}

absl::StatusOr<std::shared_ptr<ServedVersion>> ModelRouter::ForNewEpisode(
    const std::string& name, const ModelEntry& model, int64_t version) const {
  if (version == 0) {
    const ModelTable::VersionEntry* serving = ModelTable::NewestServing(model);
    if (serving == nullptr) {
      return absl::UnavailableError(absl::StrCat(
          "model ", name,
          " has no serving version: ", ModelTable::Describe(name, model)));
    }
    return serving->served;
  }
  auto it = model.versions.find(version);
  if (it == model.versions.end() || it->second.served == nullptr) {
    return absl::NotFoundError(
        absl::StrCat("model.version: model ", name, " has no version ", version,
                     " loaded (", ModelTable::Describe(name, model), ")"));
  }
  if (it->second.state != v1::MODEL_VERSION_STATE_SERVING) {
    return absl::FailedPreconditionError(absl::StrCat(
        "model.version: version ", version, " of model ", name, " is ",
        WireName(it->second.state), " and takes no new episodes (",
        ModelTable::Describe(name, model), ")"));
  }
  return it->second.served;
}

absl::Status ModelRouter::StateGone(const std::string& name,
                                    const ModelEntry& model,
                                    absl::string_view fingerprint) const {
  std::string was = absl::StrCat("model fingerprint ",
                                 ForLog(fingerprint, kMaxLoggedIdBytes));
  if (const ModelTable::GoneVersion* gone = table_.FindGone(fingerprint)) {
    was = absl::StrCat("version ", gone->version, " of model ", gone->model,
                       " (", gone->fingerprint, "), since unloaded");
  }
  const ModelTable::VersionEntry* serving = ModelTable::NewestServing(model);
  return absl::FailedPreconditionError(absl::StrCat(
      "state.blob: this episode started on ", was,
      ", which this server no longer serves; model ", name,
      serving == nullptr
          ? " has no serving version"
          : absl::StrCat(" serves version ", serving->served->version(), " (",
                         serving->served->fingerprint(), ")"),
      " now: start a new episode (empty state)"));
}

absl::StatusOr<ModelRouter::Routing> ModelRouter::ForEpisodeState(
    const std::string& name, const ModelEntry& model, const v1::ModelSpec& spec,
    absl::string_view fingerprint) const {
  std::shared_ptr<ServedVersion> routed;
  for (const auto& [version, v] : model.versions) {
    if (v.served != nullptr && v.served->fingerprint() == fingerprint) {
      routed = v.served;  // the newest such version wins
    }
  }
  if (routed != nullptr) {
    if (spec.version() != 0 && spec.version() != routed->version()) {
      return absl::InvalidArgumentError(
          absl::StrCat("model.version: ", spec.version(),
                       ", but the episode state is from version ",
                       routed->version(), " of model ", name,
                       "; an episode stays on the version it started on"));
    }
    return Routing{std::move(routed), absl::OkStatus()};
  }
  absl::Status gone = StateGone(name, model, fingerprint);
  const ModelTable::VersionEntry* serving = ModelTable::NewestServing(model);
  // No version to verify the state with: nothing to tell forged from gone.
  if (serving == nullptr) return gone;
  // An edited or forged state is refused as such, not as gone: the
  // serving version verifies it after admission.
  return Routing{serving->served, std::move(gone)};
}

absl::StatusOr<ModelRouter::Routing> ModelRouter::Route(
    const v1::ModelSpec& spec, const ParsedEpisodeState& state,
    const std::string& episode_id) const {
  // First, before any lookup or HMAC: the id is what every tag covers.
  if (episode_id.empty() || episode_id.size() > size_t(max_episode_id_bytes_)) {
    return absl::InvalidArgumentError(
        absl::StrCat("episode_id: must be 1..", max_episode_id_bytes_,
                     " bytes, got ", episode_id.size()));
  }
  absl::ReaderMutexLock lock(&table_.mu());
  std::string name;
  absl::StatusOr<const ModelEntry*> model = FindModel(spec, &name);
  if (!model.ok()) return model.status();
  // A malformed state goes where an episode start would: the version
  // that would start it decodes (and refuses) it.
  if (!state.empty() && state.status().ok()) {
    return ForEpisodeState(name, **model, spec, state.fingerprint());
  }
  absl::StatusOr<std::shared_ptr<ServedVersion>> served =
      ForNewEpisode(name, **model, spec.version());
  if (!served.ok()) return served.status();
  return Routing{*std::move(served), absl::OkStatus()};
}

absl::StatusOr<v1::ModelInfo> ModelRouter::Info(
    const v1::ModelSpec& spec) const {
  absl::ReaderMutexLock lock(&table_.mu());
  std::string name;
  absl::StatusOr<const ModelEntry*> model = FindModel(spec, &name);
  if (!model.ok()) return model.status();
  if (spec.version() != 0) {
    auto it = (*model)->versions.find(spec.version());
    if (it == (*model)->versions.end() || it->second.served == nullptr) {
      return absl::NotFoundError(absl::StrCat(
          "model.version: model ", name, " has no version ", spec.version(),
          " loaded (", ModelTable::Describe(name, **model), ")"));
    }
    return it->second.served->info();
  }
  absl::StatusOr<std::shared_ptr<ServedVersion>> serving =
      ForNewEpisode(name, **model, 0);
  if (!serving.ok()) return serving.status();
  return (*serving)->info();
}

}  // namespace gcvla
