#include "server/stream_idle_timer.h"

#include <utility>

namespace gcvla {

StreamIdleTimer::StreamIdleTimer(absl::Duration timeout,
                                 std::function<void()> on_idle)
    : timeout_(timeout), shared_(std::make_shared<Shared>()) {
  shared_->on_idle = std::move(on_idle);
}

StreamIdleTimer::~StreamIdleTimer() {
  {
    absl::MutexLock lock(&shared_->mu);
    shared_->gone = true;
  }
  // Its callback, whenever it runs, finds the timer gone.
  DropAlarm();
}

void StreamIdleTimer::DropAlarm() {
  if (alarm_ == nullptr) return;
  alarm_->Cancel();
  alarm_.reset();
}

void StreamIdleTimer::Arm() {
  if (timeout_ == absl::InfiniteDuration()) return;
  const uint64_t wait = ++waits_;
  {
    absl::MutexLock lock(&shared_->mu);
    if (shared_->idle) return;
    shared_->waiting = wait;
  }
  DropAlarm();
  alarm_ = std::make_shared<grpc::Alarm>();
  alarm_->Set(absl::ToChronoTime(absl::Now() + timeout_),
              [weak = std::weak_ptr<Shared>(shared_), wait,
               alarm = alarm_](bool fired) mutable {
                OnAlarm(weak, wait, fired);
                // Last thing the callback does; when the timer let go
                // first, this destroys the alarm (a callback may).
                alarm.reset();
              });
}

bool StreamIdleTimer::Disarm() {
  {
    absl::MutexLock lock(&shared_->mu);
    if (shared_->idle) return false;
    shared_->waiting = 0;
  }
  DropAlarm();
  return true;
}

void StreamIdleTimer::OnAlarm(const std::weak_ptr<Shared>& weak, uint64_t wait,
                              bool fired) {
  if (!fired) return;  // cancelled: the wait ended or the timer is gone
  const std::shared_ptr<Shared> shared = weak.lock();
  if (shared == nullptr) return;
  {
    absl::MutexLock lock(&shared->mu);
    if (shared->gone || shared->idle || shared->waiting != wait) return;
    shared->idle = true;
    shared->waiting = 0;
  }
  // The reactor cannot be deleted before on_idle's Finish: nothing else
  // finishes it now (Disarm() says so), and OnDone follows Finish.
  shared->on_idle();
}

}  // namespace gcvla
