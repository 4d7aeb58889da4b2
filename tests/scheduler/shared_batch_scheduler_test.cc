#include "scheduler/shared_batch_scheduler.h"

#include <algorithm>
#include <atomic>
#include <functional>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "scheduler/testing/fake_clock.h"
#include "tests/testing/fake_batch_runner.h"

namespace gcvla {
namespace {

using test_util::FakeBatchRunner;
using test_util::FakeClock;
using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;

// What a test still sees of a task after the scheduler took it.
class TaskProbe {
 public:
  void Cancel() { cancelled_.store(true); }
  bool cancelled() const { return cancelled_.load(); }

  void RecordRejection(absl::Status status) {
    absl::MutexLock lock(&mu_);
    rejections_.push_back(std::move(status));
  }
  std::vector<absl::Status> rejections() const {
    absl::MutexLock lock(&mu_);
    return rejections_;
  }
  // Reject() runs on a worker thread, so a test waits for it.
  bool WaitForRejection(absl::Duration real_timeout = absl::Seconds(10)) {
    absl::MutexLock lock(&mu_);
    auto rejected = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return !rejections_.empty();
    };
    return mu_.AwaitWithTimeout(absl::Condition(&rejected), real_timeout);
  }

 private:
  std::atomic<bool> cancelled_{false};
  mutable absl::Mutex mu_;
  std::vector<absl::Status> rejections_ ABSL_GUARDED_BY(mu_);
};

class TestTask : public BatchTask {
 public:
  TestTask(std::string name, Priority priority, absl::Time deadline,
           std::shared_ptr<TaskProbe> probe)
      : name_(std::move(name)),
        priority_(priority),
        deadline_(deadline),
        probe_(std::move(probe)) {}

  absl::Time deadline() const override { return deadline_; }
  Priority priority() const override { return priority_; }
  bool IsCancelled() const override { return probe_->cancelled(); }
  void Reject(absl::Status status) override {
    probe_->RecordRejection(std::move(status));
  }

  const std::string& name() const { return name_; }

 private:
  const std::string name_;
  const Priority priority_;
  const absl::Time deadline_;
  const std::shared_ptr<TaskProbe> probe_;
};

// The rules of one queue, checked through a SharedBatchScheduler that has
// just that queue (the rules between queues and tenants are in
// shared_scheduler_fairness_test.cc). Options are the queue's and the
// workers'; max_queue_size bounds each level.
template <typename TaskType>
class OneQueue {
 public:
  using Shared = SharedBatchScheduler<TaskType>;
  using Stats = typename Shared::Stats;
  struct Options {
    BatchingPolicy policy = BatchingPolicy::kEager;
    int max_batch_size = 16;
    int64_t max_queue_delay_us = 2000;
    int max_queue_size = 256;
    int num_workers = 1;
    Clock* clock = nullptr;
  };

  static absl::StatusOr<std::unique_ptr<OneQueue>> Create(
      const Options& options, BatchRunner<TaskType>* runner) {
    typename Shared::Options shared;
    shared.num_workers = options.num_workers;
    shared.clock = options.clock;
    for (auto& level : shared.levels) level.max_queued = options.max_queue_size;
    auto scheduler = Shared::Create(shared);
    if (!scheduler.ok()) return scheduler.status();
    typename Shared::QueueOptions queue;
    queue.model = "m";
    queue.policy = options.policy;
    queue.max_batch_size = options.max_batch_size;
    queue.max_queue_delay_us = options.max_queue_delay_us;
    auto added = (*scheduler)->AddQueue(queue, runner);
    if (!added.ok()) return added.status();
    auto one = std::make_unique<OneQueue>();
    one->shared_ = *std::move(scheduler);
    one->queue_ = *std::move(added);
    return one;
  }
  ~OneQueue() { Stop(); }

  absl::Status Schedule(std::unique_ptr<TaskType>* task) {
    return queue_->Schedule(task);
  }
  int DropDeadTasks() { return queue_->DropDeadTasks(); }
  void Stop() {
    queue_->Stop();
    shared_->Stop();
  }
  size_t queue_depth() const { return queue_->queue_depth(); }
  int in_flight_batches() const { return queue_->in_flight_batches(); }
  absl::Time oldest_in_flight_batch_start() const {
    return queue_->oldest_in_flight_batch_start();
  }
  Stats stats() const { return queue_->stats(); }

 private:
  std::unique_ptr<Shared> shared_;
  std::unique_ptr<typename Shared::Queue> queue_;  // destroyed first
};

using Scheduler = OneQueue<TestTask>;
using Names = std::vector<std::vector<std::string>>;

class BatchSchedulerTest : public ::testing::Test {
 protected:
  void TearDown() override {
    runner_.Release();
    scheduler_.reset();
  }

  static Scheduler::Options DefaultOptions() { return Scheduler::Options(); }

  void Start(Scheduler::Options options) {
    options.clock = &clock_;
    absl::StatusOr<std::unique_ptr<Scheduler>> scheduler =
        Scheduler::Create(options, &runner_);
    ASSERT_TRUE(scheduler.ok()) << scheduler.status();
    scheduler_ = *std::move(scheduler);
  }

