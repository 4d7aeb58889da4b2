#include "server/model_manager.h"

#include <malloc.h>

#include <algorithm>
#include <cstdio>
#include <exception>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "models/package/contained_file.h"
#include "proto/enum_names.h"
#include "server/episode_state_codec.h"
#include "server/log_text.h"
#include "server/model_batching.h"

namespace gcvla {
namespace {

// How many unloaded versions the errors of their episodes can still name.
constexpr size_t kGoneVersionsRemembered = 64;
constexpr absl::Duration kMaintenanceTick = absl::Milliseconds(250);

std::string StateName(v1::ModelVersionState state) { return WireName(state); }

void Add(ActScheduler::Stats* total, const ActScheduler::Stats& s) {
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

}  // namespace

absl::Status ModelManager::RepositoryOptions::Validate() const {
  const std::pair<const char*, absl::Duration> durations[] = {
      {"repository_poll_interval", poll_interval},
      {"retired_idle", retired_idle},
      {"retired_retention", retired_retention},
  };
  for (const auto& [name, value] : durations) {
    if (value < absl::ZeroDuration()) {
      return absl::InvalidArgumentError(absl::StrCat(
          name, " must be >= 0, got ", absl::FormatDuration(value)));
    }
  }
  return absl::OkStatus();
}

ModelManager::ModelManager(const Options& options, Loader loader)
    : options_(options), loader_(std::move(loader)) {}

ModelManager::~ModelManager() { Stop(); }

absl::StatusOr<ModelManager::VersionSettings> ModelManager::VersionSettingsOf(
    ModelSeries* series, const std::string& batching_file) const {
  VersionSettings settings;
  settings.served = options_.version;
  settings.served.runner.series = series;
  settings.served.batching_source = "flags";
  if (!batching_file.empty()) {
    absl::StatusOr<std::string> text =
        ReadContainedFile(batching_file, options_.repository.directory,
                          kMaxModelBatchingBytes, batching_file);
    if (!text.ok()) return text.status();
    absl::StatusOr<ModelBatching> file =
        ModelBatching::Parse(*text, batching_file);
    if (!file.ok()) return file.status();
    settings.served.queue = file->Apply(settings.served.queue);
    settings.served.batching_source = batching_file;
    settings.precision = file->precision;
  }
  return settings;
}

absl::StatusOr<std::unique_ptr<ServedVersion>> ModelManager::CreateVersion(
    const std::string& name, int64_t version,
    std::unique_ptr<PolicyModel> model,
    const ServedVersion::Options& version_options) const {
  return ServedVersion::Create(name, version, std::move(model),
                               version_options);
}

absl::Status ModelManager::AddFixed(std::unique_ptr<PolicyModel> model) {
  const std::string name = model->config().name;
  ModelSeries* series = options_.metrics->ForModel(name);
  absl::StatusOr<std::unique_ptr<ServedVersion>> served = CreateVersion(
      name, 1, std::move(model), VersionSettingsOf(series, "")->served);
  if (!served.ok()) return served.status();
  options_.metrics->AddModelVersion(
      name, 1, (*served)->fingerprint(), (*served)->model().config().name,
      std::string(PrecisionName((*served)->model().precision())));
  absl::MutexLock lock(&mu_);
  ModelEntry& entry = EntryLocked(name);
  entry.policy = VersionPolicy{};
  VersionEntry& v = entry.versions[1];
  v.served = *std::move(served);
  v.state = v1::MODEL_VERSION_STATE_SERVING;
  v.since = absl::Now();
  series->loads_total->Increment();
  return absl::OkStatus();
}

ModelManager::ModelEntry& ModelManager::EntryLocked(const std::string& name) {
  ModelEntry& entry = models_[name];
  if (entry.series == nullptr) entry.series = options_.metrics->ForModel(name);
  return entry;
}

void ModelManager::SetState(const std::string& name, int64_t version,
                            v1::ModelVersionState state,
                            const std::string& reason) {
  VersionEntry& v = EntryLocked(name).versions[version];
  v.state = state;
  v.reason = reason;
  v.since = absl::Now();
}

void ModelManager::LoadVersion(const std::string& name, int64_t version,
                               const RepositoryVersion& files, bool warm) {
  ModelSeries* series;
  {
    absl::MutexLock lock(&mu_);
    SetState(name, version, v1::MODEL_VERSION_STATE_LOADING, "");
    ModelEntry& model = EntryLocked(name);
    model.versions[version].signature = files.signature;
    series = model.series;
  }
  const absl::Time start = absl::Now();
  absl::Status failure;
  std::shared_ptr<ServedVersion> served;
  try {
    // The settings first: a bad file fails the version before any weight
    // is read.
    absl::StatusOr<VersionSettings> settings =
        VersionSettingsOf(series, files.batching_file);
    absl::StatusOr<std::unique_ptr<PolicyModel>> model =
        settings.ok() ? loader_(files.path, settings->precision)
                      : settings.status();
    if (model.ok()) {
      absl::StatusOr<std::unique_ptr<ServedVersion>> created =
          CreateVersion(name, version, *std::move(model), settings->served);
      if (created.ok()) {
        served = *std::move(created);
      } else {
        failure = created.status();
      }
    } else {
      failure = model.status();
    }
    if (served != nullptr && warm) {
      {
        absl::MutexLock lock(&mu_);
        SetState(name, version, v1::MODEL_VERSION_STATE_WARMING, "");
      }
      failure = served->Warmup();
      if (!failure.ok()) {
        failure = absl::Status(failure.code(),
                               absl::StrCat("warm-up: ", failure.message()));
      }
    }
  } catch (const std::exception& e) {
    failure = absl::InternalError(absl::StrCat("loading threw: ", e.what()));
  }
  if (!failure.ok()) {
    served.reset();  // on this thread, outside the lock
    series->load_failures_total->Increment();
    const std::string reason = BoundedReason(failure.ToString());
    std::fprintf(stderr,
                 "gcvla_server: model %s version %lld (%s) failed: %s; the "
                 "versions serving stay\n",
                 name.c_str(), static_cast<long long>(version),
                 files.path.c_str(), reason.c_str());
    absl::MutexLock lock(&mu_);
    SetState(name, version, v1::MODEL_VERSION_STATE_FAILED, reason);
    return;
  }
  options_.metrics->AddModelVersion(
      name, version, served->fingerprint(), served->model().config().name,
      std::string(PrecisionName(served->model().precision())));
  std::fprintf(stderr,
               "gcvla_server: model %s version %lld loaded%s from %s in %s, "
               "fingerprint %s\n",
               name.c_str(), static_cast<long long>(version),
               warm ? " and warmed" : "", files.path.c_str(),
               absl::FormatDuration(absl::Now() - start).c_str(),
               served->fingerprint().c_str());
  absl::MutexLock lock(&mu_);
  SetState(name, version, v1::MODEL_VERSION_STATE_WARMING, "");
  VersionEntry& v = EntryLocked(name).versions[version];
  v.served = std::move(served);
  v.warmed = warm;
}

void ModelManager::Publish(const std::string& name,
                           const std::vector<int64_t>& selected) {
  ModelEntry& model = EntryLocked(name);
  const absl::Time now = absl::Now();
  for (auto& [version, v] : model.versions) {
    if (v.served == nullptr) continue;
    const bool wanted =
        std::find(selected.begin(), selected.end(), version) != selected.end();
    if (wanted) {
      if (v.state == v1::MODEL_VERSION_STATE_RETIRED ||
          v.state == v1::MODEL_VERSION_STATE_WARMING) {
        if (v.state == v1::MODEL_VERSION_STATE_WARMING) {
          model.series->loads_total->Increment();
        }
        v.state = v1::MODEL_VERSION_STATE_SERVING;
        v.since = now;
        v.retired_at = absl::InfinitePast();
        std::fprintf(
            stderr,
            "gcvla_server: model %s version %lld serving new episodes\n",
            name.c_str(), static_cast<long long>(version));
      }
    } else if (v.state != v1::MODEL_VERSION_STATE_RETIRED) {
      v.state = v1::MODEL_VERSION_STATE_RETIRED;
      v.since = now;
      v.retired_at = now;
      std::fprintf(stderr,
                   "gcvla_server: model %s version %lld retired: continues "
                   "its episodes, takes no new ones\n",
                   name.c_str(), static_cast<long long>(version));
    }
  }
}

void ModelManager::RetireModel(ModelEntry& model, absl::Time now) {
  model.listed = false;
  for (auto it = model.versions.begin(); it != model.versions.end();) {
    VersionEntry& v = it->second;
    if (v.served == nullptr) {
      it = model.versions.erase(it);
      continue;
    }
    if (v.state != v1::MODEL_VERSION_STATE_RETIRED) {
      v.state = v1::MODEL_VERSION_STATE_RETIRED;
      v.since = now;
      v.retired_at = now;
    }
    ++it;
  }
}

absl::Status ModelManager::Reload(bool warm, bool retry_failed) {
  if (!has_repository()) {
    return absl::FailedPreconditionError(
        "ReloadModels: this server serves one fixed model; start it with "
        "--model_repository to reload models");
  }
  absl::MutexLock reload_lock(&reload_mu_);
  absl::StatusOr<std::vector<RepositoryModel>> listing = ScanRepository(
      options_.repository.directory, options_.repository.default_policy);
  if (!listing.ok()) return listing.status();
  std::set<std::string> present;
  for (const RepositoryModel& repo_model : *listing) {
    present.insert(repo_model.name);
    {
      // Created (or found) and marked listed in one step: from here on
      // UnloadRetired leaves it, so every later lookup finds it whole.
      absl::MutexLock lock(&mu_);
      ModelEntry& model = EntryLocked(repo_model.name);
      model.listed = true;
      model.policy = repo_model.policy;
      // Versions whose directory is gone and that hold nothing.
      for (auto it = model.versions.begin(); it != model.versions.end();) {
        if (it->second.served == nullptr &&
            repo_model.versions.count(it->first) == 0) {
          it = model.versions.erase(it);
        } else {
          ++it;
        }
      }
    }
    std::set<int64_t> tried;  // in this call
    std::vector<int64_t> selected;
    while (true) {
      std::vector<int64_t> candidates;
      std::vector<int64_t> to_load;
      {
        absl::MutexLock lock(&mu_);
        const ModelEntry& model = EntryLocked(repo_model.name);
        for (const auto& [version, files] : repo_model.versions) {
          auto it = model.versions.find(version);
          const bool failed =
              it != model.versions.end() &&
              it->second.state == v1::MODEL_VERSION_STATE_FAILED;
          const bool skip =
              failed &&
              (tried.count(version) > 0 ||
               (!retry_failed && it->second.signature == files.signature));
          if (!skip) candidates.push_back(version);
        }
        selected = repo_model.policy.Select(candidates);
        for (int64_t version : selected) {
          auto it = model.versions.find(version);
          if (it == model.versions.end() || it->second.served == nullptr) {
            to_load.push_back(version);
          }
        }
      }
      if (to_load.empty()) break;
      for (int64_t version : to_load) {
        tried.insert(version);
        LoadVersion(repo_model.name, version, repo_model.versions.at(version),
                    warm);
      }
    }
    absl::MutexLock lock(&mu_);
    Publish(repo_model.name, selected);
  }
  absl::MutexLock lock(&mu_);
  for (auto& [name, model] : models_) {
    if (present.count(name) == 0) RetireModel(model, absl::Now());
  }
  if (!warm) {  // start-up: the default model must be there
    const std::string name = DefaultModelLocked();
    if (models_.empty()) {
      return absl::FailedPreconditionError(
          absl::StrCat("model_repository: ", options_.repository.directory,
                       " holds no model (expected <name>/<version>/ "
                       "package directories)"));
    }
    if (!options_.repository.default_model.empty() &&
        present.count(options_.repository.default_model) == 0) {
      return absl::NotFoundError(
          absl::StrCat("default_model: the repository has no model \"",
                       options_.repository.default_model, "\" (it has ",
                       absl::StrJoin(present, ", "), ")"));
    }
    for (const auto& [model_name, model] : models_) {
      bool loaded = false;
      for (const auto& [version, v] : model.versions) {
        loaded |= v.served != nullptr;
      }
      if (!loaded && (model_name == name || name.empty())) {
        return absl::FailedPreconditionError(absl::StrCat(
            "model_repository: model ", model_name,
            " has no version that loads: ", Describe(model_name, model)));
      }
    }
  }
  return absl::OkStatus();
}

absl::Status ModelManager::Warmup() {
  std::vector<std::pair<std::string, std::shared_ptr<ServedVersion>>> cold;
  {
    absl::MutexLock lock(&mu_);
    for (const auto& [name, model] : models_) {
      for (const auto& [version, v] : model.versions) {
        if (v.served != nullptr && !v.warmed) cold.emplace_back(name, v.served);
      }
    }
  }
  for (const auto& [name, served] : cold) {
    if (absl::Status warmed = served->Warmup(); !warmed.ok()) {
      return absl::Status(
          warmed.code(),
          absl::StrCat("model ", name, " version ", served->version(),
                       " warm-up: ", warmed.message()));
    }
    absl::MutexLock lock(&mu_);
    auto model = models_.find(name);
    if (model == models_.end()) continue;
    auto it = model->second.versions.find(served->version());
    if (it != model->second.versions.end()) it->second.warmed = true;
  }
  return absl::OkStatus();
}

std::string ModelManager::DefaultModelLocked() const {
  if (!options_.repository.default_model.empty())
    return options_.repository.default_model;
  if (models_.size() == 1) return models_.begin()->first;
  return "";
}

std::string ModelManager::Describe(const std::string& name,
                                   const ModelEntry& model) {
  std::vector<std::string> parts;
  for (const auto& [version, v] : model.versions) {
    std::string part =
        absl::StrCat("version ", version, " ", StateName(v.state));
    if (!v.reason.empty()) absl::StrAppend(&part, " (", v.reason, ")");
    parts.push_back(std::move(part));
  }
  if (parts.empty()) return absl::StrCat(name, " has no versions");
  return absl::StrJoin(parts, "; ");
}

const ModelManager::VersionEntry* ModelManager::NewestServing(
    const ModelEntry& model) {
  for (auto it = model.versions.rbegin(); it != model.versions.rend(); ++it) {
    if (it->second.state == v1::MODEL_VERSION_STATE_SERVING) {
      return &it->second;
    }
  }
  return nullptr;
}

absl::StatusOr<const ModelManager::ModelEntry*> ModelManager::FindModelLocked(
    const v1::ModelSpec& spec, std::string* name) const {
  if (spec.version() < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "model.version: must be >= 0 (0: the serving version), got ",
        spec.version()));
  }
  std::vector<std::string> names;
  for (const auto& [model_name, model] : models_) names.push_back(model_name);
  *name = spec.name().empty() ? DefaultModelLocked() : spec.name();
  if (name->empty()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "model.name: required: this server serves several models (",
        absl::StrJoin(names, ", "), ") and has no default (--default_model)"));
  }
  auto it = models_.find(*name);
  if (it == models_.end()) {
    const std::string shown =
        spec.name().size() > 64 ? spec.name().substr(0, 64) + "..." : *name;
    return absl::NotFoundError(
        absl::StrCat("model.name: this server serves no model \"", shown,
                     "\" (it serves ", absl::StrJoin(names, ", "), ")"));
  }
  return &it->second;
}

