#ifndef GCVLA_SCHEDULER_BATCH_SCHEDULER_H_
#define GCVLA_SCHEDULER_BATCH_SCHEDULER_H_

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <set>
#include <thread>
#include <type_traits>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/memory/memory.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "scheduler/batch_runner.h"
#include "scheduler/batch_task.h"
#include "scheduler/batching_policy.h"
#include "scheduler/clock.h"

namespace gcvla {

// The cross-episode dynamic batcher: queues tasks from many producers and
// hands them to a BatchRunner in batches. It owns two FIFO queues (one per
// Priority, at most max_queue_size tasks in all) and num_workers threads; each
// worker closes a batch and runs it, so while one runs a batch the next forms.
//
// When a batch closes depends on Options::policy (scheduler/batching_policy.h):
//   kEager (default): as soon as a worker is free and a task is queued; the
//     worker takes up to max_batch_size tasks at once. Tasks that arrive while
//     every worker is busy queue up and form the next batch, so batches grow
//     with load and a lone task at low load never waits for company.
//   kFixedDelay: when max_batch_size tasks are queued, or when the oldest
//     queued task has waited max_queue_delay_us.
// Under either policy a batch also closes at once after Stop(). Closing takes
// kHigh tasks before kNormal ones (strictly: under sustained kHigh load kNormal
// tasks wait, bounded by their deadlines) and drops (Reject()s) tasks that are
// cancelled or whose deadline has passed, so the runner never sees them.
// Deadlines are thus checked twice: in Schedule(), and when the batch closes,
// just before it is handed to the runner. A Schedule() that finds the queue
// full first drops (Reject()s) the queued tasks that are cancelled or
// expired, so that while every worker is busy (or stuck in RunBatch) dead
// tasks do not hold the queue against live ones.
//
// Invariants: every task is in exactly one place: with the caller (Schedule()
// failed), queued, handed to the runner, or Reject()ed and destroyed. Once
// Stop() has begun no task is accepted, and Stop() returns only when the
// queue is empty, no batch is in flight and the workers are joined.
//
// Threads: Schedule(), Stop() and the observers may be called from any thread,
// except that Stop() (and so the destructor) must not run inside RunBatch() or
// Reject(), which it waits for. Reject() runs on a worker, or on the thread of
// the Schedule() call that dropped the task; never with a lock held.
template <typename TaskType>
class BatchScheduler {
 public:
  static_assert(std::is_base_of_v<BatchTask, TaskType>,
                "BatchScheduler's TaskType must derive from gcvla::BatchTask");

  struct Options {
    // When a batch closes (see the class comment). kEager: a free worker
    // takes what is queued at once; kFixedDelay: waits for max_batch_size
    // tasks or max_queue_delay_us.
    BatchingPolicy policy = BatchingPolicy::kEager;
    // Most tasks in one batch; at least 1.
    int max_batch_size = 16;
    // kFixedDelay only (kEager ignores it, but it is still validated): how
    // long the oldest queued task may wait for its batch to fill before the
    // batch closes anyway; at least 0 (0: close whenever a worker is free,
    // with whatever is queued, which is what kEager does).
    int64_t max_queue_delay_us = 2000;
    // Most tasks queued and not yet in a batch, both priorities together; at
    // least 1. Schedule() beyond it answers RESOURCE_EXHAUSTED.
    int max_queue_size = 256;
    // Threads that form and run batches; at least 1.
    int num_workers = 1;
    // Not owned; must outlive the scheduler. nullptr means Clock::Real().
    Clock* clock = nullptr;
  };

  // Counters since Create(). `refused_*` count failed Schedule() calls (the
  // task stayed with the caller; a retried task counts once per call);
  // `rejected_*` count tasks accepted and then Reject()ed.
  // accepted == tasks_run + rejected_expired + rejected_cancelled +
  // queue_depth().
  struct Stats {
    int64_t accepted = 0;            // Schedule() returned OK
    int64_t tasks_run = 0;           // handed to the runner
    int64_t batches_run = 0;         // RunBatch() calls
    int64_t refused_overload = 0;    // RESOURCE_EXHAUSTED: queue full
    int64_t refused_expired = 0;     // DEADLINE_EXCEEDED: expired at Schedule()
    int64_t refused_draining = 0;    // UNAVAILABLE: Stop() had begun
    int64_t rejected_expired = 0;    // Reject(DEADLINE_EXCEEDED) while queued
    int64_t rejected_cancelled = 0;  // Reject(CANCELLED) while queued
  };

