// ModelRouter: episode -> version. Reads a ModelTable (not owned) under its
// shared lock and answers which loaded version a request runs on (Route)
// and GetModelInfo (Info). It runs no HMAC and marks nothing used: the
// caller verifies the state and Touch()es the version after admission
// (PolicyService::Submit), so forged states never keep a version loaded.
// Thread-safety: any thread, any time; it holds no state of its own.
#ifndef GCVLA_SERVER_MODEL_ROUTER_H_
#define GCVLA_SERVER_MODEL_ROUTER_H_

#include <cstdint>
#include <memory>
#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "gcvla/v1/policy.pb.h"
#include "server/model_table.h"
#include "server/parsed_episode_state.h"
#include "server/served_version.h"

namespace gcvla {

class ModelRouter {
 public:
  // Where Route() sends a request.
  struct Routing {
    std::shared_ptr<ServedVersion> version;
    // Not OK when the request's state names no loaded version: the answer
    // (FAILED_PRECONDITION, naming the version serving now) once the state
    // verifies under `version`'s codec; a state that does not verify is
    // refused as edited or forged instead.
    absl::Status state_gone;
  };

  // `table` is not owned and must outlive the router.
  ModelRouter(const ModelTable* table, int max_episode_id_bytes)
      : table_(*table), max_episode_id_bytes_(max_episode_id_bytes) {}

  // The version a request runs on: the version its EpisodeState names
  // (`state` non-empty and well formed; the fingerprint it names, NOT
  // verified: the routed version's codec verifies it), else (an episode
  // start, or a malformed state, which that version's decoder refuses) the
  // one `spec` names, else the model's newest serving version.
  // INVALID_ARGUMENT "episode_id: ..." for an id that is empty or over
  // max_episode_id_bytes, checked first. NOT_FOUND "model.name: ..." /
  // "model.version: ..." for a model or version not served;
  // FAILED_PRECONDITION for a state naming no loaded version while the
  // model has no serving version, or for a version that takes no new
  // episodes; INVALID_ARGUMENT for a bad spec or a spec that contradicts
  // the state; UNAVAILABLE when the model has no serving version.
  absl::StatusOr<Routing> Route(const v1::ModelSpec& spec,
                                const ParsedEpisodeState& state,
                                const std::string& episode_id) const;
  // The spec'd version's ModelInfo (version 0: the serving one).
  absl::StatusOr<v1::ModelInfo> Info(const v1::ModelSpec& spec) const;

 private:
  using ModelEntry = ModelTable::ModelEntry;
  // The model `spec` names (empty: the default), its name in `name`.
  absl::StatusOr<const ModelEntry*> FindModel(const v1::ModelSpec& spec,
                                              std::string* name) const
      ABSL_SHARED_LOCKS_REQUIRED(table_.mu());
  // The serving version `version` names (0: the newest serving one).
  absl::StatusOr<std::shared_ptr<ServedVersion>> ForNewEpisode(
      const std::string& name, const ModelEntry& model, int64_t version) const
      ABSL_SHARED_LOCKS_REQUIRED(table_.mu());
  // The loaded version whose fingerprint the episode state names, else the
  // serving version that verifies it and why it cannot continue.
  absl::StatusOr<Routing> ForEpisodeState(const std::string& name,
                                          const ModelEntry& model,
                                          const v1::ModelSpec& spec,
                                          absl::string_view fingerprint) const
      ABSL_SHARED_LOCKS_REQUIRED(table_.mu());
  // The FAILED_PRECONDITION an episode on a gone version gets.
  absl::Status StateGone(const std::string& name, const ModelEntry& model,
                         absl::string_view fingerprint) const
      ABSL_SHARED_LOCKS_REQUIRED(table_.mu());

  const ModelTable& table_;
  const int max_episode_id_bytes_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_MODEL_ROUTER_H_