  std::unique_ptr<TestTask> MakeTask(
      const std::string& name, Priority priority = Priority::kNormal,
      absl::Time deadline = absl::InfiniteFuture()) {
    auto probe = std::make_shared<TaskProbe>();
    probes_[name] = probe;
    return std::make_unique<TestTask>(name, priority, deadline, probe);
  }

  absl::Status Schedule(const std::string& name,
                        Priority priority = Priority::kNormal,
                        absl::Time deadline = absl::InfiniteFuture()) {
    std::unique_ptr<TestTask> task = MakeTask(name, priority, deadline);
    return scheduler_->Schedule(&task);
  }

  TaskProbe& probe(const std::string& name) { return *probes_.at(name); }

  void AdvanceUs(int64_t us) { clock_.AdvanceTime(absl::Microseconds(us)); }

  Names BatchNames() const {
    Names names;
    for (const auto& batch : runner_.batches()) {
      names.emplace_back();
      for (const TestTask* task : batch) names.back().push_back(task->name());
    }
    return names;
  }

  FakeClock clock_;
  const absl::Time t0_ = clock_.Now();
  FakeBatchRunner<TestTask> runner_;
  std::map<std::string, std::shared_ptr<TaskProbe>> probes_;
  std::unique_ptr<Scheduler> scheduler_;  // last: stopped before the rest go
};

// ---------------------------------------------------------------------------
// kEager (the default): a free worker takes what is queued at once.

TEST_F(BatchSchedulerTest, DefaultPolicyIsEager) {
  EXPECT_EQ(Scheduler::Options().policy, BatchingPolicy::kEager);
}

// Fake time never moves here: a lone task runs at t0 even with a long
// max_queue_delay_us, which kEager does not use.
TEST_F(BatchSchedulerTest, EagerRunsALoneTaskWithoutWaiting) {
  Scheduler::Options options;
  options.max_queue_delay_us = 60'000'000;
  Start(options);

  ASSERT_TRUE(Schedule("a").ok());
  ASSERT_TRUE(runner_.WaitForFinished(1));
  ASSERT_TRUE(Schedule("b").ok());
  ASSERT_TRUE(runner_.WaitForFinished(2));
  EXPECT_EQ(BatchNames(), (Names{{"a"}, {"b"}}));
  EXPECT_EQ(clock_.Now(), t0_);
  EXPECT_EQ(clock_.num_timed_waiters(), 0);  // no worker times a batch
  EXPECT_EQ(runner_.batches()[0][0]->enqueue_time(), t0_);
}

TEST_F(BatchSchedulerTest, EagerBatchesWhatArrivedWhileTheWorkerWasBusy) {
  Scheduler::Options options;
  options.max_batch_size = 4;
  Start(options);
  runner_.Hold();
  ASSERT_TRUE(Schedule("busy").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));

  for (const std::string name : {"a", "b", "c"}) {
    ASSERT_TRUE(Schedule(name).ok());
  }
  EXPECT_EQ(scheduler_->queue_depth(), 3u);  // not closed: the worker is busy
  EXPECT_EQ(runner_.num_started(), 1);

  runner_.Release();
  ASSERT_TRUE(runner_.WaitForFinished(2));
  EXPECT_EQ(BatchNames(), (Names{{"busy"}, {"a", "b", "c"}}));
  EXPECT_EQ(scheduler_->queue_depth(), 0u);
  EXPECT_EQ(clock_.Now(), t0_);
}

TEST_F(BatchSchedulerTest, EagerSplitsABacklogIntoFullBatches) {
  Scheduler::Options options;
  options.max_batch_size = 2;
  Start(options);
  runner_.Hold();
  ASSERT_TRUE(Schedule("busy").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));

  for (const std::string name : {"a", "b", "c", "d", "e"}) {
    ASSERT_TRUE(Schedule(name).ok());
  }
  runner_.Release();
  ASSERT_TRUE(runner_.WaitForFinished(4));
  EXPECT_EQ(BatchNames(), (Names{{"busy"}, {"a", "b"}, {"c", "d"}, {"e"}}));
  EXPECT_EQ(clock_.Now(), t0_);
}

// A second idle worker takes the next lone task at once; only what arrives
// while both are busy waits, and it forms one batch.
TEST_F(BatchSchedulerTest, EagerUsesEveryIdleWorkerBeforeQueueing) {
  Scheduler::Options options;
  options.max_batch_size = 4;
  options.num_workers = 2;
  Start(options);
  runner_.Hold();

  ASSERT_TRUE(Schedule("a").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));
  ASSERT_TRUE(Schedule("b").ok());
  ASSERT_TRUE(runner_.WaitForRunning(2));
  for (const std::string name : {"c", "d", "e"}) {
    ASSERT_TRUE(Schedule(name).ok());
  }
  EXPECT_EQ(scheduler_->queue_depth(), 3u);

  runner_.Release();
  ASSERT_TRUE(runner_.WaitForFinished(3));
  EXPECT_EQ(BatchNames(), (Names{{"a"}, {"b"}, {"c", "d", "e"}}));
  EXPECT_EQ(clock_.Now(), t0_);
}

