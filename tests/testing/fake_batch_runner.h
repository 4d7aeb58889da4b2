#ifndef GCVLA_TESTS_TESTING_FAKE_BATCH_RUNNER_H_
#define GCVLA_TESTS_TESTING_FAKE_BATCH_RUNNER_H_

#include <memory>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "scheduler/batch_runner.h"

namespace gcvla::test_util {

// A BatchRunner for tests. It keeps every batch it is given, so the tasks stay
// alive for inspection until the runner is destroyed, and while held it parks
// RunBatch() until Release(), so a test can keep workers busy. A batch counts
// as started when RunBatch() is entered and finished when it returns.
//
// Threads: thread-safe. Destroy it only after the scheduler using it.
template <typename TaskType>
class FakeBatchRunner : public BatchRunner<TaskType> {
 public:
  void RunBatch(std::vector<std::unique_ptr<TaskType>> batch) override {
    absl::MutexLock lock(&mu_);
    batches_.push_back(std::move(batch));
    ++started_;
    ++running_;
    mu_.Await(absl::Condition(this, &FakeBatchRunner::IsOpenLocked));
    --running_;
    ++finished_;
  }

  // RunBatch() calls from now on, and those already parked, wait for
  // Release().
  void Hold() {
    absl::MutexLock lock(&mu_);
    gate_ = Gate::kHeld;
  }
  // Lets every parked and future RunBatch() return.
  void Release() {
    absl::MutexLock lock(&mu_);
    gate_ = Gate::kOpen;
  }

  // Each blocks until its count reaches `count` or `real_timeout` of wall time
  // passes, and returns whether it was reached.
  bool WaitForStarted(int count,
                      absl::Duration real_timeout = absl::Seconds(10)) {
    return WaitFor(&FakeBatchRunner::started_, count, real_timeout);
  }
  bool WaitForRunning(int count,
                      absl::Duration real_timeout = absl::Seconds(10)) {
    return WaitFor(&FakeBatchRunner::running_, count, real_timeout);
  }
  bool WaitForFinished(int count,
                       absl::Duration real_timeout = absl::Seconds(10)) {
    return WaitFor(&FakeBatchRunner::finished_, count, real_timeout);
  }

  int num_started() const {
    absl::MutexLock lock(&mu_);
    return started_;
  }
  int num_running() const {
    absl::MutexLock lock(&mu_);
    return running_;
  }
  int num_finished() const {
    absl::MutexLock lock(&mu_);
    return finished_;
  }

  // The tasks of every batch started so far, in start order.
  std::vector<std::vector<const TaskType*>> batches() const {
    absl::MutexLock lock(&mu_);
    std::vector<std::vector<const TaskType*>> out;
    for (const auto& batch : batches_) {
      out.emplace_back();
      for (const auto& task : batch) out.back().push_back(task.get());
    }
    return out;
  }

 private:
  enum class Gate { kOpen, kHeld };

  bool IsOpenLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return gate_ == Gate::kOpen;
  }

  bool WaitFor(int FakeBatchRunner::*counter, int count,
               absl::Duration real_timeout) {
    absl::MutexLock lock(&mu_);
    auto reached = [this, counter, count]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return this->*counter >= count;
    };
    return mu_.AwaitWithTimeout(absl::Condition(&reached), real_timeout);
  }

  mutable absl::Mutex mu_;
  Gate gate_ ABSL_GUARDED_BY(mu_) = Gate::kOpen;
  std::vector<std::vector<std::unique_ptr<TaskType>>> batches_
      ABSL_GUARDED_BY(mu_);
  int started_ ABSL_GUARDED_BY(mu_) = 0;
  int running_ ABSL_GUARDED_BY(mu_) = 0;
  int finished_ ABSL_GUARDED_BY(mu_) = 0;
};

}  // namespace gcvla::test_util

#endif  // GCVLA_TESTS_TESTING_FAKE_BATCH_RUNNER_H_
