// RunResult as JSON (nlohmann::json), the format of gcvla_loadgen --json.
// Stateless; safe from any thread. Schema of one result (all times µs):
//
//   {"mode": "closed_loop"|"open_loop", "transport": "act"|"stream",
//    "concurrency": int, "target_rate_rps": number (0 in closed loop),
//    "priority": "normal"|"high", "model": "NAME[:VERSION]" ("" = default),
//    "image_size": int, "encoding": "jpeg"|"png"|"rgb8",
//    "warmup_s": number, "measured_s": number,
//    "requests": {"sent": int, "ok": int, "failed": int},
//    "throughput_rps": number,                       // ok / measured_s
//    "latency_us": {"count": int, "mean": number, "min": int, "p50": int,
//                   "p90": int, "p95": int, "p99": int, "max": int},
//    "errors_by_code": {"<absl code name>": int, ...},
//    "error_latency_us": {"<absl code name>": <latency_us object>, ...},
//    "retries": int,            // tries after a failed one, warm-up included
//    "server": {"samples": int, "mean_queue_us": number,
//               "mean_preprocess_us": number, "mean_compute_us": number,
//               "mean_total_us": number, "mean_batch_size": number,
//               "mean_batch_size_per_batch": number,
//               "batch_size_histogram": {"<batch size>": int, ...}},
//    "rtc": {"mode": "off"|"guided"|"guided_hard"|"prefix",
//            "executed_steps": int, "delay_steps": int,
//            "max_guidance_weight": number,  // 0: the package default
//            "applied": int},   // ok responses with rtc.applied
//    "schedule": null | {"lag_us": <latency_us object>,
//                        "late_requests": int, "unsent": int}}
//
// Percentiles are nearest-rank (latency_summary.h): latency_us over
// successful requests, error_latency_us over each code's failed ones (how
// fast a refusal comes back). A sweep writes a JSON array of such objects, one
// per C.
#ifndef GCVLA_CLIENT_LOADGEN_RESULT_JSON_H_
#define GCVLA_CLIENT_LOADGEN_RESULT_JSON_H_

#include <nlohmann/json.hpp>
#include <vector>

#include "client/loadgen/run_result.h"

namespace gcvla::loadgen {

nlohmann::json LatencySummaryToJson(const LatencySummary& summary);
nlohmann::json RunResultToJson(const RunResult& result);
nlohmann::json RunResultsToJson(const std::vector<RunResult>& results);

}  // namespace gcvla::loadgen

#endif  // GCVLA_CLIENT_LOADGEN_RESULT_JSON_H_
