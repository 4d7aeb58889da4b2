#ifndef GCVLA_SCHEDULER_BATCH_RUNNER_H_
#define GCVLA_SCHEDULER_BATCH_RUNNER_H_

#include <memory>
#include <vector>

namespace gcvla {

// What a BatchScheduler hands closed batches to: the model worker in the
// server, a FakeBatchRunner in tests.
//
// Threads: RunBatch() is called on the scheduler's worker threads, up to
// Options::num_workers calls at once, so an implementation must be
// thread-safe to that degree. It must not call the scheduler's Stop().
template <typename TaskType>
class BatchRunner {
 public:
  virtual ~BatchRunner() = default;

  // `batch` holds 1..max_batch_size tasks, kHigh ones first, each in the order
  // it was scheduled within its priority. The runner owns the tasks and must
  // complete every one of them (success or error); the scheduler never
  // Reject()s a task it has handed over.
  virtual void RunBatch(std::vector<std::unique_ptr<TaskType>> batch) = 0;
};

}  // namespace gcvla

#endif  // GCVLA_SCHEDULER_BATCH_RUNNER_H_
