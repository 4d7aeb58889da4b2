#ifndef GCVLA_SCHEDULER_TESTING_FAKE_CLOCK_H_
#define GCVLA_SCHEDULER_TESTING_FAKE_CLOCK_H_

#include <atomic>
#include <cstdint>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "scheduler/clock.h"

namespace gcvla::test_util {

// A Clock that moves only when a test calls AdvanceTime(), so batch timeouts
// can be checked to the microsecond. AdvanceTime() wakes every thread in
// AwaitWithDeadline() whose deadline it reaches, and no other time does;
// BlockUntilTimedWaiters() lets a test wait until the scheduler's workers are
// parked on a deadline, i.e. have done all they can at the current time.
//
// Threads: thread-safe. A mutex passed to AwaitWithDeadline() must outlive any
// AdvanceTime() that runs while a thread waits on it.
class FakeClock : public Clock {
 public:
  explicit FakeClock(absl::Time start = absl::FromUnixSeconds(1'700'000'000));

  absl::Time Now() override;
  bool AwaitWithDeadline(absl::Mutex* mu, const absl::Condition& condition,
                         absl::Time deadline) override
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);

  // Moves time forward by `duration` (a negative one counts as zero) and
  // wakes the waiters whose deadline is now reached before returning.
  void AdvanceTime(absl::Duration duration);

  // Threads in AwaitWithDeadline() whose finite deadline is still ahead.
  int num_timed_waiters();
  // Blocks until num_timed_waiters() >= `count` or `real_timeout` of wall
  // time passes; returns whether the count was reached.
  bool BlockUntilTimedWaiters(int count,
                              absl::Duration real_timeout = absl::Seconds(10));

 private:
  struct Waiter {
    absl::Mutex* mu;
    absl::Time deadline;
  };

  absl::Time NowNoLock() const;
  int NumTimedWaitersLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  // Atomic so that waiters' conditions can read it while absl::Mutex
  // evaluates them, where taking another lock is not allowed.
  std::atomic<int64_t> now_unix_ns_;
  absl::Mutex mu_;
  std::vector<const Waiter*> waiters_ ABSL_GUARDED_BY(mu_);
};

}  // namespace gcvla::test_util

#endif  // GCVLA_SCHEDULER_TESTING_FAKE_CLOCK_H_
