#include "server/stall_watchdog.h"

#include <utility>

namespace gcvla {

StallWatchdog::StallWatchdog(const Options& options, OldestStart oldest_start,
                             OnChange on_change)
    : options_(options),
      oldest_start_(std::move(oldest_start)),
      on_change_(std::move(on_change)),
      thread_([this] { Loop(); }) {}

StallWatchdog::~StallWatchdog() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
  }
  thread_.join();
}

void StallWatchdog::Loop() {
  absl::Duration last_running = absl::ZeroDuration();
  while (true) {
    {
      absl::MutexLock lock(&mu_);
      if (mu_.AwaitWithTimeout(absl::Condition(&stopping_),
                               options_.poll_interval)) {
        return;
      }
    }
    // Negative (minus infinity) when no batch runs.
    const absl::Duration running = absl::Now() - oldest_start_();
    const bool stalled = running > options_.timeout;
    if (stalled != stalled_.exchange(stalled)) {
      on_change_(stalled, stalled ? running : last_running);
    }
    if (running > absl::ZeroDuration()) last_running = running;
  }
}

}  // namespace gcvla
