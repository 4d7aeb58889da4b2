#include "server/log_rate_limiter.h"

#include <gtest/gtest.h>

namespace gcvla {
namespace {

using Verdict = LogRateLimiter::Verdict;

TEST(LogRateLimiterTest, ThreeLinesPerSecondThenSuppressedUntilNextSecond) {
  LogRateLimiter limiter(3);
  const absl::Time t0 = absl::FromUnixSeconds(1000);
  EXPECT_EQ(limiter.Allow(t0), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0 + absl::Milliseconds(1)), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0 + absl::Milliseconds(2)),
            Verdict::kLogLastThisSecond);
  EXPECT_EQ(limiter.Allow(t0 + absl::Milliseconds(3)), Verdict::kSuppress);
  EXPECT_EQ(limiter.Allow(t0 + absl::Milliseconds(999)), Verdict::kSuppress);
  EXPECT_EQ(limiter.Allow(t0 + absl::Seconds(1)), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0 + absl::Seconds(1)), Verdict::kLog);
  EXPECT_EQ(limiter.Allow(t0 + absl::Seconds(1)), Verdict::kLogLastThisSecond);
  EXPECT_EQ(limiter.Allow(t0 + absl::Seconds(5)), Verdict::kLog);
}

}  // namespace
}  // namespace gcvla
