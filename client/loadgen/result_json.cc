#include "client/loadgen/result_json.h"

#include <string>

namespace gcvla::loadgen {
namespace {

nlohmann::json ServerSplitToJson(const ServerSplit& server) {
  nlohmann::json histogram = nlohmann::json::object();
  for (const auto& [size, count] : server.batch_size_histogram) {
    histogram[std::to_string(size)] = count;
  }
  return {{"samples", server.samples},
          {"mean_queue_us", server.mean_queue_us},
          {"mean_preprocess_us", server.mean_preprocess_us},
          {"mean_compute_us", server.mean_compute_us},
          {"mean_total_us", server.mean_total_us},
          {"mean_batch_size", server.mean_batch_size},
          {"mean_batch_size_per_batch", server.mean_batch_size_per_batch},
          {"batch_size_histogram", histogram}};
}

}  // namespace

nlohmann::json LatencySummaryToJson(const LatencySummary& summary) {
  return {{"count", summary.count}, {"mean", summary.mean_us},
          {"min", summary.min_us},  {"p50", summary.p50_us},
          {"p90", summary.p90_us},  {"p95", summary.p95_us},
          {"p99", summary.p99_us},  {"max", summary.max_us}};
}

nlohmann::json RunResultToJson(const RunResult& result) {
  nlohmann::json errors = nlohmann::json::object();
  for (const auto& [code, count] : result.errors_by_code) errors[code] = count;
  nlohmann::json error_latency = nlohmann::json::object();
  for (const auto& [code, summary] : result.error_latency_by_code) {
    error_latency[code] = LatencySummaryToJson(summary);
  }
  nlohmann::json schedule = nullptr;
  if (result.has_schedule) {
    schedule = {{"lag_us", LatencySummaryToJson(result.schedule.lag_us)},
                {"late_requests", result.schedule.late_requests},
                {"unsent", result.schedule.unsent}};
  }
  return {{"mode", result.mode},
          {"transport", result.transport},
          {"concurrency", result.concurrency},
          {"priority", result.priority},
          {"model", result.model},
          {"target_rate_rps", result.target_rate_rps},
          {"image_size", result.image_size},
          {"encoding", result.encoding},
          {"warmup_s", result.warmup_s},
          {"measured_s", result.measured_s},
          {"requests",
           {{"sent", result.requests_sent},
            {"ok", result.requests_ok},
            {"failed", result.requests_failed}}},
          {"throughput_rps", result.throughput_rps},
          {"latency_us", LatencySummaryToJson(result.latency)},
          {"errors_by_code", errors},
          {"error_latency_us", error_latency},
          {"retries", result.retries},
          {"server", ServerSplitToJson(result.server)},
          {"rtc",
           {{"mode", result.rtc_mode},
            {"executed_steps", result.rtc_executed_steps},
            {"delay_steps", result.rtc_delay_steps},
            {"max_guidance_weight", result.rtc_max_guidance_weight},
            {"applied", result.rtc_applied}}},
          {"schedule", schedule}};
}

nlohmann::json RunResultsToJson(const std::vector<RunResult>& results) {
  nlohmann::json array = nlohmann::json::array();
  for (const RunResult& result : results) {
    array.push_back(RunResultToJson(result));
  }
  return array;
}

}  // namespace gcvla::loadgen
