// PeerLogRateLimiter: the error-log budget of PolicyService, split by who
// caused the line. Each peer (a token's tenant, else a client address) gets
// `per_peer` lines and bytes per wall-clock second, and all of them
// together `total` (a LogRateLimiter): one client's flood spends its own
// budget and at most per_peer of the total, so another client's first
// error line still goes out. The peers seen in the current second are kept
// (at most max_peers; later ones share one budget), so memory is bounded
// whatever the keys. Thread-safe: Allow() may be called from any thread.
#ifndef GCVLA_SERVER_PEER_LOG_RATE_LIMITER_H_
#define GCVLA_SERVER_PEER_LOG_RATE_LIMITER_H_

#include <cstdint>
#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "server/auth_tokens.h"
#include "server/log_rate_limiter.h"

namespace gcvla {

class PeerLogRateLimiter {
 public:
  struct Options {
    // Every peer's lines together.
    LogRateLimiter::Options total;
    // One peer's lines; 0 or less lets none of its lines through.
    int lines_per_second_per_peer = 5;
    int64_t bytes_per_second_per_peer = 2 << 10;
    // Peers tracked per second; the ones after share one budget.
    int max_peers = 1024;
  };

  enum class Verdict {
    kLog,
    kLogLastForPeer,  // the peer's last line this second
    kLogLastForAll,   // the last line of anyone this second
    kSuppress,
  };

  explicit PeerLogRateLimiter(const Options& options)
      : options_(options), total_(options.total) {}

  // For one line of `line_bytes` caused by `peer` at `now`.
  Verdict Allow(absl::string_view peer, absl::Time now, int64_t line_bytes) {
    const int64_t second = absl::ToUnixSeconds(now);
    bool last_for_peer = false;
    {
      absl::MutexLock lock(&mu_);
      if (second != second_) {
        second_ = second;
        peers_.clear();
        shared_ = Budget{};
      }
      Budget* budget = &shared_;
      if (auto it = peers_.find(peer); it != peers_.end()) {
        budget = &it->second;
      } else if (peers_.size() < static_cast<size_t>(options_.max_peers)) {
        budget = &peers_[std::string(peer)];
      }
      const int line = ++budget->lines;
      const int64_t bytes_before = budget->bytes;
      budget->bytes += line_bytes;
      if (line > options_.lines_per_second_per_peer ||
          bytes_before >= options_.bytes_per_second_per_peer) {
        return Verdict::kSuppress;  // spends nothing of the total
      }
      last_for_peer =
          line == options_.lines_per_second_per_peer ||
          bytes_before + line_bytes >= options_.bytes_per_second_per_peer;
    }
    switch (total_.Allow(now, line_bytes)) {
      case LogRateLimiter::Verdict::kSuppress:
        return Verdict::kSuppress;
      case LogRateLimiter::Verdict::kLogLastThisSecond:
        return Verdict::kLogLastForAll;
      case LogRateLimiter::Verdict::kLog:
        break;
    }
    return last_for_peer ? Verdict::kLogLastForPeer : Verdict::kLog;
  }

 private:
  struct Budget {
    int lines = 0;
    int64_t bytes = 0;
  };

  const Options options_;
  LogRateLimiter total_;
  absl::Mutex mu_;
  int64_t second_ ABSL_GUARDED_BY(mu_) = 0;
  absl::flat_hash_map<std::string, Budget> peers_ ABSL_GUARDED_BY(mu_);
  Budget shared_ ABSL_GUARDED_BY(mu_);
};

// The peer an error line is charged to: "tenant:<name>" for a caller a
// token names (`known`: its tokens share one budget), else "ip:<address>"
// from gRPC's peer string ("ipv4:127.0.0.1:5000", "ipv6:[::1]:5000"), the
// port dropped: one client, many connections.
inline std::string PeerLogKey(const Caller* known, absl::string_view peer) {
  if (known != nullptr) return absl::StrCat("tenant:", known->tenant);
  const size_t port = peer.rfind(':');
  const size_t scheme = peer.find(':');
  if (port == absl::string_view::npos || port == scheme) {
    return absl::StrCat("ip:", peer);
  }
  return absl::StrCat("ip:", peer.substr(scheme + 1, port - scheme - 1));
}

}  // namespace gcvla

#endif  // GCVLA_SERVER_PEER_LOG_RATE_LIMITER_H_
