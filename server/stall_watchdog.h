// StallWatchdog: notices a model worker stuck in a batch. A thread reads,
// every poll_interval, when the longest-running batch started; once that is
// more than `timeout` ago the watchdog is stalled, and it is no longer once
// that batch returns. Each change is reported to `on_change` (on the
// watchdog's thread). PolicyServer turns a stall into NOT_SERVING on health
// and /readyz, so a load balancer sends new episodes elsewhere while queued
// requests run out their deadlines.
// Thread-safety: stalled() from any thread; destruction joins the thread and
// must not happen inside on_change.
#ifndef GCVLA_SERVER_STALL_WATCHDOG_H_
#define GCVLA_SERVER_STALL_WATCHDOG_H_

#include <atomic>
#include <functional>
#include <thread>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace gcvla {

class StallWatchdog {
 public:
  struct Options {
    absl::Duration timeout = absl::Seconds(30);              // > 0
    absl::Duration poll_interval = absl::Milliseconds(250);  // > 0
  };
  // When the longest-running batch started (absl::Now()'s time base);
  // absl::InfiniteFuture() when none runs.
  using OldestStart = std::function<absl::Time()>;
  // `running` is how long the oldest batch had run when the state changed
  // (for a recovery: when it was last seen running).
  using OnChange = std::function<void(bool stalled, absl::Duration running)>;

  StallWatchdog(const Options& options, OldestStart oldest_start,
                OnChange on_change);
  ~StallWatchdog();
  StallWatchdog(const StallWatchdog&) = delete;
  StallWatchdog& operator=(const StallWatchdog&) = delete;

  bool stalled() const { return stalled_.load(); }

 private:
  void Loop();

  const Options options_;
  const OldestStart oldest_start_;
  const OnChange on_change_;
  std::atomic<bool> stalled_{false};
  absl::Mutex mu_;
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::thread thread_;  // last: starts once the rest is set
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_STALL_WATCHDOG_H_
