#include "scheduler/testing/fake_clock.h"

#include <thread>

#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"
#include "gtest/gtest.h"

namespace gcvla::test_util {
namespace {

TEST(FakeClockTest, NowMovesOnlyWithAdvanceTime) {
  const absl::Time start = absl::FromUnixSeconds(100);
  FakeClock clock(start);
  EXPECT_EQ(clock.Now(), start);
  clock.AdvanceTime(absl::Microseconds(7));
  EXPECT_EQ(clock.Now(), start + absl::Microseconds(7));
  clock.AdvanceTime(-absl::Seconds(1));  // time never runs backwards
  EXPECT_EQ(clock.Now(), start + absl::Microseconds(7));
}

// A waiter on a condition that never holds returns exactly when fake time
// reaches its deadline, and reports that the condition did not hold.
TEST(FakeClockTest, AwaitWithDeadlineWakesExactlyAtTheDeadline) {
  FakeClock clock;
  absl::Mutex mu;
  const bool never = false;
  const absl::Time deadline = clock.Now() + absl::Microseconds(100);
  absl::Notification returned;
  bool condition_held = true;
  std::thread waiter([&] {
    absl::MutexLock lock(&mu);
    condition_held =
        clock.AwaitWithDeadline(&mu, absl::Condition(&never), deadline);
    returned.Notify();
  });

  ASSERT_TRUE(clock.BlockUntilTimedWaiters(1));
  clock.AdvanceTime(absl::Microseconds(99));
  ASSERT_TRUE(clock.BlockUntilTimedWaiters(1));
  EXPECT_FALSE(returned.HasBeenNotified());

  clock.AdvanceTime(absl::Microseconds(1));
  EXPECT_TRUE(returned.WaitForNotificationWithTimeout(absl::Seconds(10)));
  waiter.join();
  EXPECT_FALSE(condition_held);
  EXPECT_EQ(clock.num_timed_waiters(), 0);
}

TEST(FakeClockTest, AwaitWithDeadlineReturnsTrueWhenTheConditionHolds) {
  FakeClock clock;
  absl::Mutex mu;
  bool ready = false;
  bool condition_held = false;
  const absl::Time start = clock.Now();
  std::thread waiter([&] {
    absl::MutexLock lock(&mu);
    condition_held = clock.AwaitWithDeadline(&mu, absl::Condition(&ready),
                                             start + absl::Seconds(1));
  });
  ASSERT_TRUE(clock.BlockUntilTimedWaiters(1));
  {
    absl::MutexLock lock(&mu);
    ready = true;
  }
  waiter.join();
  EXPECT_TRUE(condition_held);
  EXPECT_EQ(clock.Now(), start);
}

TEST(FakeClockTest, AwaitWithAPassedDeadlineReturnsAtOnce) {
  FakeClock clock;
  absl::Mutex mu;
  const bool never = false;
  absl::MutexLock lock(&mu);
  EXPECT_FALSE(
      clock.AwaitWithDeadline(&mu, absl::Condition(&never), clock.Now()));
  EXPECT_EQ(clock.num_timed_waiters(), 0);
}

}  // namespace
}  // namespace gcvla::test_util
