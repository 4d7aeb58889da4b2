// StreamIdleTimer on gRPC's real alarms: a wait that ends in time never
// runs on_idle, one that does not runs it once and Disarm() then says the
// stream is the timer's; a timer destroyed with a wait armed runs nothing.
// Waits on notifications, never on time.
#include "server/stream_idle_timer.h"

#include <gtest/gtest.h>

#include <atomic>
#include <memory>

#include "absl/synchronization/notification.h"

namespace gcvla {
namespace {

TEST(StreamIdleTimerTest, AWaitPastTheTimeoutRunsOnIdleOnce) {
  std::atomic<int> idle{0};
  absl::Notification ran;
  StreamIdleTimer timer(absl::Milliseconds(1), [&] {
    ++idle;
    ran.Notify();
  });
  timer.Arm();
  ASSERT_TRUE(ran.WaitForNotificationWithTimeout(absl::Seconds(60)));
  EXPECT_FALSE(timer.Disarm());  // the stream is the timer's to finish
  timer.Arm();                   // a closed stream is never idle again
  EXPECT_FALSE(timer.Disarm());
  EXPECT_EQ(idle, 1);
}

TEST(StreamIdleTimerTest, AWaitThatEndsInTimeRunsNothing) {
  std::atomic<int> idle{0};
  auto timer =
      std::make_unique<StreamIdleTimer>(absl::Hours(1), [&] { ++idle; });
  for (int read = 0; read < 3; ++read) {
    timer->Arm();
    EXPECT_TRUE(timer->Disarm());
  }
  timer->Arm();
  timer.reset();  // with a wait armed: its alarm is cancelled
  EXPECT_EQ(idle, 0);
}

TEST(StreamIdleTimerTest, NoTimeoutNeverArms) {
  StreamIdleTimer timer(absl::InfiniteDuration(), [] { FAIL(); });
  timer.Arm();
  EXPECT_TRUE(timer.Disarm());
}

}  // namespace
}  // namespace gcvla