// ---------------------------------------------------------------------------
// kFixedDelay: a batch waits for max_batch_size tasks or max_queue_delay_us.

TEST_F(BatchSchedulerTest, FixedDelayHoldsALoneTaskUntilTheDelayPasses) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_queue_delay_us = 2000;
  Start(options);

  ASSERT_TRUE(Schedule("a").ok());
  ASSERT_TRUE(clock_.BlockUntilTimedWaiters(1));
  EXPECT_EQ(runner_.num_started(), 0);
  AdvanceUs(1999);
  ASSERT_TRUE(clock_.BlockUntilTimedWaiters(1));
  EXPECT_EQ(runner_.num_started(), 0);
  EXPECT_EQ(scheduler_->queue_depth(), 1u);

  AdvanceUs(1);
  ASSERT_TRUE(runner_.WaitForStarted(1));
  EXPECT_EQ(BatchNames(), (Names{{"a"}}));
}

TEST_F(BatchSchedulerTest, ClosesAtMaxBatchSizeWithoutWaiting) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_batch_size = 3;
  options.max_queue_delay_us = 2000;
  Start(options);

  ASSERT_TRUE(Schedule("a").ok());
  ASSERT_TRUE(Schedule("b").ok());
  ASSERT_TRUE(clock_.BlockUntilTimedWaiters(1));
  EXPECT_EQ(runner_.num_started(), 0);
  EXPECT_EQ(scheduler_->queue_depth(), 2u);

  ASSERT_TRUE(Schedule("c").ok());
  ASSERT_TRUE(runner_.WaitForStarted(1));
  EXPECT_EQ(BatchNames(), (Names{{"a", "b", "c"}}));
  EXPECT_EQ(clock_.Now(), t0_);
  EXPECT_EQ(scheduler_->queue_depth(), 0u);
}

TEST_F(BatchSchedulerTest, ClosesWhenOldestTaskHasWaitedMaxQueueDelay) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_queue_delay_us = 2000;
  Start(options);

  ASSERT_TRUE(Schedule("a").ok());
  AdvanceUs(500);
  ASSERT_TRUE(Schedule("b").ok());
  // One microsecond at a time up to 1999 us after "a": no batch yet.
  for (int waited_us = 500; waited_us < 1999; ++waited_us) {
    ASSERT_TRUE(clock_.BlockUntilTimedWaiters(1));
    ASSERT_EQ(runner_.num_started(), 0) << "closed after " << waited_us;
    AdvanceUs(1);
  }
  ASSERT_TRUE(clock_.BlockUntilTimedWaiters(1));
  EXPECT_EQ(runner_.num_started(), 0);

  AdvanceUs(1);
  ASSERT_TRUE(runner_.WaitForStarted(1));
  EXPECT_EQ(BatchNames(), (Names{{"a", "b"}}));
  const std::vector<const TestTask*> batch = runner_.batches()[0];
  EXPECT_EQ(batch[0]->enqueue_time(), t0_);
  EXPECT_EQ(batch[1]->enqueue_time(), t0_ + absl::Microseconds(500));

  // The next batch is timed from its own oldest task.
  ASSERT_TRUE(Schedule("c").ok());
  AdvanceUs(1999);
  ASSERT_TRUE(clock_.BlockUntilTimedWaiters(1));
  EXPECT_EQ(runner_.num_started(), 1);
  AdvanceUs(1);
  ASSERT_TRUE(runner_.WaitForStarted(2));
  EXPECT_EQ(BatchNames(), (Names{{"a", "b"}, {"c"}}));
}

TEST_F(BatchSchedulerTest, ZeroDelayRunsEachTaskAloneUnlessOthersAreQueued) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_queue_delay_us = 0;
  Start(options);
  runner_.Hold();

  ASSERT_TRUE(Schedule("a").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));
  ASSERT_TRUE(Schedule("b").ok());
  ASSERT_TRUE(Schedule("c").ok());
  ASSERT_TRUE(Schedule("d").ok());
  EXPECT_EQ(scheduler_->queue_depth(), 3u);

  runner_.Release();
  ASSERT_TRUE(runner_.WaitForFinished(2));
  ASSERT_TRUE(Schedule("e").ok());
  ASSERT_TRUE(runner_.WaitForFinished(3));
  EXPECT_EQ(BatchNames(), (Names{{"a"}, {"b", "c", "d"}, {"e"}}));
  EXPECT_EQ(clock_.Now(), t0_);
}

