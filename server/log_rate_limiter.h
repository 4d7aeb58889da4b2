// LogRateLimiter: lets about `lines_per_second` log lines, and about
// `bytes_per_second` bytes of them, through per wall-clock second (a race
// at the second's edge may let a few more; the line that crosses the byte
// budget still goes out whole), so that an overload storm (every request
// refused) or a storm of long lines cannot flood stderr; the metrics still
// count every answer. Lock-free. Thread-safe: Allow() may be called from
// any thread.
#ifndef GCVLA_SERVER_LOG_RATE_LIMITER_H_
#define GCVLA_SERVER_LOG_RATE_LIMITER_H_

#include <atomic>
#include <cstdint>

#include "absl/time/time.h"

namespace gcvla {

class LogRateLimiter {
 public:
  struct Options {
    // 0 or less lets no line through.
    int lines_per_second = 20;
    // Bytes of lines (newline included) begun per second; 0 or less lets
    // no line through.
    int64_t bytes_per_second = 8 << 10;
  };

  enum class Verdict { kLog, kLogLastThisSecond, kSuppress };

  explicit LogRateLimiter(const Options& options) : options_(options) {}

  // For one line of `line_bytes` at `now`: kLogLastThisSecond for the last
  // line allowed in `now`'s second (the caller says that more are
  // suppressed), kSuppress after it.
  Verdict Allow(absl::Time now, int64_t line_bytes) {
    const int64_t second = absl::ToUnixSeconds(now);
    int64_t current = second_.load(std::memory_order_relaxed);
    if (current != second && second_.compare_exchange_strong(current, second)) {
      lines_.store(0, std::memory_order_relaxed);
      bytes_.store(0, std::memory_order_relaxed);
    }
    const int line = lines_.fetch_add(1, std::memory_order_relaxed) + 1;
    const int64_t bytes_before =
        bytes_.fetch_add(line_bytes, std::memory_order_relaxed);
    if (line > options_.lines_per_second ||
        bytes_before >= options_.bytes_per_second) {
      return Verdict::kSuppress;
    }
    return line == options_.lines_per_second ||
                   bytes_before + line_bytes >= options_.bytes_per_second
               ? Verdict::kLogLastThisSecond
               : Verdict::kLog;
  }

 private:
  const Options options_;
  std::atomic<int64_t> second_{0};
  std::atomic<int> lines_{0};
  std::atomic<int64_t> bytes_{0};
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_LOG_RATE_LIMITER_H_