  // Validates `options` (INVALID_ARGUMENT quoting the first bad value) and
  // starts the workers. `runner` is not owned and must outlive the scheduler.
  static absl::StatusOr<std::unique_ptr<BatchScheduler>> Create(
      const Options& options, BatchRunner<TaskType>* runner);

  // Stop()s: queued tasks still run.
  ~BatchScheduler();

  BatchScheduler(const BatchScheduler&) = delete;
  BatchScheduler& operator=(const BatchScheduler&) = delete;

  // Queues `*task` and takes ownership (leaving `*task` null) only when it
  // returns OK. On any error `*task` is untouched and Reject() is not called:
  // the caller finishes the request with the returned status.
  //   INVALID_ARGUMENT: `task` is null or its priority is out of range.
  //   UNAVAILABLE: Stop() has begun.
  //   DEADLINE_EXCEEDED: the task's deadline is not after the clock's Now().
  //   RESOURCE_EXHAUSTED: max_queue_size tasks are still queued after the
  //     cancelled and expired ones were dropped.
  absl::Status Schedule(std::unique_ptr<TaskType>* task);

  // Takes the queued tasks that are cancelled or whose deadline has passed
  // out of the queue and Reject()s them (on this thread); returns how many.
  // Schedule() does this itself when it finds the queue full; a caller that
  // keeps its own count of the queue's room (admission before decoding)
  // calls it before refusing.
  int DropDeadTasks();

  // Refuses new tasks, closes batches from everything queued (under
  // kFixedDelay without waiting for max_queue_delay_us) and runs them (tasks
  // whose deadline passes are still Reject()ed), waits for in-flight batches,
  // and joins the workers.
  // Idempotent; a concurrent call waits for the first to finish.
  void Stop();

  // Tasks accepted and not yet in a batch.
  size_t queue_depth() const;
  int max_queue_size() const { return options_.max_queue_size; }
  // Batches closed for the runner whose RunBatch() has not returned.
  int in_flight_batches() const;
  // When the longest-running of those batches was handed to the runner (the
  // clock's time); absl::InfiniteFuture() when none is in flight. A worker
  // stuck in RunBatch() shows here as a time that stops moving.
  absl::Time oldest_in_flight_batch_start() const;
  Stats stats() const;

 private:
  // ===========================================================================
  // Implementation details follow. Users need not read further.

  enum class State { kRunning, kDraining, kStopped };

  using Rejects =
      std::vector<std::pair<std::unique_ptr<TaskType>, absl::Status>>;
  // What one worker took off the queues in one go.
  struct ClosedBatch {
    std::vector<std::unique_ptr<TaskType>> to_run;
    Rejects to_reject;
    absl::Time closed_at;  // when to_run was handed over
  };

  BatchScheduler(const Options& options, BatchRunner<TaskType>* runner);

  // Schedule() past its argument checks: takes mu_; the tasks it drops to
  // make room go to `dropped`, for the caller to Reject() unlocked.
  absl::Status Enqueue(std::unique_ptr<TaskType>* task, int level,
                       Rejects* dropped) ABSL_LOCKS_EXCLUDED(mu_);
  static absl::Status Validate(const Options& options,
                               const BatchRunner<TaskType>* runner);
  void StartWorkers();
  void WorkerLoop();
  // Blocks until a batch closes; nullopt once stopping and the queue is empty.
  std::optional<ClosedBatch> NextBatch();
  void WaitForBatchToCloseLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  ClosedBatch CloseBatchLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // OK if `task` may run at `now`; otherwise the status to Reject() it with,
  // counted in stats_.
  absl::Status CheckRunnableLocked(const TaskType& task, absl::Time now)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Takes the cancelled and expired tasks out of the queues, for Reject().
  Rejects DropDeadTasksLocked(absl::Time now)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Rejects what was dropped, then runs the rest; no lock held.
  void Process(ClosedBatch batch);

  bool HasTasksOrIsStoppingLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  size_t QueueDepthLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  absl::Time OldestEnqueueTimeLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const Options options_;
  const absl::Duration max_queue_delay_;
  Clock* const clock_;
  BatchRunner<TaskType>* const runner_;

