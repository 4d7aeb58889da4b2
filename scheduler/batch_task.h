#ifndef GCVLA_SCHEDULER_BATCH_TASK_H_
#define GCVLA_SCHEDULER_BATCH_TASK_H_

#include "absl/status/status.h"
#include "absl/time/time.h"

namespace gcvla {

// Scheduling classes, most urgent first. A batch takes every queued kHigh task
// before any kNormal one, FIFO within a class; one batch may hold both.
enum class Priority : int {
  kHigh = 0,
  kNormal = 1,
};
inline constexpr int kNumPriorities = 2;

template <typename TaskType>
class BatchScheduler;

// One request as the BatchScheduler sees it: a deadline, a priority, a way to
// ask whether the caller gave up, and a way to be told it was dropped. The
// payload lives in the subclass; the scheduler never looks at it, so any mix
// of tasks can share a batch.
//
// Invariant: once BatchScheduler::Schedule() returns OK, the task ends exactly
// one way: it is handed to the BatchRunner (which then owns completing it), or
// the scheduler calls Reject() once and destroys it.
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

  // True once the caller no longer wants the result (e.g. the RPC was
  // cancelled). Polled when a batch is formed; a cancelled task is dropped.
  virtual bool IsCancelled() const { return false; }

  // Called exactly once, and only for a task the scheduler accepted and then
  // dropped instead of running: `status` is DEADLINE_EXCEEDED (the deadline
  // passed while queued) or CANCELLED (IsCancelled() was true). The task is
  // destroyed when Reject() returns. Must finish the request, not block on it.
  virtual void Reject(absl::Status status) = 0;

  // When Schedule() accepted the task, by the scheduler's clock;
  // absl::InfinitePast() until then. Lets a runner measure queueing delay.
  absl::Time enqueue_time() const { return enqueue_time_; }

 private:
  template <typename TaskType>
  friend class BatchScheduler;

  absl::Time enqueue_time_ = absl::InfinitePast();
};

}  // namespace gcvla

#endif  // GCVLA_SCHEDULER_BATCH_TASK_H_
