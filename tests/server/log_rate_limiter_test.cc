#include "server/log_rate_limiter.h"

#include <gtest/gtest.h>

#include "server/peer_log_rate_limiter.h"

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

using PeerVerdict = PeerLogRateLimiter::Verdict;

PeerLogRateLimiter::Options PeerOptions() {
  PeerLogRateLimiter::Options options;
  options.total = {/*lines_per_second=*/10, /*bytes_per_second=*/1 << 20};
  options.lines_per_second_per_peer = 3;
  options.bytes_per_second_per_peer = 1 << 20;
  options.max_peers = 4;
  return options;
}

TEST(PeerLogRateLimiterTest, OnePeersFloodLeavesAnotherPeersFirstLine) {
  PeerLogRateLimiter limiter(PeerOptions());
  const absl::Time t0 = absl::FromUnixSeconds(3000);
  EXPECT_EQ(limiter.Allow("ip:10.0.0.1", t0, 100), PeerVerdict::kLog);
  EXPECT_EQ(limiter.Allow("ip:10.0.0.1", t0, 100), PeerVerdict::kLog);
  EXPECT_EQ(limiter.Allow("ip:10.0.0.1", t0, 100),
            PeerVerdict::kLogLastForPeer);
  for (int i = 0; i < 1000; ++i) {
    ASSERT_EQ(limiter.Allow("ip:10.0.0.1", t0, 100), PeerVerdict::kSuppress);
  }
  // The flood spent 3 of the 10 lines the whole server has this second.
  EXPECT_EQ(limiter.Allow("token:abc", t0, 100), PeerVerdict::kLog);
  EXPECT_EQ(limiter.Allow("ip:10.0.0.1", t0 + absl::Seconds(1), 100),
            PeerVerdict::kLog);
}

TEST(PeerLogRateLimiterTest, ManyPeersAreBoundedByTheTotal) {
  PeerLogRateLimiter limiter(PeerOptions());
  const absl::Time t0 = absl::FromUnixSeconds(4000);
  int logged = 0;
  PeerVerdict last = PeerVerdict::kSuppress;
  for (int peer = 0; peer < 100; ++peer) {
    for (int i = 0; i < 3; ++i) {
      const PeerVerdict v =
          limiter.Allow("ip:10.0.1." + std::to_string(peer), t0, 100);
      if (v != PeerVerdict::kSuppress) {
        ++logged;
        last = v;
      }
    }
  }
  EXPECT_EQ(logged, 10);
  EXPECT_EQ(last, PeerVerdict::kLogLastForAll);
}

TEST(PeerLogRateLimiterTest, PeersBeyondTheTrackedOnesShareOneBudget) {
  PeerLogRateLimiter::Options options = PeerOptions();
  options.total.lines_per_second = 1000;
  PeerLogRateLimiter limiter(options);
  const absl::Time t0 = absl::FromUnixSeconds(5000);
  for (int peer = 0; peer < 4; ++peer) {
    EXPECT_EQ(limiter.Allow("ip:a" + std::to_string(peer), t0, 100),
              PeerVerdict::kLog);
  }
  // Peers 5, 6, 7, ... share one budget of 3 lines.
  int logged = 0;
  for (int peer = 4; peer < 50; ++peer) {
    logged += limiter.Allow("ip:a" + std::to_string(peer), t0, 100) !=
              PeerVerdict::kSuppress;
  }
  EXPECT_EQ(logged, 3);
}

TEST(PeerLogRateLimiterTest, BytesPerPeerBoundLongLines) {
  PeerLogRateLimiter::Options options = PeerOptions();
  options.lines_per_second_per_peer = 100;
  options.bytes_per_second_per_peer = 1000;
  PeerLogRateLimiter limiter(options);
  const absl::Time t0 = absl::FromUnixSeconds(6000);
  EXPECT_EQ(limiter.Allow("p", t0, 600), PeerVerdict::kLog);
  EXPECT_EQ(limiter.Allow("p", t0, 600), PeerVerdict::kLogLastForPeer);
  EXPECT_EQ(limiter.Allow("p", t0, 10), PeerVerdict::kSuppress);
  EXPECT_EQ(limiter.Allow("q", t0, 600), PeerVerdict::kLog);
}

TEST(PeerLogKeyTest, TokensOfOneTenantShareAKeyAndAddressesDropThePort) {
  const Caller lab_a{kAllRoles, "lab", 2.0};
  const Caller lab_b{static_cast<RoleSet>(Role::kClient), "lab", 2.0};
  const Caller other{kAllRoles, "other", 1.0};
  EXPECT_EQ(PeerLogKey(&lab_a, "ipv4:10.0.0.1:5000"), "tenant:lab");
  EXPECT_EQ(PeerLogKey(&lab_a, "ipv4:10.0.0.1:5000"),
            PeerLogKey(&lab_b, "ipv4:10.0.0.2:6000"));
  EXPECT_NE(PeerLogKey(&lab_a, "ipv4:10.0.0.1:5000"),
            PeerLogKey(&other, "ipv4:10.0.0.1:5000"));
  EXPECT_EQ(PeerLogKey(nullptr, "ipv4:10.0.0.1:5000"), "ip:10.0.0.1");
  EXPECT_EQ(PeerLogKey(nullptr, "ipv4:10.0.0.1:5001"), "ip:10.0.0.1");
  EXPECT_EQ(PeerLogKey(nullptr, "ipv6:[::1]:5000"), "ip:[::1]");
  EXPECT_EQ(PeerLogKey(nullptr, "unix:/tmp/sock"), "ip:unix:/tmp/sock");
}

}  // namespace
}  // namespace gcvla