absl::StatusOr<std::shared_ptr<ServedVersion>> ModelManager::ForNewEpisode(
    const std::string& name, const ModelEntry& model, int64_t version) const {
  if (version == 0) {
    const VersionEntry* serving = NewestServing(model);
    if (serving == nullptr) {
      return absl::UnavailableError(absl::StrCat(
          "model ", name, " has no serving version: ", Describe(name, model)));
    }
    return serving->served;
  }
  auto it = model.versions.find(version);
  if (it == model.versions.end() || it->second.served == nullptr) {
    return absl::NotFoundError(
        absl::StrCat("model.version: model ", name, " has no version ", version,
                     " loaded (", Describe(name, model), ")"));
  }
  if (it->second.state != v1::MODEL_VERSION_STATE_SERVING) {
    return absl::FailedPreconditionError(absl::StrCat(
        "model.version: version ", version, " of model ", name, " is ",
        StateName(it->second.state), " and takes no new episodes (",
        Describe(name, model), ")"));
  }
  return it->second.served;
}

absl::StatusOr<ModelManager::Routing> ModelManager::ForEpisodeState(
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
  std::string was = absl::StrCat("model fingerprint ",
                                 ForLog(fingerprint, kMaxLoggedIdBytes));
  for (const GoneVersion& gone : gone_) {
    if (gone.fingerprint == fingerprint) {
      was = absl::StrCat("version ", gone.version, " of model ", gone.model,
                         " (", gone.fingerprint, "), since unloaded");
    }
  }
  const VersionEntry* serving = NewestServing(model);
  absl::Status gone = absl::FailedPreconditionError(absl::StrCat(
      "state.blob: this episode started on ", was,
      ", which this server no longer serves; model ", name,
      serving == nullptr
          ? " has no serving version"
          : absl::StrCat(" serves version ", serving->served->version(), " (",
                         serving->served->fingerprint(), ")"),
      " now: start a new episode (empty state)"));
  // No version to verify the state with: nothing to tell forged from gone.
  if (serving == nullptr) return gone;
  // An edited or forged state is refused as such, not as gone: the
  // serving version verifies it after admission.
  return Routing{serving->served, std::move(gone)};
}

