#include "server/episode_owners.h"

#include <algorithm>

namespace gcvla {

EpisodeOwners::EpisodeOwners(size_t max_pairs)
    : max_pairs_(std::max<size_t>(max_pairs, 1)) {}

void EpisodeOwners::Record(absl::string_view tenant,
                           absl::string_view episode_id) {
  Pair pair(tenant, episode_id);
  absl::MutexLock lock(&mu_);
  if (auto it = pairs_.find(pair); it != pairs_.end()) {
    recent_.splice(recent_.begin(), recent_, it->second);
    return;
  }
  if (pairs_.size() >= max_pairs_) ForgetOldest();
  recent_.push_front(pair);
  ++tenants_of_episode_[pair.second];
  pairs_.emplace(std::move(pair), recent_.begin());
}

void EpisodeOwners::ForgetOldest() {
  const Pair& oldest = recent_.back();
  auto count = tenants_of_episode_.find(oldest.second);
  if (--count->second == 0) tenants_of_episode_.erase(count);
  pairs_.erase(oldest);
  recent_.pop_back();
}

EpisodeOwners::Verdict EpisodeOwners::Check(
    absl::string_view tenant, absl::string_view episode_id) const {
  const Pair pair(tenant, episode_id);
  absl::MutexLock lock(&mu_);
  if (pairs_.contains(pair)) return Verdict::kRan;
  return tenants_of_episode_.contains(pair.second) ? Verdict::kRanByOthers
                                                   : Verdict::kUnknown;
}

size_t EpisodeOwners::size() const {
  absl::MutexLock lock(&mu_);
  return pairs_.size();
}

}  // namespace gcvla