// With two workers both timing "a", the one that did not take it must time
// "c" from c's own enqueue, not from a's.
TEST_F(BatchSchedulerTest, DelayRestartsFromOldestRemainingTaskAcrossWorkers) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_batch_size = 2;
  options.max_queue_delay_us = 2000;
  options.num_workers = 2;
  Start(options);

  ASSERT_TRUE(Schedule("a").ok());
  ASSERT_TRUE(clock_.BlockUntilTimedWaiters(2));
  ASSERT_TRUE(Schedule("b").ok());
  ASSERT_TRUE(runner_.WaitForFinished(1));

  AdvanceUs(1000);
  ASSERT_TRUE(Schedule("c").ok());
  ASSERT_TRUE(clock_.BlockUntilTimedWaiters(2));
  AdvanceUs(1000);  // 2000 us after "a": a stale timer would fire here
  ASSERT_TRUE(clock_.BlockUntilTimedWaiters(2));
  AdvanceUs(999);
  ASSERT_TRUE(clock_.BlockUntilTimedWaiters(2));
  EXPECT_EQ(runner_.num_started(), 1);

  AdvanceUs(1);
  ASSERT_TRUE(runner_.WaitForStarted(2));
  EXPECT_EQ(BatchNames(), (Names{{"a", "b"}, {"c"}}));
}

TEST_F(BatchSchedulerTest, FullQueueRefusesWithResourceExhaustedAndKeepsTask) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_batch_size = 4;
  options.max_queue_size = 2;
  Start(options);

  ASSERT_TRUE(Schedule("a").ok());
  ASSERT_TRUE(Schedule("b").ok());
  std::unique_ptr<TestTask> c = MakeTask("c");
  const absl::Status full = scheduler_->Schedule(&c);
  EXPECT_EQ(full.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(full.message(), HasSubstr("max_queue_size = 2"));
  ASSERT_NE(c, nullptr);
  EXPECT_EQ(c->name(), "c");
  EXPECT_EQ(scheduler_->queue_depth(), 2u);

  AdvanceUs(options.max_queue_delay_us);
  ASSERT_TRUE(runner_.WaitForFinished(1));
  EXPECT_TRUE(scheduler_->Schedule(&c).ok());  // room again
  EXPECT_EQ(c, nullptr);
  EXPECT_THAT(probe("c").rejections(), IsEmpty());
  EXPECT_EQ(scheduler_->stats().refused_overload, 1);
}

// The only worker is stuck in a batch; the queue is full of requests whose
// deadlines passed (and one cancelled). The next Schedule() drops those,
// rejecting each once, and takes the new task instead of refusing it.
TEST_F(BatchSchedulerTest, FullQueueOfDeadTasksMakesRoomForALiveOne) {
  Scheduler::Options options;
  options.max_batch_size = 1;
  options.max_queue_size = 3;
  Start(options);
  runner_.Hold();
  ASSERT_TRUE(Schedule("running").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));

  const absl::Time soon = clock_.Now() + absl::Microseconds(100);
  ASSERT_TRUE(Schedule("expires", Priority::kNormal, soon).ok());
  ASSERT_TRUE(Schedule("cancelled").ok());
  ASSERT_TRUE(Schedule("live").ok());
  probe("cancelled").Cancel();
  ASSERT_TRUE(Schedule("new").ok());  // in the cancelled one's place
  EXPECT_EQ(Schedule("refused").code(), absl::StatusCode::kResourceExhausted)
      << "every queued task is live";
  AdvanceUs(100);
  ASSERT_TRUE(Schedule("newer").ok());  // in the expired one's place
  EXPECT_EQ(scheduler_->queue_depth(), 3u);

  ASSERT_EQ(probe("expires").rejections().size(), 1u);
  EXPECT_EQ(probe("expires").rejections()[0].code(),
            absl::StatusCode::kDeadlineExceeded);
  ASSERT_EQ(probe("cancelled").rejections().size(), 1u);
  EXPECT_EQ(probe("cancelled").rejections()[0].code(),
            absl::StatusCode::kCancelled);
  runner_.Release();
  ASSERT_TRUE(runner_.WaitForFinished(4));
  EXPECT_EQ(BatchNames(), (Names{{"running"}, {"live"}, {"new"}, {"newer"}}));
  const Scheduler::Stats stats = scheduler_->stats();
  EXPECT_EQ(stats.rejected_expired, 1);
  EXPECT_EQ(stats.rejected_cancelled, 1);
  EXPECT_EQ(stats.refused_overload, 1);
  EXPECT_EQ(stats.accepted, stats.tasks_run + stats.rejected_expired +
                                stats.rejected_cancelled);
}

// The longest-running batch's start is what a stall watchdog reads: it
// stays put while batches are stuck, and is none once they return.
TEST_F(BatchSchedulerTest, OldestInFlightBatchStartFollowsTheRunningBatches) {
  Scheduler::Options options;
  options.max_batch_size = 1;
  options.num_workers = 2;
  Start(options);
  EXPECT_EQ(scheduler_->oldest_in_flight_batch_start(), absl::InfiniteFuture());
  runner_.Hold();
  ASSERT_TRUE(Schedule("first").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));
  AdvanceUs(500);
  ASSERT_TRUE(Schedule("second").ok());
  ASSERT_TRUE(runner_.WaitForRunning(2));
  AdvanceUs(500);
  EXPECT_EQ(scheduler_->oldest_in_flight_batch_start(), t0_);
  EXPECT_EQ(scheduler_->in_flight_batches(), 2);
  runner_.Release();
  ASSERT_TRUE(runner_.WaitForFinished(2));
  for (int i = 0; i < 10000 && scheduler_->in_flight_batches() > 0; ++i) {
    absl::SleepFor(absl::Milliseconds(1));
  }
  EXPECT_EQ(scheduler_->oldest_in_flight_batch_start(), absl::InfiniteFuture());
}