absl::StatusOr<ModelManager::Routing> ModelManager::Route(
    const v1::ModelSpec& spec, const ParsedEpisodeState& state,
    const std::string& episode_id) const {
  // First, before any lookup or HMAC: the id is what every tag covers.
  const int max_id_bytes = options_.version.limits.max_episode_id_bytes;
  if (episode_id.empty() || episode_id.size() > size_t(max_id_bytes)) {
    return absl::InvalidArgumentError(absl::StrCat("episode_id: must be 1..",
                                                   max_id_bytes, " bytes, got ",
                                                   episode_id.size()));
  }
  absl::ReaderMutexLock lock(&mu_);
  std::string name;
  absl::StatusOr<const ModelEntry*> model = FindModelLocked(spec, &name);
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

absl::StatusOr<v1::ModelInfo> ModelManager::Info(
    const v1::ModelSpec& spec) const {
  absl::ReaderMutexLock lock(&mu_);
  std::string name;
  absl::StatusOr<const ModelEntry*> model = FindModelLocked(spec, &name);
  if (!model.ok()) return model.status();
  if (spec.version() != 0) {
    auto it = (*model)->versions.find(spec.version());
    if (it == (*model)->versions.end() || it->second.served == nullptr) {
      return absl::NotFoundError(absl::StrCat(
          "model.version: model ", name, " has no version ", spec.version(),
          " loaded (", Describe(name, **model), ")"));
    }
    return it->second.served->info();
  }
  absl::StatusOr<std::shared_ptr<ServedVersion>> serving =
      ForNewEpisode(name, **model, 0);
  if (!serving.ok()) return serving.status();
  return (*serving)->info();
}

v1::ListModelsResponse ModelManager::List() const {
  v1::ListModelsResponse response;
  absl::ReaderMutexLock lock(&mu_);
  const std::string default_name = DefaultModelLocked();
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

void ModelManager::StartMaintenance() {
  const absl::Duration poll_interval = options_.repository.poll_interval;
  {
    absl::MutexLock lock(&mu_);
    if (stopped_ || maintenance_started_) return;
    maintenance_started_ = true;
  }
  maintenance_ = std::thread([this, poll_interval] {
    absl::Time next_poll = absl::Now() + poll_interval;
    while (true) {
      std::vector<ReloadDone> waiters;
      {
        absl::MutexLock lock(&mu_);
        mu_.AwaitWithTimeout(
            absl::Condition(this, &ModelManager::MaintenanceDueLocked),
            kMaintenanceTick);
        if (stopped_) return;
        waiters.swap(reload_waiters_);
      }
      const bool poll_due =
          poll_interval > absl::ZeroDuration() && absl::Now() >= next_poll;
      MaintenanceStep(std::move(waiters), poll_due);
      if (poll_due) next_poll = absl::Now() + poll_interval;
    }
  });
}

void ModelManager::MaintenanceStep(std::vector<ReloadDone> waiters,
                                   bool poll_due) {
  if (!waiters.empty() || poll_due) {
    // One reload answers every request that arrived before it began; a
    // requested one retries FAILED versions, as ReloadModels promises.
    const absl::Status s =
        Reload(/*warm=*/true, /*retry_failed=*/!waiters.empty());
    if (!s.ok() && waiters.empty()) {
      std::fprintf(stderr,
                   "gcvla_server: model repository poll failed: %s; serving "
                   "what is loaded\n",
                   s.ToString().c_str());
    }
    for (ReloadDone& done : waiters) done(s);
  }
  UnloadRetired(absl::Now());
}

void ModelManager::RequestReload(ReloadDone done) {
  if (!has_repository()) {
    done(absl::FailedPreconditionError(
        "ReloadModels: this server serves one fixed model; start it with "
        "--model_repository to reload models"));
    return;
  }
  {
    absl::MutexLock lock(&mu_);
    if (maintenance_started_ && !stopped_) {
      reload_waiters_.push_back(std::move(done));
      return;
    }
  }
  done(absl::UnavailableError(
      "ReloadModels: the model lifecycle is not running (the server is "
      "warming up or stopping); retry"));
}

size_t ModelManager::pending_reloads() const {
  absl::ReaderMutexLock lock(&mu_);
  return reload_waiters_.size();
}

void ModelManager::UnloadRetired(absl::Time now) {
  // Reload creates entries under this lock too: a model erased here is not
  // being worked on, and its series go before a reload can ask for them.
  absl::MutexLock lifecycle(&reload_mu_);
  std::vector<std::pair<std::string, std::shared_ptr<ServedVersion>>> unload;
  std::vector<std::string> erased;
  {
    absl::MutexLock lock(&mu_);
    for (auto model_it = models_.begin(); model_it != models_.end();) {
      ModelEntry& model = model_it->second;
      for (auto it = model.versions.begin(); it != model.versions.end();) {
        VersionEntry& v = it->second;
        const bool due =
            v.state == v1::MODEL_VERSION_STATE_RETIRED && v.served &&
            (now - std::max(v.retired_at, v.served->last_request()) >=
                 options_.repository.retired_idle ||
             now - v.retired_at >= options_.repository.retired_retention);
        // Only this map holds it: no request is queued or running on it,
        // and none can be routed to it while the lock is held.
        if (due && v.served.use_count() == 1) {
          // Gone from the listing, from /metrics and from routing in this
          // one step, so a step of its episodes is told so (and a scrape
          // no longer shows it) even while its weights are being freed.
          Add(&unloaded_stats_, v.served->queue().stats());
          gone_.push_back(
              {model_it->first, v.served->version(), v.served->fingerprint()});
          if (gone_.size() > kGoneVersionsRemembered) gone_.pop_front();
          options_.metrics->RemoveModelVersion(
              model_it->first, v.served->version(), v.served->fingerprint(),
              v.served->model().config().name,
              std::string(PrecisionName(v.served->model().precision())));
          unload.emplace_back(model_it->first, std::move(v.served));
          it = model.versions.erase(it);
        } else {
          ++it;
        }
      }
      // Only a model that left the repository goes: a listed one may be in
      // the middle of its first load.
      if (model.versions.empty() && !model.listed &&
          model_it->first != options_.repository.default_model) {
        erased.push_back(model_it->first);
        model_it = models_.erase(model_it);
      } else {
        ++model_it;
      }
    }
  }
  for (auto& [name, served] : unload) Unload(name, std::move(served));
  // After its versions' runners, which record into them, are gone.
  for (const std::string& name : erased) {
    options_.metrics->RemoveModel(name);
    std::fprintf(stderr,
                 "gcvla_server: model %s left the repository; its series "
                 "are removed from /metrics\n",
                 name.c_str());
  }
}

void ModelManager::Unload(const std::string& name,
                          std::shared_ptr<ServedVersion> served) {
  const int64_t version = served->version();
  const absl::Time idle_since = served->last_request();
  served.reset();  // stops its queue, frees the weights
  malloc_trim(0);  // hand the freed heap back to the system
  std::fprintf(stderr,
               "gcvla_server: model %s version %lld unloaded (last request "
               "%s)\n",
               name.c_str(), static_cast<long long>(version),
               idle_since == absl::InfinitePast()
                   ? "never"
                   : absl::FormatTime(idle_since).c_str());
}

void ModelManager::Stop() {
  {
    absl::MutexLock lock(&mu_);
    if (stopped_) return;
    stopped_ = true;
  }
  if (maintenance_.joinable()) maintenance_.join();
  std::vector<ReloadDone> waiters;
  {
    absl::MutexLock lock(&mu_);
    waiters.swap(reload_waiters_);
  }
  for (ReloadDone& done : waiters) {
    done(absl::UnavailableError("ReloadModels: the server is stopping"));
  }
  std::vector<std::shared_ptr<ServedVersion>> loaded;
  {
    absl::ReaderMutexLock lock(&mu_);
    for (const auto& [name, model] : models_) {
      for (const auto& [version, v] : model.versions) {
        if (v.served) loaded.push_back(v.served);
      }
    }
  }
  for (const auto& served : loaded) served->queue().Stop();
}

size_t ModelManager::queue_depth() const {
  absl::ReaderMutexLock lock(&mu_);
  size_t depth = 0;
  for (const auto& [name, model] : models_) {
    for (const auto& [version, v] : model.versions) {
      if (v.served) depth += v.served->queue().queue_depth();
    }
  }
  return depth;
}

absl::Time ModelManager::oldest_in_flight_batch_start() const {
  absl::ReaderMutexLock lock(&mu_);
  absl::Time oldest = absl::InfiniteFuture();
  for (const auto& [name, model] : models_) {
    for (const auto& [version, v] : model.versions) {
      if (v.served) {
        oldest =
            std::min(oldest, v.served->queue().oldest_in_flight_batch_start());
      }
    }
  }
  return oldest;
}

ActScheduler::Stats ModelManager::scheduler_stats() const {
  absl::ReaderMutexLock lock(&mu_);
  ActScheduler::Stats total = unloaded_stats_;
  for (const auto& [name, model] : models_) {
    for (const auto& [version, v] : model.versions) {
      if (v.served) Add(&total, v.served->queue().stats());
    }
  }
  return total;
}

void ModelManager::PublishMetrics() const {
  absl::ReaderMutexLock lock(&mu_);
  static constexpr v1::ModelVersionState kStates[] = {
      v1::MODEL_VERSION_STATE_LOADING, v1::MODEL_VERSION_STATE_WARMING,
      v1::MODEL_VERSION_STATE_SERVING, v1::MODEL_VERSION_STATE_RETIRED,
      v1::MODEL_VERSION_STATE_FAILED};
  for (const auto& [name, model] : models_) {
    size_t depth = 0;
    for (v1::ModelVersionState state : kStates) {
      int count = 0;
      for (const auto& [version, v] : model.versions) {
        count += v.state == state;
      }
      options_.metrics->SetModelVersionCount(name, StateName(state), count);
    }
    for (const auto& [version, v] : model.versions) {
      if (v.served) depth += v.served->queue().queue_depth();
    }
    model.series->queue_depth->Set(static_cast<double>(depth));
  }
}

}  // namespace gcvla
