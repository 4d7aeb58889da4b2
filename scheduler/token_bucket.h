#ifndef GCVLA_SCHEDULER_TOKEN_BUCKET_H_
#define GCVLA_SCHEDULER_TOKEN_BUCKET_H_

#include <algorithm>

#include "absl/time/time.h"

namespace gcvla {

// A rate bound: up to `burst` takes at once, refilled at `rate_per_second`.
// A default-constructed bucket (rate 0) never refuses. Not thread-safe: its
// owner locks it (SharedBatchScheduler holds it under its mutex).
class TokenBucket {
 public:
  TokenBucket() = default;
  // `rate_per_second` >= 0; `burst` > 0 when the rate is (the caller
  // validates); the bucket starts full.
  TokenBucket(double rate_per_second, double burst)
      : rate_per_second_(rate_per_second), burst_(burst), tokens_(burst) {}

  // Takes one token if there is one at `now`; whether it did.
  bool TryTake(absl::Time now) {
    if (rate_per_second_ <= 0.0) return true;
    if (last_ != absl::InfinitePast() && now > last_) {
      tokens_ =
          std::min(burst_, tokens_ + rate_per_second_ *
                                         absl::ToDoubleSeconds(now - last_));
    }
    last_ = std::max(last_, now);
    if (tokens_ < 1.0) return false;
    tokens_ -= 1.0;
    return true;
  }

  double rate_per_second() const { return rate_per_second_; }

 private:
  double rate_per_second_ = 0.0;
  double burst_ = 0.0;
  double tokens_ = 0.0;
  absl::Time last_ = absl::InfinitePast();
};

}  // namespace gcvla

#endif  // GCVLA_SCHEDULER_TOKEN_BUCKET_H_