TEST_F(BatchSchedulerTest, ExpiredAtEnqueueRefusedWithDeadlineExceeded) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;  // "in_time" stays queued
  Start(options);

  for (const absl::Duration before :
       {absl::ZeroDuration(), absl::Microseconds(1)}) {
    std::unique_ptr<TestTask> late =
        MakeTask("late", Priority::kNormal, clock_.Now() - before);
    const absl::Status status = scheduler_->Schedule(&late);
    EXPECT_EQ(status.code(), absl::StatusCode::kDeadlineExceeded);
    ASSERT_NE(late, nullptr);  // still the caller's to finish
    EXPECT_THAT(probe("late").rejections(), IsEmpty());
  }
  EXPECT_TRUE(Schedule("in_time", Priority::kNormal,
                       clock_.Now() + absl::Microseconds(1))
                  .ok());
  EXPECT_EQ(scheduler_->stats().refused_expired, 2);
  EXPECT_EQ(scheduler_->queue_depth(), 1u);
}

// Deadlines are checked when the batch closes (here 2000 us after "a"): a
// deadline at or before that instant is rejected, one after it runs.
TEST_F(BatchSchedulerTest, ExpiredWhileQueuedIsRejectedAndNeverRuns) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_queue_delay_us = 2000;
  Start(options);

  ASSERT_TRUE(
      Schedule("a", Priority::kNormal, t0_ + absl::Microseconds(1000)).ok());
  ASSERT_TRUE(
      Schedule("b", Priority::kNormal, t0_ + absl::Microseconds(2000)).ok());
  ASSERT_TRUE(
      Schedule("c", Priority::kNormal, t0_ + absl::Microseconds(2001)).ok());
  ASSERT_TRUE(Schedule("d").ok());
  AdvanceUs(2000);

  ASSERT_TRUE(runner_.WaitForFinished(1));
  EXPECT_EQ(BatchNames(), (Names{{"c", "d"}}));
  for (const std::string name : {"a", "b"}) {
    ASSERT_TRUE(probe(name).WaitForRejection()) << name;
    const std::vector<absl::Status> rejections = probe(name).rejections();
    ASSERT_EQ(rejections.size(), 1u) << name;
    EXPECT_EQ(rejections[0].code(), absl::StatusCode::kDeadlineExceeded);
  }
  EXPECT_THAT(probe("c").rejections(), IsEmpty());
  EXPECT_EQ(scheduler_->stats().rejected_expired, 2);
}

TEST_F(BatchSchedulerTest, CancelledWhileQueuedIsRejectedAndNeverRuns) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_queue_delay_us = 2000;
  Start(options);

  ASSERT_TRUE(Schedule("a").ok());
  ASSERT_TRUE(Schedule("b").ok());
  probe("a").Cancel();
  AdvanceUs(2000);
  ASSERT_TRUE(runner_.WaitForFinished(1));
  EXPECT_EQ(BatchNames(), (Names{{"b"}}));
  ASSERT_TRUE(probe("a").WaitForRejection());
  ASSERT_EQ(probe("a").rejections().size(), 1u);
  EXPECT_EQ(probe("a").rejections()[0].code(), absl::StatusCode::kCancelled);

  // A batch whose every task is cancelled runs nothing; the next one runs.
  ASSERT_TRUE(Schedule("c").ok());
  probe("c").Cancel();
  AdvanceUs(2000);
  ASSERT_TRUE(probe("c").WaitForRejection());
  ASSERT_TRUE(Schedule("d").ok());
  AdvanceUs(2000);
  ASSERT_TRUE(runner_.WaitForFinished(2));
  EXPECT_EQ(BatchNames(), (Names{{"b"}, {"d"}}));
  EXPECT_EQ(scheduler_->stats().rejected_cancelled, 2);
}

TEST_F(BatchSchedulerTest, HighPriorityTasksGoFirst) {
  Scheduler::Options options;
  options.max_batch_size = 2;
  Start(options);
  runner_.Hold();
  ASSERT_TRUE(Schedule("busy").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));

  ASSERT_TRUE(Schedule("n1").ok());
  ASSERT_TRUE(Schedule("n2").ok());
  ASSERT_TRUE(Schedule("h1", Priority::kHigh).ok());
  ASSERT_TRUE(Schedule("n3").ok());
  ASSERT_TRUE(Schedule("h2", Priority::kHigh).ok());
  runner_.Release();

  ASSERT_TRUE(runner_.WaitForFinished(4));
  EXPECT_EQ(BatchNames(),
            (Names{{"busy"}, {"h1", "h2"}, {"n1", "n2"}, {"n3"}}));
}