  // Serializes Stop() so that the workers are joined once.
  absl::Mutex stop_mu_ ABSL_ACQUIRED_BEFORE(mu_);
  std::vector<std::thread> workers_ ABSL_GUARDED_BY(stop_mu_);

  mutable absl::Mutex mu_;
  State state_ ABSL_GUARDED_BY(mu_) = State::kRunning;
  // Indexed by Priority; each in Schedule() order, so front() is the oldest.
  std::array<std::deque<std::unique_ptr<TaskType>>, kNumPriorities> queues_
      ABSL_GUARDED_BY(mu_);
  // Bumped whenever tasks leave the queues, so a worker timing the oldest
  // task notices when another worker took it.
  int64_t batches_closed_ ABSL_GUARDED_BY(mu_) = 0;
  // closed_at of each batch in the runner's hands.
  std::multiset<absl::Time> in_flight_since_ ABSL_GUARDED_BY(mu_);
  Stats stats_ ABSL_GUARDED_BY(mu_);
};

// =============================================================================
// Implementation.

template <typename TaskType>
absl::StatusOr<std::unique_ptr<BatchScheduler<TaskType>>>
BatchScheduler<TaskType>::Create(const Options& options,
                                 BatchRunner<TaskType>* runner) {
  if (absl::Status valid = Validate(options, runner); !valid.ok()) {
    return valid;
  }
  std::unique_ptr<BatchScheduler> scheduler =
      absl::WrapUnique(new BatchScheduler(options, runner));
  scheduler->StartWorkers();
  return scheduler;
}

template <typename TaskType>
absl::Status BatchScheduler<TaskType>::Validate(
    const Options& options, const BatchRunner<TaskType>* runner) {
  if (options.policy != BatchingPolicy::kEager &&
      options.policy != BatchingPolicy::kFixedDelay) {
    return absl::InvalidArgumentError(
        absl::StrFormat("policy must be kEager or kFixedDelay; got %d",
                        static_cast<int>(options.policy)));
  }
  if (options.max_batch_size < 1) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "max_batch_size must be at least 1; got %d", options.max_batch_size));
  }
  if (options.max_queue_delay_us < 0) {
    return absl::InvalidArgumentError(
        absl::StrFormat("max_queue_delay_us must be at least 0; got %d",
                        options.max_queue_delay_us));
  }
  if (options.max_queue_size < 1) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "max_queue_size must be at least 1; got %d", options.max_queue_size));
  }
  if (options.num_workers < 1) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "num_workers must be at least 1; got %d", options.num_workers));
  }
  if (runner == nullptr) {
    return absl::InvalidArgumentError(
        "BatchScheduler needs a runner; got null");
  }
  return absl::OkStatus();
}

template <typename TaskType>
BatchScheduler<TaskType>::BatchScheduler(const Options& options,
                                         BatchRunner<TaskType>* runner)
    : options_(options),
      max_queue_delay_(absl::Microseconds(options.max_queue_delay_us)),
      clock_(options.clock != nullptr ? options.clock : Clock::Real()),
      runner_(runner) {}

template <typename TaskType>
BatchScheduler<TaskType>::~BatchScheduler() {
  Stop();
}

template <typename TaskType>
void BatchScheduler<TaskType>::StartWorkers() {
  absl::MutexLock lock(&stop_mu_);
  for (int i = 0; i < options_.num_workers; ++i) {
    workers_.emplace_back([this] { WorkerLoop(); });
  }
}

template <typename TaskType>
absl::Status BatchScheduler<TaskType>::Schedule(
    std::unique_ptr<TaskType>* task) {
  if (task == nullptr || *task == nullptr) {
    return absl::InvalidArgumentError("Schedule() needs a task; got null");
  }
  const int level = static_cast<int>((*task)->priority());
  if (level < 0 || level >= kNumPriorities) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "task priority must be 0 (high) or 1 (normal); got %d", level));
  }
  Rejects dropped;
  absl::Status status = Enqueue(task, level, &dropped);
  for (auto& [dead, why] : dropped) dead->Reject(std::move(why));
  return status;
}

