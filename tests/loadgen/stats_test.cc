// The load generator's statistics: nearest-rank percentiles, the server
// split and batch-size means, error counts, the open-loop schedule, and the
// JSON schema of a result.
#include <gtest/gtest.h>

#include <algorithm>
#include <numeric>
#include <vector>

#include "absl/status/status.h"
#include "client/loadgen/latency_summary.h"
#include "client/loadgen/open_loop_schedule.h"
#include "client/loadgen/result_json.h"
#include "client/loadgen/stats_recorder.h"

namespace gcvla::loadgen {
namespace {

v1::ServerTiming Timing(int64_t queue_us, int64_t preprocess_us,
                        int64_t compute_us, uint32_t batch_size) {
  v1::ServerTiming timing;
  timing.set_queue_us(queue_us);
  timing.set_preprocess_us(preprocess_us);
  timing.set_compute_us(compute_us);
  timing.set_total_us(queue_us + preprocess_us + compute_us);
  timing.set_batch_size(batch_size);
  return timing;
}

TEST(LatencySummaryTest, NearestRankOfOneToHundredIsTheRank) {
  std::vector<int64_t> samples(100);
  std::iota(samples.begin(), samples.end(), 1);
  std::reverse(samples.begin(), samples.end());  // order must not matter
  const LatencySummary s = SummarizeLatencies(samples);
  EXPECT_EQ(s.count, 100);
  EXPECT_DOUBLE_EQ(s.mean_us, 50.5);
  EXPECT_EQ(s.min_us, 1);
  EXPECT_EQ(s.p50_us, 50);
  EXPECT_EQ(s.p90_us, 90);
  EXPECT_EQ(s.p95_us, 95);
  EXPECT_EQ(s.p99_us, 99);
  EXPECT_EQ(s.max_us, 100);
}

TEST(LatencySummaryTest, NearestRankRoundsTheRankUp) {
  const std::vector<int64_t> sorted = {10, 20, 30, 40};
  EXPECT_EQ(NearestRankPercentile(sorted, 0), 10);   // rank clamped to 1
  EXPECT_EQ(NearestRankPercentile(sorted, 25), 10);  // rank 1
  EXPECT_EQ(NearestRankPercentile(sorted, 26), 20);  // rank ceil(1.04) = 2
  EXPECT_EQ(NearestRankPercentile(sorted, 50), 20);
  EXPECT_EQ(NearestRankPercentile(sorted, 99), 40);
  EXPECT_EQ(NearestRankPercentile(sorted, 100), 40);
}

TEST(LatencySummaryTest, SingleSampleIsEveryPercentile) {
  const LatencySummary s = SummarizeLatencies({7});
  EXPECT_EQ(s.count, 1);
  EXPECT_DOUBLE_EQ(s.mean_us, 7);
  EXPECT_EQ(s.min_us, 7);
  EXPECT_EQ(s.p50_us, 7);
  EXPECT_EQ(s.p99_us, 7);
  EXPECT_EQ(s.max_us, 7);
}

TEST(LatencySummaryTest, EmptySampleIsAllZero) {
  const LatencySummary s = SummarizeLatencies({});
  EXPECT_EQ(s.count, 0);
  EXPECT_DOUBLE_EQ(s.mean_us, 0);
  EXPECT_EQ(s.p50_us, 0);
  EXPECT_EQ(s.p99_us, 0);
  EXPECT_EQ(s.max_us, 0);
  EXPECT_EQ(NearestRankPercentile({}, 50), 0);
}

TEST(StatsRecorderTest, ServerSplitAndBothBatchMeans) {
  StatsRecorder stats;
  // One batch of 1 and one batch of 4, as the client sees them.
  stats.RecordOk(100, Timing(10, 20, 300, 1));
  for (int i = 0; i < 4; ++i) stats.RecordOk(200, Timing(30, 40, 500, 4));
  RunResult result;
  result.measured_s = 2.0;
  stats.Finalize(&result);
  EXPECT_EQ(result.requests_ok, 5);
  EXPECT_EQ(result.requests_failed, 0);
  EXPECT_EQ(result.requests_sent, 5);
  EXPECT_DOUBLE_EQ(result.throughput_rps, 2.5);
  EXPECT_EQ(result.latency.p50_us, 200);
  EXPECT_EQ(result.latency.min_us, 100);
  EXPECT_EQ(result.server.samples, 5);
  EXPECT_DOUBLE_EQ(result.server.mean_queue_us, (10 + 4 * 30) / 5.0);
  EXPECT_DOUBLE_EQ(result.server.mean_preprocess_us, (20 + 4 * 40) / 5.0);
  EXPECT_DOUBLE_EQ(result.server.mean_compute_us, (300 + 4 * 500) / 5.0);
  EXPECT_DOUBLE_EQ(result.server.mean_total_us, (330 + 4 * 570) / 5.0);
  EXPECT_DOUBLE_EQ(result.server.mean_batch_size, 17.0 / 5.0);
  EXPECT_DOUBLE_EQ(result.server.mean_batch_size_per_batch, 2.5);
  const std::map<int64_t, int64_t> expected = {{1, 1}, {4, 4}};
  EXPECT_EQ(result.server.batch_size_histogram, expected);
  EXPECT_FALSE(result.has_schedule);
}

TEST(StatsRecorderTest, CountsResponsesThatSayRtcWasApplied) {
  StatsRecorder stats;
  v1::ActResponse first_step;  // RTC asked, no previous chunk yet
  first_step.mutable_timing()->set_batch_size(2);
  first_step.mutable_rtc()->set_applied(false);
  v1::ActResponse later_step = first_step;
  later_step.mutable_rtc()->set_applied(true);
  stats.RecordOk(100, first_step);
  stats.RecordOk(200, later_step);
  stats.RecordOk(300, later_step);
  stats.RecordOk(400, v1::ServerTiming());

  RunResult result;
  result.measured_s = 1;
  stats.Finalize(&result);

  EXPECT_EQ(result.rtc_applied, 2);
  EXPECT_EQ(result.requests_ok, 4);
  EXPECT_EQ(result.server.batch_size_histogram.at(2), 3);
}

TEST(StatsRecorderTest, ErrorsAreCountedByCodeNameAndNotInLatency) {
  StatsRecorder stats;
  stats.RecordOk(50, Timing(0, 0, 0, 1));
  stats.RecordError(absl::ResourceExhaustedError("queue full"), 30);
  stats.RecordError(absl::ResourceExhaustedError("queue full"), 10);
  stats.RecordError(absl::UnavailableError("draining"), 7);
  RunResult result;
  result.measured_s = 1.0;
  stats.Finalize(&result);
  EXPECT_EQ(result.requests_sent, 4);
  EXPECT_EQ(result.requests_ok, 1);
  EXPECT_EQ(result.requests_failed, 3);
  EXPECT_DOUBLE_EQ(result.throughput_rps, 1.0);
  EXPECT_EQ(result.latency.count, 1);
  const std::map<std::string, int64_t> expected = {{"RESOURCE_EXHAUSTED", 2},
                                                   {"UNAVAILABLE", 1}};
  EXPECT_EQ(result.errors_by_code, expected);
  ASSERT_EQ(result.error_latency_by_code.size(), 2u);
  const LatencySummary& refused =
      result.error_latency_by_code.at("RESOURCE_EXHAUSTED");
  EXPECT_EQ(refused.count, 2);
  EXPECT_EQ(refused.min_us, 10);
  EXPECT_EQ(refused.max_us, 30);
  EXPECT_EQ(result.error_latency_by_code.at("UNAVAILABLE").p99_us, 7);
}

TEST(StatsRecorderTest, ScheduleLagCountsLateAndUnsent) {
  StatsRecorder stats;
  for (int64_t lag : {0, 500, 1000, 1001, 5000}) stats.RecordScheduleLag(lag);
  stats.RecordUnsent(3);
  RunResult result;
  result.has_schedule = true;
  stats.Finalize(&result);
  EXPECT_EQ(result.schedule.lag_us.count, 5);
  EXPECT_EQ(result.schedule.lag_us.p50_us, 1000);
  EXPECT_EQ(result.schedule.lag_us.max_us, 5000);
  EXPECT_EQ(result.schedule.late_requests, 2);  // strictly over 1 ms
  EXPECT_EQ(result.schedule.unsent, 3);
}

TEST(StatsRecorderTest, ProgressWindowRestartsAfterEachTake) {
  StatsRecorder stats;
  for (int64_t us : {10, 20, 30}) stats.RecordOk(us, Timing(0, 0, 0, 2));
  StatsRecorder::Progress first = stats.TakeProgress();
  EXPECT_EQ(first.ok, 3);
  EXPECT_EQ(first.p50_us, 20);
  EXPECT_DOUBLE_EQ(first.mean_batch_size, 2);
  stats.RecordOk(1000, Timing(0, 0, 0, 8));
  StatsRecorder::Progress second = stats.TakeProgress();
  EXPECT_EQ(second.ok, 4);
  EXPECT_EQ(second.p50_us, 1000);
  EXPECT_EQ(second.p99_us, 1000);
  EXPECT_DOUBLE_EQ(second.mean_batch_size, 8);
}

TEST(OpenLoopScheduleTest, RequestIDueAtIOverRate) {
  const OpenLoopSchedule schedule = OpenLoopSchedule::Create(200).value();
  EXPECT_EQ(schedule.SendOffsetUs(0), 0);
  EXPECT_EQ(schedule.SendOffsetUs(1), 5000);
  EXPECT_EQ(schedule.SendOffsetUs(199), 995000);
  EXPECT_EQ(schedule.RequestsWithin(1000000), 200);  // 0 .. 995000
  EXPECT_EQ(schedule.RequestsWithin(1000001), 201);
  EXPECT_EQ(schedule.RequestsWithin(5000), 1);
  EXPECT_EQ(schedule.RequestsWithin(0), 0);
}

TEST(OpenLoopScheduleTest, FractionalRateRoundsToNearestMicrosecond) {
  const OpenLoopSchedule schedule = OpenLoopSchedule::Create(3).value();
  EXPECT_EQ(schedule.SendOffsetUs(1), 333333);
  EXPECT_EQ(schedule.SendOffsetUs(2), 666667);
  EXPECT_EQ(schedule.SendOffsetUs(3), 1000000);
  EXPECT_EQ(schedule.RequestsWithin(1000000), 3);
}

TEST(OpenLoopScheduleTest, RejectsNonPositiveRate) {
  EXPECT_EQ(OpenLoopSchedule::Create(0).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(OpenLoopSchedule::Create(-1).status().code(),
            absl::StatusCode::kInvalidArgument);
}

RunResult HandMadeResult() {
  RunResult r;
  r.mode = "open_loop";
  r.transport = "stream";
  r.concurrency = 8;
  r.target_rate_rps = 100;
  r.image_size = 224;
  r.encoding = "jpeg";
  r.warmup_s = 1;
  r.measured_s = 2;
  r.requests_sent = 3;
  r.requests_ok = 2;
  r.requests_failed = 1;
  r.throughput_rps = 1;
  r.latency = SummarizeLatencies({100, 300});
  r.priority = "high";
  r.model = "arm:3";
  r.errors_by_code = {{"UNAVAILABLE", 1}};
  r.error_latency_by_code = {{"UNAVAILABLE", SummarizeLatencies({40})}};
  r.retries = 7;
  r.server.samples = 2;
  r.server.mean_batch_size = 4;
  r.server.batch_size_histogram = {{4, 2}};
  r.has_schedule = true;
  r.schedule.lag_us = SummarizeLatencies({5});
  r.schedule.late_requests = 0;
  r.schedule.unsent = 1;
  r.rtc_mode = "guided";
  r.rtc_executed_steps = 5;
  r.rtc_delay_steps = 2;
  r.rtc_max_guidance_weight = 2.5;
  r.rtc_applied = 1;
  return r;
}

TEST(ResultJsonTest, KeysAndTypesFollowTheSchema) {
  const nlohmann::json j = RunResultToJson(HandMadeResult());
  EXPECT_EQ(j.at("mode"), "open_loop");
  EXPECT_EQ(j.at("transport"), "stream");
  EXPECT_TRUE(j.at("concurrency").is_number_integer());
  EXPECT_EQ(j.at("concurrency"), 8);
  EXPECT_EQ(j.at("priority"), "high");
  EXPECT_EQ(j.at("model"), "arm:3");
  EXPECT_TRUE(j.at("target_rate_rps").is_number());
  EXPECT_EQ(j.at("image_size"), 224);
  EXPECT_EQ(j.at("encoding"), "jpeg");
  EXPECT_DOUBLE_EQ(j.at("measured_s").get<double>(), 2);
  EXPECT_EQ(j.at("requests").at("sent"), 3);
  EXPECT_EQ(j.at("requests").at("ok"), 2);
  EXPECT_EQ(j.at("requests").at("failed"), 1);
  EXPECT_DOUBLE_EQ(j.at("throughput_rps").get<double>(), 1);
  const nlohmann::json& latency = j.at("latency_us");
  for (const char* key : {"count", "min", "p50", "p90", "p95", "p99", "max"}) {
    EXPECT_TRUE(latency.at(key).is_number_integer()) << key;
  }
  EXPECT_DOUBLE_EQ(latency.at("mean").get<double>(), 200);
  EXPECT_EQ(latency.at("p50"), 100);
  EXPECT_EQ(latency.at("max"), 300);
  EXPECT_EQ(j.at("errors_by_code").at("UNAVAILABLE"), 1);
  EXPECT_EQ(j.at("error_latency_us").at("UNAVAILABLE").at("p99"), 40);
  EXPECT_EQ(j.at("retries"), 7);
  const nlohmann::json& server = j.at("server");
  for (const char* key :
       {"mean_queue_us", "mean_preprocess_us", "mean_compute_us",
        "mean_total_us", "mean_batch_size", "mean_batch_size_per_batch"}) {
    EXPECT_TRUE(server.at(key).is_number()) << key;
  }
  EXPECT_EQ(server.at("samples"), 2);
  EXPECT_EQ(server.at("batch_size_histogram").at("4"), 2);
  EXPECT_EQ(j.at("schedule").at("lag_us").at("p99"), 5);
  EXPECT_EQ(j.at("schedule").at("unsent"), 1);
  const nlohmann::json& rtc = j.at("rtc");
  EXPECT_EQ(rtc.at("mode"), "guided");
  EXPECT_EQ(rtc.at("executed_steps"), 5);
  EXPECT_EQ(rtc.at("delay_steps"), 2);
  EXPECT_DOUBLE_EQ(rtc.at("max_guidance_weight").get<double>(), 2.5);
  EXPECT_EQ(rtc.at("applied"), 1);
  EXPECT_EQ(j.size(), 19u);  // no key beyond the documented ones
}

TEST(ResultJsonTest, ClosedLoopHasNullScheduleAndSweepIsAnArray) {
  RunResult closed = HandMadeResult();
  closed.has_schedule = false;
  const nlohmann::json array = RunResultsToJson({closed, closed});
  ASSERT_TRUE(array.is_array());
  ASSERT_EQ(array.size(), 2u);
  EXPECT_TRUE(array[1].at("schedule").is_null());
  EXPECT_TRUE(array[0].at("errors_by_code").is_object());
}

}  // namespace
}  // namespace gcvla::loadgen
