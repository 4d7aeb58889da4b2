// LogRateLimiter: lets about `lines_per_second` log lines through per
// wall-clock second (a race at the second's edge may let a few more), so that
// an overload storm (every request refused) cannot flood stderr; the metrics
// still count every answer. Lock-free. Thread-safe: Allow() may be called from
// any thread.
#ifndef GCVLA_SERVER_LOG_RATE_LIMITER_H_
#define GCVLA_SERVER_LOG_RATE_LIMITER_H_

#include <atomic>
#include <cstdint>

#include "absl/time/time.h"

namespace gcvla {

class LogRateLimiter {
 public:
  enum class Verdict { kLog, kLogLastThisSecond, kSuppress };

  explicit LogRateLimiter(int lines_per_second)
      : lines_per_second_(lines_per_second) {}

  // kLogLastThisSecond for the last line allowed in `now`'s second (the
  // caller says that more are suppressed), kSuppress after it.
  Verdict Allow(absl::Time now) {
    const int64_t second = absl::ToUnixSeconds(now);
    int64_t current = second_.load(std::memory_order_relaxed);
    if (current != second && second_.compare_exchange_strong(current, second)) {
      lines_.store(0, std::memory_order_relaxed);
    }
    const int line = lines_.fetch_add(1, std::memory_order_relaxed) + 1;
    if (line < lines_per_second_) return Verdict::kLog;
    return line == lines_per_second_ ? Verdict::kLogLastThisSecond
                                     : Verdict::kSuppress;
  }

 private:
  const int lines_per_second_;
  std::atomic<int64_t> second_{0};
  std::atomic<int> lines_{0};
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_LOG_RATE_LIMITER_H_