template <typename TaskType>
absl::Status BatchScheduler<TaskType>::Enqueue(std::unique_ptr<TaskType>* task,
                                               int level, Rejects* dropped) {
  absl::MutexLock lock(&mu_);
  if (state_ != State::kRunning) {
    ++stats_.refused_draining;
    return absl::UnavailableError(
        "batch scheduler is stopping and accepts no new tasks");
  }
  // Read under the lock so that each queue stays ordered by enqueue time.
  const absl::Time now = clock_->Now();
  if ((*task)->deadline() <= now) {
    ++stats_.refused_expired;
    return absl::DeadlineExceededError(
        absl::StrFormat("task deadline passed %s before it was scheduled",
                        absl::FormatDuration(now - (*task)->deadline())));
  }
  const size_t max_depth = static_cast<size_t>(options_.max_queue_size);
  if (QueueDepthLocked() >= max_depth) *dropped = DropDeadTasksLocked(now);
  if (QueueDepthLocked() >= max_depth) {
    ++stats_.refused_overload;
    return absl::ResourceExhaustedError(absl::StrFormat(
        "batch queue is full: %d tasks queued (max_queue_size = %d)",
        QueueDepthLocked(), options_.max_queue_size));
  }
  (*task)->enqueue_time_ = now;
  queues_[level].push_back(std::move(*task));
  ++stats_.accepted;
  return absl::OkStatus();
}

template <typename TaskType>
void BatchScheduler<TaskType>::Stop() {
  absl::MutexLock stop_lock(&stop_mu_);
  {
    absl::MutexLock lock(&mu_);
    if (state_ == State::kRunning) state_ = State::kDraining;
  }
  for (std::thread& worker : workers_) worker.join();
  workers_.clear();
  absl::MutexLock lock(&mu_);
  state_ = State::kStopped;
}

template <typename TaskType>
int BatchScheduler<TaskType>::DropDeadTasks() {
  Rejects dropped;
  {
    absl::MutexLock lock(&mu_);
    dropped = DropDeadTasksLocked(clock_->Now());
  }
  for (auto& [dead, why] : dropped) dead->Reject(std::move(why));
  return static_cast<int>(dropped.size());
}

template <typename TaskType>
size_t BatchScheduler<TaskType>::queue_depth() const {
  absl::MutexLock lock(&mu_);
  return QueueDepthLocked();
}

template <typename TaskType>
int BatchScheduler<TaskType>::in_flight_batches() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(in_flight_since_.size());
}

template <typename TaskType>
absl::Time BatchScheduler<TaskType>::oldest_in_flight_batch_start() const {
  absl::MutexLock lock(&mu_);
  return in_flight_since_.empty() ? absl::InfiniteFuture()
                                  : *in_flight_since_.begin();
}

template <typename TaskType>
typename BatchScheduler<TaskType>::Stats BatchScheduler<TaskType>::stats()
    const {
  absl::MutexLock lock(&mu_);
  return stats_;
}

template <typename TaskType>
void BatchScheduler<TaskType>::WorkerLoop() {
  while (std::optional<ClosedBatch> batch = NextBatch()) {
    Process(*std::move(batch));
  }
}

template <typename TaskType>
std::optional<typename BatchScheduler<TaskType>::ClosedBatch>
BatchScheduler<TaskType>::NextBatch() {
  absl::MutexLock lock(&mu_);
  WaitForBatchToCloseLocked();
  if (QueueDepthLocked() == 0) return std::nullopt;  // stopping, drained
  return CloseBatchLocked();
}

// Returns once a batch may close now, or Stop() has begun (in which case the
// queues may be empty). kEager: any task is queued. kFixedDelay: the queues
// hold max_batch_size tasks, or the oldest has waited max_queue_delay_.
template <typename TaskType>
void BatchScheduler<TaskType>::WaitForBatchToCloseLocked() {
  while (true) {
    mu_.Await(
        absl::Condition(this, &BatchScheduler::HasTasksOrIsStoppingLocked));
    if (options_.policy == BatchingPolicy::kEager) return;
    const size_t full = static_cast<size_t>(options_.max_batch_size);
    if (state_ != State::kRunning || QueueDepthLocked() >= full) return;
    const absl::Time close_time = OldestEnqueueTimeLocked() + max_queue_delay_;
    const int64_t closed = batches_closed_;
    // Anything that makes the timed-out batch different from the one timed:
    // it filled, the scheduler is stopping, or another worker took tasks.
    auto batch_changed = [this, full,
                          closed]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return state_ != State::kRunning || QueueDepthLocked() >= full ||
             batches_closed_ != closed;
    };
    if (!clock_->AwaitWithDeadline(&mu_, absl::Condition(&batch_changed),
                                   close_time)) {
      return;  // the oldest task has waited max_queue_delay_
    }
  }
}

