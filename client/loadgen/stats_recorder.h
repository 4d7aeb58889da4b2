// Collects the outcome of every measured request of a run and turns them
// into a RunResult. Owns the raw samples. Thread-safe: load threads call
// Record*() concurrently, the progress thread calls Progress(), and
// Finalize() may be called at any time (usually once, after the threads
// stopped). Outcomes are only added, never removed.
#ifndef GCVLA_CLIENT_LOADGEN_STATS_RECORDER_H_
#define GCVLA_CLIENT_LOADGEN_STATS_RECORDER_H_

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "client/loadgen/run_result.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::loadgen {

class StatsRecorder {
 public:
  // Running totals for the live progress line.
  struct Progress {
    int64_t ok = 0;
    int64_t failed = 0;
    int64_t p50_us = 0;  // over the samples since the previous Progress()
    int64_t p99_us = 0;
    double mean_batch_size = 0;  // same window, request-weighted
  };

  // A successful request: client latency and the server's timing.
  void RecordOk(int64_t latency_us, const v1::ServerTiming& timing);
  // The same from the whole response; also counts it in rtc_applied when
  // its RtcDiagnostics say real-time chunking was applied.
  void RecordOk(int64_t latency_us, const v1::ActResponse& response);
  // A failed request and its client latency, counted under its status
  // code's name.
  void RecordError(const absl::Status& status, int64_t latency_us);
  // Open loop: one request sent `lag_us` after its scheduled time.
  void RecordScheduleLag(int64_t lag_us);
  void RecordUnsent(int64_t count);

  // Totals so far, and percentiles over the samples since the last call.
  Progress TakeProgress();

  // Fills the counters, latency, errors, server split and (when
  // `result->has_schedule`) the schedule of `result`; computes
  // throughput_rps from `result->measured_s`; sets result->rtc_applied.
  void Finalize(RunResult* result) const;

 private:
  mutable absl::Mutex mu_;
  std::vector<int64_t> latencies_us_ ABSL_GUARDED_BY(mu_);
  std::vector<int64_t> lags_us_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, int64_t> errors_by_code_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, std::vector<int64_t>> error_latencies_us_
      ABSL_GUARDED_BY(mu_);
  int64_t failed_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t unsent_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t rtc_applied_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t sum_queue_us_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t sum_preprocess_us_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t sum_compute_us_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t sum_total_us_ ABSL_GUARDED_BY(mu_) = 0;
  double sum_inverse_batch_ ABSL_GUARDED_BY(mu_) = 0;
  std::map<int64_t, int64_t> batch_histogram_ ABSL_GUARDED_BY(mu_);
  // Where the current progress window starts in latencies_us_.
  size_t progress_mark_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t progress_batch_sum_ ABSL_GUARDED_BY(mu_) = 0;
};

}  // namespace gcvla::loadgen

#endif  // GCVLA_CLIENT_LOADGEN_STATS_RECORDER_H_
