#include "client/loadgen/stats_recorder.h"

#include <algorithm>
#include <numeric>

namespace gcvla::loadgen {
namespace {

constexpr int64_t kLateThresholdUs = 1000;

}  // namespace

void StatsRecorder::RecordOk(int64_t latency_us,
                             const v1::ServerTiming& timing) {
  const int64_t batch = std::max<int64_t>(timing.batch_size(), 1);
  absl::MutexLock lock(&mu_);
  latencies_us_.push_back(latency_us);
  sum_queue_us_ += timing.queue_us();
  sum_preprocess_us_ += timing.preprocess_us();
  sum_compute_us_ += timing.compute_us();
  sum_total_us_ += timing.total_us();
  sum_inverse_batch_ += 1.0 / static_cast<double>(batch);
  ++batch_histogram_[batch];
  progress_batch_sum_ += batch;
}

void StatsRecorder::RecordOk(int64_t latency_us,
                             const v1::ActResponse& response) {
  RecordOk(latency_us, response.timing());
  if (!response.rtc().applied()) return;
  absl::MutexLock lock(&mu_);
  ++rtc_applied_;
}

void StatsRecorder::RecordError(const absl::Status& status,
                                int64_t latency_us) {
  absl::MutexLock lock(&mu_);
  ++failed_;
  const std::string code = absl::StatusCodeToString(status.code());
  ++errors_by_code_[code];
  error_latencies_us_[code].push_back(latency_us);
}

void StatsRecorder::RecordScheduleLag(int64_t lag_us) {
  absl::MutexLock lock(&mu_);
  lags_us_.push_back(lag_us);
}

void StatsRecorder::RecordUnsent(int64_t count) {
  absl::MutexLock lock(&mu_);
  unsent_ += count;
}

StatsRecorder::Progress StatsRecorder::TakeProgress() {
  absl::MutexLock lock(&mu_);
  Progress progress;
  progress.ok = static_cast<int64_t>(latencies_us_.size());
  progress.failed = failed_;
  std::vector<int64_t> window(latencies_us_.begin() + progress_mark_,
                              latencies_us_.end());
  if (!window.empty()) {
    std::sort(window.begin(), window.end());
    progress.p50_us = NearestRankPercentile(window, 50);
    progress.p99_us = NearestRankPercentile(window, 99);
    progress.mean_batch_size = static_cast<double>(progress_batch_sum_) /
                               static_cast<double>(window.size());
  }
  progress_mark_ = latencies_us_.size();
  progress_batch_sum_ = 0;
  return progress;
}

void StatsRecorder::Finalize(RunResult* result) const {
  absl::MutexLock lock(&mu_);
  const int64_t ok = static_cast<int64_t>(latencies_us_.size());
  result->requests_ok = ok;
  result->requests_failed = failed_;
  result->requests_sent = ok + failed_;
  result->throughput_rps =
      result->measured_s > 0 ? static_cast<double>(ok) / result->measured_s : 0;
  result->latency = SummarizeLatencies(latencies_us_);
  result->errors_by_code = errors_by_code_;
  result->error_latency_by_code.clear();
  for (const auto& [code, samples] : error_latencies_us_) {
    result->error_latency_by_code[code] = SummarizeLatencies(samples);
  }

  result->rtc_applied = rtc_applied_;
  ServerSplit& server = result->server;
  server = ServerSplit();
  server.samples = ok;
  server.batch_size_histogram = batch_histogram_;
  if (ok > 0) {
    const double n = static_cast<double>(ok);
    server.mean_queue_us = static_cast<double>(sum_queue_us_) / n;
    server.mean_preprocess_us = static_cast<double>(sum_preprocess_us_) / n;
    server.mean_compute_us = static_cast<double>(sum_compute_us_) / n;
    server.mean_total_us = static_cast<double>(sum_total_us_) / n;
    int64_t batch_sum = 0;
    for (const auto& [size, count] : batch_histogram_) {
      batch_sum += size * count;
    }
    server.mean_batch_size = static_cast<double>(batch_sum) / n;
    server.mean_batch_size_per_batch = n / sum_inverse_batch_;
  }
  if (result->has_schedule) {
    result->schedule.lag_us = SummarizeLatencies(lags_us_);
    result->schedule.late_requests =
        std::count_if(lags_us_.begin(), lags_us_.end(),
                      [](int64_t lag) { return lag > kLateThresholdUs; });
    result->schedule.unsent = unsent_;
  }
}

}  // namespace gcvla::loadgen
