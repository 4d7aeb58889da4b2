#include "scheduler/testing/fake_clock.h"

#include <algorithm>

namespace gcvla::test_util {

FakeClock::FakeClock(absl::Time start)
    : now_unix_ns_(absl::ToUnixNanos(start)) {}

absl::Time FakeClock::Now() { return NowNoLock(); }

absl::Time FakeClock::NowNoLock() const {
  return absl::FromUnixNanos(now_unix_ns_.load());
}

bool FakeClock::AwaitWithDeadline(absl::Mutex* mu,
                                  const absl::Condition& condition,
                                  absl::Time deadline) {
  if (deadline == absl::InfiniteFuture()) {
    mu->Await(condition);
    return true;
  }
  const Waiter waiter{mu, deadline};
  {
    absl::MutexLock lock(&mu_);
    waiters_.push_back(&waiter);
  }
  // absl::Mutex re-evaluates a waiter's condition only when `mu` is released,
  // so AdvanceTime() releases each waiter's mutex after moving time.
  auto reached = [this, &condition, deadline] {
    return condition.Eval() || NowNoLock() >= deadline;
  };
  mu->Await(absl::Condition(&reached));
  {
    absl::MutexLock lock(&mu_);
    waiters_.erase(std::find(waiters_.begin(), waiters_.end(), &waiter));
  }
  return condition.Eval();
}

void FakeClock::AdvanceTime(absl::Duration duration) {
  std::vector<absl::Mutex*> to_wake;
  {
    absl::MutexLock lock(&mu_);
    now_unix_ns_ +=
        absl::ToInt64Nanoseconds(std::max(duration, absl::ZeroDuration()));
    for (const Waiter* waiter : waiters_) {
      if (std::find(to_wake.begin(), to_wake.end(), waiter->mu) ==
          to_wake.end()) {
        to_wake.push_back(waiter->mu);
      }
    }
  }
  // Outside mu_: waiters take mu_ while holding their own mutex.
  for (absl::Mutex* mu : to_wake) {
    mu->Lock();
    mu->Unlock();
  }
}

int FakeClock::num_timed_waiters() {
  absl::MutexLock lock(&mu_);
  return NumTimedWaitersLocked();
}

bool FakeClock::BlockUntilTimedWaiters(int count, absl::Duration real_timeout) {
  absl::MutexLock lock(&mu_);
  auto enough = [this, count]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return NumTimedWaitersLocked() >= count;
  };
  return mu_.AwaitWithTimeout(absl::Condition(&enough), real_timeout);
}

int FakeClock::NumTimedWaitersLocked() const {
  const absl::Time now = NowNoLock();
  return static_cast<int>(
      std::count_if(waiters_.begin(), waiters_.end(),
                    [now](const Waiter* w) { return w->deadline > now; }));
}

}  // namespace gcvla::test_util