TEST_F(BatchSchedulerTest, MixedPrioritiesFillOneBatch) {
  Scheduler::Options options;
  options.max_batch_size = 4;
  Start(options);
  runner_.Hold();
  ASSERT_TRUE(Schedule("busy").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));

  ASSERT_TRUE(Schedule("n1").ok());
  ASSERT_TRUE(Schedule("h1", Priority::kHigh).ok());
  ASSERT_TRUE(Schedule("n2").ok());
  ASSERT_TRUE(Schedule("h2", Priority::kHigh).ok());
  ASSERT_TRUE(Schedule("n3").ok());
  runner_.Release();

  ASSERT_TRUE(runner_.WaitForFinished(3));
  EXPECT_EQ(BatchNames(), (Names{{"busy"}, {"h1", "h2", "n1", "n2"}, {"n3"}}));
}

TEST_F(BatchSchedulerTest, TwoWorkersRunTwoBatchesConcurrently) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_batch_size = 2;
  options.num_workers = 2;
  Start(options);
  runner_.Hold();

  for (const std::string name : {"a", "b", "c", "d", "e", "f"}) {
    ASSERT_TRUE(Schedule(name).ok());
  }
  ASSERT_TRUE(runner_.WaitForRunning(2));
  EXPECT_EQ(scheduler_->in_flight_batches(), 2);
  EXPECT_EQ(scheduler_->queue_depth(), 2u);  // both workers busy

  runner_.Release();
  ASSERT_TRUE(runner_.WaitForFinished(3));
  Names batches = BatchNames();
  std::sort(batches.begin(), batches.end());
  EXPECT_EQ(batches, (Names{{"a", "b"}, {"c", "d"}, {"e", "f"}}));
  EXPECT_EQ(clock_.Now(), t0_);
}

TEST_F(BatchSchedulerTest, StopRunsQueuedTasksThenRefusesWithUnavailable) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_batch_size = 2;
  options.max_queue_delay_us = 2000;
  Start(options);
  runner_.Hold();
  ASSERT_TRUE(Schedule("x1").ok());
  ASSERT_TRUE(Schedule("x2").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));
  for (const std::string name : {"a", "b", "c"}) {
    ASSERT_TRUE(Schedule(name).ok());
  }

  absl::Notification stopped;
  std::thread stopper([&] {
    scheduler_->Stop();
    stopped.Notify();
  });
  runner_.Release();
  // Fake time never moves: "c" must be closed without waiting for its delay.
  const bool drained =
      stopped.WaitForNotificationWithTimeout(absl::Seconds(10));
  if (!drained) AdvanceUs(options.max_queue_delay_us);  // unblock, then fail
  stopper.join();
  ASSERT_TRUE(drained);

  EXPECT_EQ(BatchNames(), (Names{{"x1", "x2"}, {"a", "b"}, {"c"}}));
  EXPECT_EQ(runner_.num_finished(), 3);
  std::unique_ptr<TestTask> late = MakeTask("late");
  EXPECT_EQ(scheduler_->Schedule(&late).code(), absl::StatusCode::kUnavailable);
  EXPECT_NE(late, nullptr);
  EXPECT_EQ(scheduler_->stats().refused_draining, 1);
  scheduler_->Stop();  // idempotent
}

TEST_F(BatchSchedulerTest, StopWaitsForTheBatchInFlight) {
  Scheduler::Options options;
  options.max_batch_size = 1;
  Start(options);
  runner_.Hold();
  ASSERT_TRUE(Schedule("a").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));

  absl::Notification stopped;
  std::thread stopper([&] {
    scheduler_->Stop();
    stopped.Notify();
  });
  // A negative check: a correct Stop() cannot return while "a" is held, so
  // this wait never fails spuriously; it gives a broken one time to return.
  EXPECT_FALSE(stopped.WaitForNotificationWithTimeout(absl::Milliseconds(50)));
  EXPECT_EQ(scheduler_->in_flight_batches(), 1);

  runner_.Release();
  ASSERT_TRUE(stopped.WaitForNotificationWithTimeout(absl::Seconds(10)));
  stopper.join();
  EXPECT_EQ(runner_.num_finished(), 1);
  EXPECT_EQ(scheduler_->in_flight_batches(), 0);
}

