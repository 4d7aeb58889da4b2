// ModelMaintenance: the maintenance thread, which owns the model lifecycle
// after start-up: every tick it runs the reload that was asked for
// (RequestReload) or is due (poll_interval), then unloads retired versions.
// Requests made while a reload runs share the next one (retries coalesce).
// Its own lock guards only its waiters and flags; the reload and unload
// callbacks run on its thread with no lock held. Thread-safety: any thread;
// Stop once from any thread but the maintenance thread (idempotent).
#ifndef GCVLA_SERVER_MODEL_MAINTENANCE_H_
#define GCVLA_SERVER_MODEL_MAINTENANCE_H_

#include <cstddef>
#include <functional>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"

namespace gcvla {

class ModelMaintenance {
 public:
  // A hot reload; `retry_failed`: a requested one (ReloadModels) retries
  // FAILED versions whose files did not change.
  using Reload = std::function<absl::Status(bool retry_failed)>;
  using UnloadRetired = std::function<void(absl::Time now)>;
  using ReloadDone = std::function<void(const absl::Status&)>;

  // How often a reload is due by itself; zero: only when asked for.
  ModelMaintenance(absl::Duration poll_interval, Reload reload,
                   UnloadRetired unload_retired);
  ~ModelMaintenance();  // Stop()s

  // Starts the thread; no-op once started or after Stop.
  void Start();
  // Asks the thread for a reload; `done` runs on that thread with its
  // status once a reload that began after this call has finished. At once,
  // on this thread: UNAVAILABLE before Start or after Stop. `done` must not
  // block.
  void RequestReload(ReloadDone done);
  // Reload requests waiting for the next reload to begin.
  size_t pending_reloads() const;
  // The thread's id (default-constructed before Start).
  std::thread::id thread_id() const { return thread_.get_id(); }
  // Joins the thread, then answers the waiters left UNAVAILABLE. Idempotent.
  void Stop();

 private:
  // The thread's wake-up condition.
  bool DueLocked() const ABSL_SHARED_LOCKS_REQUIRED(mu_) {
    return stopped_ || !waiters_.empty();
  }
  void Run();
  // One pass: the reload asked for or due, then UnloadRetired.
  void Step(std::vector<ReloadDone> waiters, bool poll_due);

  const absl::Duration poll_interval_;
  const Reload reload_;
  const UnloadRetired unload_retired_;
  mutable absl::Mutex mu_;
  bool stopped_ ABSL_GUARDED_BY(mu_) = false;
  bool started_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<ReloadDone> waiters_ ABSL_GUARDED_BY(mu_);
  std::thread thread_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_MODEL_MAINTENANCE_H_