// Takes up to max_batch_size runnable tasks, kHigh first, and sets aside the
// cancelled and expired ones met on the way for Reject(). This is the last
// check before the runner: Process() hands the batch over next.
template <typename TaskType>
typename BatchScheduler<TaskType>::ClosedBatch
BatchScheduler<TaskType>::CloseBatchLocked() {
  ClosedBatch batch;
  const absl::Time now = clock_->Now();
  const size_t full = static_cast<size_t>(options_.max_batch_size);
  for (std::deque<std::unique_ptr<TaskType>>& queue : queues_) {
    while (!queue.empty() && batch.to_run.size() < full) {
      std::unique_ptr<TaskType> task = std::move(queue.front());
      queue.pop_front();
      absl::Status runnable = CheckRunnableLocked(*task, now);
      if (runnable.ok()) {
        batch.to_run.push_back(std::move(task));
      } else {
        batch.to_reject.emplace_back(std::move(task), std::move(runnable));
      }
    }
  }
  ++batches_closed_;
  if (!batch.to_run.empty()) {
    batch.closed_at = now;
    in_flight_since_.insert(now);
    ++stats_.batches_run;
    stats_.tasks_run += static_cast<int64_t>(batch.to_run.size());
  }
  return batch;
}

template <typename TaskType>
absl::Status BatchScheduler<TaskType>::CheckRunnableLocked(const TaskType& task,
                                                           absl::Time now) {
  if (task.IsCancelled()) {
    ++stats_.rejected_cancelled;
    return absl::CancelledError("cancelled while queued for a batch");
  }
  if (task.deadline() <= now) {
    ++stats_.rejected_expired;
    return absl::DeadlineExceededError(
        absl::StrFormat("deadline passed after %s in the batch queue",
                        absl::FormatDuration(now - task.enqueue_time())));
  }
  return absl::OkStatus();
}

template <typename TaskType>
typename BatchScheduler<TaskType>::Rejects
BatchScheduler<TaskType>::DropDeadTasksLocked(absl::Time now) {
  Rejects dropped;
  for (std::deque<std::unique_ptr<TaskType>>& queue : queues_) {
    std::deque<std::unique_ptr<TaskType>> live;
    for (std::unique_ptr<TaskType>& task : queue) {
      absl::Status runnable = CheckRunnableLocked(*task, now);
      if (runnable.ok()) {
        live.push_back(std::move(task));
      } else {
        dropped.emplace_back(std::move(task), std::move(runnable));
      }
    }
    queue = std::move(live);
  }
  if (!dropped.empty()) ++batches_closed_;  // the oldest task may have gone
  return dropped;
}

template <typename TaskType>
void BatchScheduler<TaskType>::Process(ClosedBatch batch) {
  for (auto& [task, status] : batch.to_reject) task->Reject(std::move(status));
  batch.to_reject.clear();
  if (batch.to_run.empty()) return;
  runner_->RunBatch(std::move(batch.to_run));
  absl::MutexLock lock(&mu_);
  in_flight_since_.erase(in_flight_since_.find(batch.closed_at));
}

template <typename TaskType>
bool BatchScheduler<TaskType>::HasTasksOrIsStoppingLocked() const {
  return state_ != State::kRunning || QueueDepthLocked() > 0;
}

template <typename TaskType>
size_t BatchScheduler<TaskType>::QueueDepthLocked() const {
  size_t depth = 0;
  for (const auto& queue : queues_) depth += queue.size();
  return depth;
}

template <typename TaskType>
absl::Time BatchScheduler<TaskType>::OldestEnqueueTimeLocked() const {
  absl::Time oldest = absl::InfiniteFuture();
  for (const auto& queue : queues_) {
    if (!queue.empty())
      oldest = std::min(oldest, queue.front()->enqueue_time());
  }
  return oldest;
}

}  // namespace gcvla

#endif  // GCVLA_SCHEDULER_BATCH_SCHEDULER_H_
