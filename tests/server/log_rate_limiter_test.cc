#include "server/log_rate_limiter.h"

#include <gtest/gtest.h>

namespace gcvla {
namespace {

using Verdict = LogRateLimiter::Verdict;

TEST(LogRateLimiterTest, ThreeLinesPerSecondThenSuppressedUntilNextSecond) {
  LogRateLimiter limiter({/*lines_per_second=*/3, /*bytes_per_second=*/8192});
  const absl::Time t0 = absl::FromUnixSeconds(1000);
  EXPECT_EQ(limiter.Allow(t0, 100), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0 + absl::Milliseconds(1), 100), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0 + absl::Milliseconds(2), 100),
            Verdict::kLogLastThisSecond);
  EXPECT_EQ(limiter.Allow(t0 + absl::Milliseconds(3), 100), Verdict::kSuppress);
  EXPECT_EQ(limiter.Allow(t0 + absl::Milliseconds(999), 100),
            Verdict::kSuppress);
  EXPECT_EQ(limiter.Allow(t0 + absl::Seconds(1), 100), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0 + absl::Seconds(1), 100), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0 + absl::Seconds(1), 100),
            Verdict::kLogLastThisSecond);
  EXPECT_EQ(limiter.Allow(t0 + absl::Seconds(5), 100), Verdict::kLog);
}

TEST(LogRateLimiterTest, LongLinesAreBoundedByBytesPerSecond) {
  LogRateLimiter limiter({/*lines_per_second=*/100, /*bytes_per_second=*/1000});
  const absl::Time t0 = absl::FromUnixSeconds(2000);
  // 400 + 400 bytes fit; the third line crosses 1000 and is the last.
  EXPECT_EQ(limiter.Allow(t0, 400), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0, 400), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0, 400), Verdict::kLogLastThisSecond);
  EXPECT_EQ(limiter.Allow(t0, 10), Verdict::kSuppress);
  EXPECT_EQ(limiter.Allow(t0 + absl::Milliseconds(900), 10),
            Verdict::kSuppress);
  EXPECT_EQ(limiter.Allow(t0 + absl::Seconds(1), 400), Verdict::kLog);
}

TEST(LogRateLimiterTest, BytesLoggedPerSecondStayWithinBudgetPlusOneLine) {
  LogRateLimiter limiter({/*lines_per_second=*/1000000,
                          /*bytes_per_second=*/16384});
  const absl::Time t0 = absl::FromUnixSeconds(3000);
  int64_t logged_bytes = 0;
  for (int i = 0; i < 10000; ++i) {
    if (limiter.Allow(t0 + absl::Microseconds(50 * i), 1500) !=
        Verdict::kSuppress) {
      logged_bytes += 1500;
    }
  }
  // 10000 lines in half a second: 11 lines (16500 bytes) get through.
  EXPECT_EQ(logged_bytes, 16500);
}

TEST(LogRateLimiterTest, LineThatFillsTheBudgetExactlyIsTheLast) {
  LogRateLimiter limiter({/*lines_per_second=*/100, /*bytes_per_second=*/800});
  const absl::Time t0 = absl::FromUnixSeconds(4000);
  EXPECT_EQ(limiter.Allow(t0, 400), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0, 400), Verdict::kLogLastThisSecond);
  EXPECT_EQ(limiter.Allow(t0, 1), Verdict::kSuppress);
}

TEST(LogRateLimiterTest, ZeroBudgetsLogNothing) {
  const absl::Time t0 = absl::FromUnixSeconds(5000);
  EXPECT_EQ(LogRateLimiter({0, 8192}).Allow(t0, 10), Verdict::kSuppress);
  EXPECT_EQ(LogRateLimiter({20, 0}).Allow(t0, 10), Verdict::kSuppress);
}

}  // namespace
}  // namespace gcvla
