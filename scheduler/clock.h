#ifndef GCVLA_SCHEDULER_CLOCK_H_
#define GCVLA_SCHEDULER_CLOCK_H_

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace gcvla {

// The scheduler's source of time and the only place where it waits for time
// to pass, so that a test can substitute a FakeClock and move batch timeouts
// one microsecond at a time. Clock::Real() is the wall clock.
//
// Threads: implementations are thread-safe; Clock::Real() is never destroyed.
class Clock {
 public:
  virtual ~Clock() = default;

  virtual absl::Time Now() = 0;

  // Like absl::Mutex::AwaitWithDeadline() with the deadline read on this
  // clock: blocks until `condition` holds or Now() >= `deadline`, and returns
  // whether `condition` holds. `mu` is held on entry and on return and is
  // released while blocked. absl::InfiniteFuture() waits for the condition
  // alone.
  virtual bool AwaitWithDeadline(absl::Mutex* mu,
                                 const absl::Condition& condition,
                                 absl::Time deadline)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) = 0;

  // The process-wide wall clock (absl::Now()).
  static Clock* Real();
};

}  // namespace gcvla

#endif  // GCVLA_SCHEDULER_CLOCK_H_
