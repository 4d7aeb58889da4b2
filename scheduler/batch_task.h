#ifndef GCVLA_SCHEDULER_BATCH_TASK_H_
#define GCVLA_SCHEDULER_BATCH_TASK_H_

#include <string>

#include "absl/status/status.h"
#include "absl/time/time.h"

namespace gcvla {

// Scheduling classes ("levels"), most urgent first. A batch takes every
// queued kHigh task of its queue before any kNormal one; one batch may hold
// both. Each level has its own queue bound (SharedBatchScheduler::Options).
enum class Priority : int {
  kHigh = 0,
  kNormal = 1,
};
inline constexpr int kNumPriorities = 2;

template <typename TaskType>
class SharedBatchScheduler;

// The tenant of a task that names none: every request of a server without
// tokens.
inline const std::string& DefaultTenant() {
  static const std::string* const name = new std::string("default");
  return *name;
}

// One request as the SharedBatchScheduler sees it: a deadline, a priority, a
// tenant, a way to ask whether the caller gave up, and a way to be told it
// was dropped. The
// payload lives in the subclass; the scheduler never looks at it, so any mix
// of tasks can share a batch.
//
// Invariant: once SharedBatchScheduler::Queue::Schedule() returns OK, the task
// ends exactly one way: it is handed to the BatchRunner (which then owns
// completing it), or the scheduler calls Reject() once and destroys it.
//
// Threads: deadline(), priority() and IsCancelled() are called by producer and
// worker threads while the scheduler holds its lock: they must be cheap, must
// not block, and must not call back into the scheduler. Reject() runs on a
// worker thread without the scheduler's lock.
class BatchTask {
 public:
  virtual ~BatchTask() = default;

  // After this instant the result is useless and the task is not run.
  // absl::InfiniteFuture() means no deadline. Must not change once scheduled.
  virtual absl::Time deadline() const { return absl::InfiniteFuture(); }

  // Must not change once scheduled.
  virtual Priority priority() const { return Priority::kNormal; }

  // Whose share of the workers the task uses (weighted fair share between
  // tenants). Must not change once scheduled.
  virtual const std::string& tenant() const { return DefaultTenant(); }

  // True once the caller no longer wants the result (e.g. the RPC was
  // cancelled). Polled when a batch is formed; a cancelled task is dropped.
  virtual bool IsCancelled() const { return false; }

  // Called exactly once, and only for a task the scheduler accepted and then
  // dropped instead of running: `status` is DEADLINE_EXCEEDED (its deadline,
  // or its level's queue timeout, passed while queued), CANCELLED
  // (IsCancelled() was true) or RESOURCE_EXHAUSTED (pushed out of a full
  // level by a tenant under its fair share). The task is
  // destroyed when Reject() returns. Must finish the request, not block on it.
  virtual void Reject(absl::Status status) = 0;

  // When Schedule() accepted the task, by the scheduler's clock;
  // absl::InfinitePast() until then. Lets a runner measure queueing delay.
  absl::Time enqueue_time() const { return enqueue_time_; }

 private:
  template <typename TaskType>
  friend class SharedBatchScheduler;

  absl::Time enqueue_time_ = absl::InfinitePast();
};

}  // namespace gcvla

#endif  // GCVLA_SCHEDULER_BATCH_TASK_H_
