// The measured outcome of one load-generator run (one concurrency or one
// rate): what was asked for, what the client saw, and the split the server
// reported in ActResponse.timing. Plain data, filled by StatsRecorder and
// LoadGenerator, written as JSON by result_json.h. Times are microseconds
// unless the name says otherwise.
#ifndef GCVLA_CLIENT_LOADGEN_RUN_RESULT_H_
#define GCVLA_CLIENT_LOADGEN_RUN_RESULT_H_

#include <cstdint>
#include <map>
#include <string>

#include "client/loadgen/latency_summary.h"

namespace gcvla::loadgen {

// Means over the successful measured responses of their ServerTiming.
struct ServerSplit {
  int64_t samples = 0;
  double mean_queue_us = 0;
  double mean_preprocess_us = 0;
  double mean_compute_us = 0;
  double mean_total_us = 0;
  // Request-weighted: the batch size an average request ran in.
  double mean_batch_size = 0;
  // Batch-weighted: samples / sum(1 / batch_size), the mean size of the
  // batches themselves (exact when this client sent all of the server's
  // traffic, since a batch of b then answers b of our requests).
  double mean_batch_size_per_batch = 0;
  // batch_size -> number of responses that ran in a batch of that size.
  std::map<int64_t, int64_t> batch_size_histogram;
};

// Open-loop only: how far the sender fell behind its schedule.
struct ScheduleLag {
  LatencySummary lag_us;      // actual send time - scheduled send time
  int64_t late_requests = 0;  // sent more than 1 ms after their slot
  int64_t unsent = 0;         // scheduled but never sent before the stop
};

struct RunResult {
  std::string mode;                 // "closed_loop" | "open_loop"
  std::string transport;            // "act" | "stream"
  int concurrency = 0;              // episodes (closed) or max in flight (open)
  std::string priority = "normal";  // of every request: "normal" | "high"
  std::string model;  // what every request named: "NAME[:VERSION]"; "": none
  double target_rate_rps = 0;  // open loop; 0 for closed loop
  int image_size = 0;
  std::string encoding;
  double warmup_s = 0;
  double measured_s = 0;      // the window the stats below cover
  int64_t requests_sent = 0;  // in the measured window
  int64_t requests_ok = 0;
  int64_t requests_failed = 0;
  double throughput_rps = 0;  // requests_ok / measured_s
  LatencySummary latency;     // client-measured, successful requests
  std::map<std::string, int64_t> errors_by_code;  // "UNAVAILABLE" -> n
  // Client latency of the failed requests, per code.
  std::map<std::string, LatencySummary> error_latency_by_code;
  // Tries made after a failed one (--max_attempts > 1), over the whole run,
  // warm-up included: a retried request counts once above, as its last try.
  int64_t retries = 0;
  ServerSplit server;
  // Real-time chunking as every request asked for it (mode "off": none;
  // proto/enum_names.h names), and how many successful measured responses
  // said it was applied (never an episode's first step).
  std::string rtc_mode = "off";
  int64_t rtc_executed_steps = 0;
  int64_t rtc_delay_steps = 0;
  double rtc_max_guidance_weight = 0;  // 0: the package default
  int64_t rtc_applied = 0;
  bool has_schedule = false;  // true in open-loop mode
  ScheduleLag schedule;
};

}  // namespace gcvla::loadgen

#endif  // GCVLA_CLIENT_LOADGEN_RUN_RESULT_H_
