// The load generator against a real gcvla_server (embedded tiny model) run
// as a child process on a free loopback port: closed loop at C=8 batches
// across episodes with no errors; open loop keeps its schedule; streams
// work too. A few seconds each.
#include <gtest/gtest.h>

#include <string>

#include "client/loadgen/load_generator.h"
#include "tests/testing/server_process.h"

namespace gcvla::loadgen {
namespace {

using testing_util::ServerProcess;

// The default model, batching on (a fixed 2 ms delay gathers the batches
// the smoke test checks for), one intra-op thread.
class SmokeServer : public ServerProcess {
 public:
  SmokeServer()
      : ServerProcess(GCVLA_SERVER_BINARY,
                      {"--max_batch_size=16", "--batching=fixed_delay",
                       "--max_queue_delay_us=2000", "--intra_op_threads=1"}) {}
};

std::unique_ptr<LoadGenerator> Connect(const ServerProcess& server) {
  LoadGenerator::Options options;
  options.client.address = server.address();
  options.client.timeout_ms = 10000;
  options.wait_for_server_s = 60;
  options.frames.image_size = 96;  // resized by the server; small = fast
  options.frames.num_frames = 4;
  absl::StatusOr<std::unique_ptr<LoadGenerator>> generator =
      LoadGenerator::Create(options);
  EXPECT_TRUE(generator.ok()) << generator.status();
  return generator.ok() ? *std::move(generator) : nullptr;
}

int64_t LargestBatch(const RunResult& result) {
  return result.server.batch_size_histogram.empty()
             ? 0
             : result.server.batch_size_histogram.rbegin()->first;
}

TEST(LoadgenSmokeTest, ClosedLoopAtEightBatchesAcrossEpisodesWithoutErrors) {
  SmokeServer server;
  ASSERT_TRUE(server.started());
  std::unique_ptr<LoadGenerator> generator = Connect(server);
  ASSERT_NE(generator, nullptr);
  EXPECT_EQ(generator->model_info().config_name(), "tiny");
  LoadGenerator::Load load;
  load.concurrency = 8;
  load.duration_s = 2;
  load.warmup_s = 0.5;
  absl::StatusOr<RunResult> result = generator->Run(load);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_GT(result->requests_ok, 8);
  EXPECT_EQ(result->requests_failed, 0);
  EXPECT_TRUE(result->errors_by_code.empty());
  EXPECT_EQ(result->latency.count, result->requests_ok);
  EXPECT_GT(LargestBatch(*result), 1);
  EXPECT_LE(LargestBatch(*result), 8);  // never more than C in flight
  EXPECT_GT(result->server.mean_batch_size, 1.0);
  EXPECT_GT(result->server.mean_compute_us, 0);
  EXPECT_GE(result->measured_s, 2.0);
  EXPECT_GT(result->throughput_rps, 0);
}

TEST(LoadgenSmokeTest, OpenLoopAtModestRateSendsEveryRequest) {
  SmokeServer server;
  ASSERT_TRUE(server.started());
  std::unique_ptr<LoadGenerator> generator = Connect(server);
  ASSERT_NE(generator, nullptr);
  LoadGenerator::Load load;
  load.concurrency = 16;
  load.rate_rps = 20;
  load.max_requests = 20;
  load.duration_s = 0;
  load.warmup_s = 0;
  absl::StatusOr<RunResult> result = generator->Run(load);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->mode, "open_loop");
  EXPECT_EQ(result->requests_ok, 20);
  EXPECT_EQ(result->requests_failed, 0);
  EXPECT_EQ(result->schedule.unsent, 0);
  EXPECT_EQ(result->schedule.lag_us.count, 20);
  // 20 requests at 20/s: the last is due at 0.95 s.
  EXPECT_GE(result->measured_s, 0.95);
}

TEST(LoadgenSmokeTest, StreamTransportRunsRequestCountWithoutErrors) {
  SmokeServer server;
  ASSERT_TRUE(server.started());
  std::unique_ptr<LoadGenerator> generator = Connect(server);
  ASSERT_NE(generator, nullptr);
  LoadGenerator::Load load;
  load.concurrency = 4;
  load.stream = true;
  load.duration_s = 0;
  load.max_requests = 40;
  load.warmup_s = 0;
  absl::StatusOr<RunResult> result = generator->Run(load);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->transport, "stream");
  EXPECT_EQ(result->requests_ok, 40);
  EXPECT_EQ(result->requests_failed, 0);
}

// Episodes carry their state, so RTC is applied at every step but each
// episode's first: C=1 and 3-step episodes give steps 0 1 2 0 1 2.
TEST(LoadgenSmokeTest, RtcRequestsAreAppliedAfterEachEpisodesFirstStep) {
  SmokeServer server;
  ASSERT_TRUE(server.started());
  LoadGenerator::Options options;
  options.client.address = server.address();
  options.client.timeout_ms = 10000;
  options.wait_for_server_s = 60;
  options.frames.image_size = 96;
  options.frames.num_frames = 4;
  options.episode_steps = 3;
  options.rtc.set_mode(v1::RTC_MODE_GUIDED);
  options.rtc.set_executed_steps(5);
  options.rtc.set_delay_steps(2);
  absl::StatusOr<std::unique_ptr<LoadGenerator>> generator =
      LoadGenerator::Create(options);
  ASSERT_TRUE(generator.ok()) << generator.status();
  LoadGenerator::Load load;
  load.concurrency = 1;
  load.duration_s = 0;
  load.max_requests = 6;
  load.warmup_s = 0;

  absl::StatusOr<RunResult> result = (*generator)->Run(load);

  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->requests_ok, 6);
  EXPECT_EQ(result->requests_failed, 0);
  EXPECT_EQ(result->rtc_applied, 4);
  EXPECT_EQ(result->rtc_mode, "guided");
  EXPECT_EQ(result->rtc_executed_steps, 5);
  EXPECT_EQ(result->rtc_delay_steps, 2);
}

}  // namespace
}  // namespace gcvla::loadgen
