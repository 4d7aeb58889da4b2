// EpisodeOwners: which tenants this process has served steps of which
// episode ids, so ReportOutcome can refuse a tenant that labels an episode
// only another tenant ran (PERMISSION_DENIED). A bounded, least recently
// used set of (tenant, episode_id) pairs: at most max_pairs, the oldest
// forgotten first. It is a refusal made early, not the guarantee: an
// episode this process does not know (after a restart, on another replica,
// or forgotten) is kUnknown and its report is accepted, because every
// rollout record carries its tenant and the loader keeps tenants apart
// (server/rollout_log.h). Thread-safe.
#ifndef GCVLA_SERVER_EPISODE_OWNERS_H_
#define GCVLA_SERVER_EPISODE_OWNERS_H_

#include <cstddef>
#include <list>
#include <string>
#include <utility>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"

namespace gcvla {

class EpisodeOwners {
 public:
  enum class Verdict {
    kRan,          // this tenant ran a step of the episode
    kRanByOthers,  // only other tenants did (as far as this process knows)
    kUnknown,      // nobody did, or it was forgotten
  };

  // `max_pairs` at least 1 (a smaller value is taken as 1).
  explicit EpisodeOwners(size_t max_pairs);

  // `tenant` was served a step of `episode_id`.
  void Record(absl::string_view tenant, absl::string_view episode_id);
  Verdict Check(absl::string_view tenant, absl::string_view episode_id) const;

  size_t size() const;

 private:
  using Pair = std::pair<std::string, std::string>;  // tenant, episode id

  void ForgetOldest() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const size_t max_pairs_;
  mutable absl::Mutex mu_;
  std::list<Pair> recent_ ABSL_GUARDED_BY(mu_);  // most recent first
  absl::flat_hash_map<Pair, std::list<Pair>::iterator> pairs_
      ABSL_GUARDED_BY(mu_);
  // How many remembered pairs name each episode id.
  absl::flat_hash_map<std::string, int> tenants_of_episode_
      ABSL_GUARDED_BY(mu_);
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_EPISODE_OWNERS_H_