TEST_F(BatchSchedulerTest, CreateRejectsEachBadOptionQuotingTheValue) {
  struct BadOption {
    std::function<void(Scheduler::Options&)> spoil;
    std::string message;
  };
  const std::vector<BadOption> cases = {
      {[](auto& o) { o.policy = static_cast<BatchingPolicy>(7); },
       "policy must be kEager or kFixedDelay; got 7"},
      {[](auto& o) { o.max_batch_size = 0; },
       "max_batch_size must be at least 1; got 0"},
      {[](auto& o) { o.max_batch_size = -4; },
       "max_batch_size must be at least 1; got -4"},
      {[](auto& o) { o.max_queue_delay_us = -1; },
       "max_queue_delay_us must be at least 0; got -1"},
      {[](auto& o) { o.max_queue_size = 0; },
       "HIGH level: max_queued must be at least 1; got 0"},
      {[](auto& o) { o.num_workers = -2; },
       "num_workers must be at least 1; got -2"},
  };
  for (const BadOption& bad : cases) {
    Scheduler::Options options;
    options.clock = &clock_;
    bad.spoil(options);
    const absl::StatusOr<std::unique_ptr<Scheduler>> scheduler =
        Scheduler::Create(options, &runner_);
    EXPECT_EQ(scheduler.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(scheduler.status().message(), bad.message);
  }
  EXPECT_EQ(Scheduler::Create(Scheduler::Options(), nullptr).status().code(),
            absl::StatusCode::kInvalidArgument);

  Scheduler::Options smallest;
  smallest.max_batch_size = 1;
  smallest.max_queue_delay_us = 0;
  smallest.max_queue_size = 1;
  smallest.num_workers = 1;
  smallest.clock = &clock_;
  EXPECT_TRUE(Scheduler::Create(smallest, &runner_).ok());
}

TEST_F(BatchSchedulerTest, ScheduleRefusesNullAndOutOfRangePriority) {
  Start(DefaultOptions());
  EXPECT_EQ(scheduler_->Schedule(nullptr).code(),
            absl::StatusCode::kInvalidArgument);
  std::unique_ptr<TestTask> empty;
  EXPECT_EQ(scheduler_->Schedule(&empty).code(),
            absl::StatusCode::kInvalidArgument);
  std::unique_ptr<TestTask> odd = MakeTask("odd", static_cast<Priority>(2));
  const absl::Status status = scheduler_->Schedule(&odd);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(status.message(), HasSubstr("got 2"));
  EXPECT_NE(odd, nullptr);
}

TEST_F(BatchSchedulerTest, StatsAndObserversCountEveryOutcome) {
  Scheduler::Options options;
  options.policy = BatchingPolicy::kFixedDelay;
  options.max_batch_size = 2;
  options.max_queue_delay_us = 1000;
  options.max_queue_size =
      2;  // per level: "c" is HIGH, "d" and "e" fill NORMAL
  Start(options);
  runner_.Hold();

  ASSERT_TRUE(Schedule("a").ok());
  ASSERT_TRUE(Schedule("b").ok());
  ASSERT_TRUE(runner_.WaitForRunning(1));
  EXPECT_EQ(scheduler_->in_flight_batches(), 1);
  ASSERT_TRUE(
      Schedule("c", Priority::kHigh, t0_ + absl::Microseconds(500)).ok());
  ASSERT_TRUE(Schedule("d").ok());
  ASSERT_TRUE(Schedule("e").ok());
  EXPECT_EQ(scheduler_->queue_depth(), 3u);
  EXPECT_EQ(Schedule("f").code(), absl::StatusCode::kResourceExhausted);
  EXPECT_EQ(Schedule("g", Priority::kNormal, t0_).code(),
            absl::StatusCode::kDeadlineExceeded);
  probe("d").Cancel();
  AdvanceUs(1000);  // "c" expires while the only worker is busy

  runner_.Release();
  ASSERT_TRUE(runner_.WaitForFinished(2));
  ASSERT_TRUE(probe("c").WaitForRejection());
  ASSERT_TRUE(probe("d").WaitForRejection());
  scheduler_->Stop();
  EXPECT_EQ(Schedule("h").code(), absl::StatusCode::kUnavailable);

  EXPECT_EQ(BatchNames(), (Names{{"a", "b"}, {"e"}}));
  const Scheduler::Stats stats = scheduler_->stats();
  EXPECT_EQ(stats.accepted, 5);
  EXPECT_EQ(stats.tasks_run, 3);
  EXPECT_EQ(stats.batches_run, 2);
  EXPECT_EQ(stats.refused_overload, 1);
  EXPECT_EQ(stats.refused_expired, 1);
  EXPECT_EQ(stats.refused_draining, 1);
  EXPECT_EQ(stats.rejected_expired, 1);
  EXPECT_EQ(stats.rejected_cancelled, 1);
  EXPECT_EQ(scheduler_->queue_depth(), 0u);
  EXPECT_EQ(scheduler_->in_flight_batches(), 0);
}

// ---------------------------------------------------------------------------
// Real clock, many producers: every task ends exactly one way.

struct StressLedger {
  explicit StressLedger(int tasks)
      : cancelled(tasks), runs(tasks), rejections(tasks), refusals(tasks) {}
  std::vector<std::atomic<bool>> cancelled;
  std::vector<std::atomic<int>> runs;
  std::vector<std::atomic<int>> rejections;
  std::vector<std::atomic<int>> refusals;
  std::atomic<int> refused_calls{0};  // every non-OK Schedule(), retries too
  std::atomic<int> oversized_batches{0};
};

class StressTask : public BatchTask {
 public:
  StressTask(int id, Priority priority, absl::Time deadline,
             StressLedger* ledger)
      : id_(id), priority_(priority), deadline_(deadline), ledger_(ledger) {}

  absl::Time deadline() const override { return deadline_; }
  Priority priority() const override { return priority_; }
  bool IsCancelled() const override { return ledger_->cancelled[id_].load(); }
  void Reject(absl::Status status) override { ++ledger_->rejections[id_]; }
  int id() const { return id_; }

 private:
  const int id_;
  const Priority priority_;
  const absl::Time deadline_;
  StressLedger* const ledger_;
};

class CountingRunner : public BatchRunner<StressTask> {
 public:
  CountingRunner(StressLedger* ledger, int max_batch_size)
      : ledger_(ledger), max_batch_size_(max_batch_size) {}
  void RunBatch(std::vector<std::unique_ptr<StressTask>> batch) override {
    if (batch.empty() || static_cast<int>(batch.size()) > max_batch_size_) {
      ++ledger_->oversized_batches;
    }
    for (const auto& task : batch) ++ledger_->runs[task->id()];
  }

 private:
  StressLedger* const ledger_;
  const int max_batch_size_;
};

class BatchSchedulerStressTest
    : public ::testing::TestWithParam<BatchingPolicy> {};

TEST_P(BatchSchedulerStressTest, EveryTaskRunsOrIsRejectedExactlyOnce) {
  constexpr int kProducers = 8;
  constexpr int kTasksPerProducer = 500;
  constexpr int kTasks = kProducers * kTasksPerProducer;
  StressLedger ledger(kTasks);
  OneQueue<StressTask>::Options options;
  options.policy = GetParam();
  options.max_batch_size = 8;
  options.max_queue_delay_us = 100;
  options.max_queue_size = 64;
  options.num_workers = 2;
  CountingRunner runner(&ledger, options.max_batch_size);
  auto scheduler = OneQueue<StressTask>::Create(options, &runner);
  ASSERT_TRUE(scheduler.ok()) << scheduler.status();

  // Stop() races the last quarter of the producers' work.
  std::atomic<int> attempted{0};
  absl::Notification three_quarters_attempted;
  std::vector<std::thread> producers;
  for (int p = 0; p < kProducers; ++p) {
    producers.emplace_back([&, p] {
      std::mt19937 random(p);
      for (int i = 0; i < kTasksPerProducer; ++i) {
        const int id = p * kTasksPerProducer + i;
        const Priority priority =
            random() % 2 == 0 ? Priority::kHigh : Priority::kNormal;
        absl::Time deadline = absl::InfiniteFuture();
        if (random() % 4 == 0) {
          // From already passed to a few hundred microseconds ahead.
          deadline = absl::Now() +
                     absl::Microseconds(static_cast<int>(random() % 400) - 50);
        }
        auto task =
            std::make_unique<StressTask>(id, priority, deadline, &ledger);
        absl::Status status = (*scheduler)->Schedule(&task);
        // Back off on overload a while, as a client would.
        for (int retry = 0; retry < 1000 && absl::IsResourceExhausted(status);
             ++retry) {
          ++ledger.refused_calls;
          std::this_thread::yield();
          status = (*scheduler)->Schedule(&task);
        }
        if (!status.ok()) {
          EXPECT_NE(task, nullptr);
          ++ledger.refused_calls;
          ++ledger.refusals[id];
        } else if (random() % 8 == 0) {
          ledger.cancelled[id].store(true);
        }
        if (++attempted == kTasks * 3 / 4) three_quarters_attempted.Notify();
      }
    });
  }
  three_quarters_attempted.WaitForNotification();
  (*scheduler)->Stop();
  for (std::thread& producer : producers) producer.join();

  int ran = 0, rejected = 0, refused = 0;
  for (int id = 0; id < kTasks; ++id) {
    const int outcomes =
        ledger.runs[id] + ledger.rejections[id] + ledger.refusals[id];
    ASSERT_EQ(outcomes, 1) << "task " << id;
    ran += ledger.runs[id];
    rejected += ledger.rejections[id];
    refused += ledger.refusals[id];
  }
  EXPECT_EQ(ledger.oversized_batches.load(), 0);
  const OneQueue<StressTask>::Stats stats = (*scheduler)->stats();
  EXPECT_EQ(stats.tasks_run, ran);
  EXPECT_EQ(stats.rejected_expired + stats.rejected_cancelled, rejected);
  EXPECT_EQ(
      stats.refused_overload + stats.refused_expired + stats.refused_draining,
      ledger.refused_calls.load());
  EXPECT_EQ(stats.accepted, ran + rejected);
  EXPECT_EQ(stats.accepted + refused, kTasks);
  EXPECT_GT(ran, 0);
  EXPECT_GT(stats.refused_expired,
            0);  // the seeded deadlines include past ones
}

INSTANTIATE_TEST_SUITE_P(
    Policies, BatchSchedulerStressTest,
    ::testing::Values(BatchingPolicy::kEager, BatchingPolicy::kFixedDelay),
    [](const ::testing::TestParamInfo<BatchingPolicy>& info) {
      return std::string(BatchingPolicyName(info.param));
    });

}  // namespace
}  // namespace gcvla
