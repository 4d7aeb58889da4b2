// gcvla_loadgen: closed-loop (C concurrent episodes) or open-loop (fixed
// --rate_rps) load against a gcvla_server, over Act or StreamActions.
// Prints a progress line every second on stderr, a summary per run on
// stdout, and with --json=FILE the results (schema: result_json.h).
#include <signal.h>
#include <unistd.h>

#include <cstdio>
#include <fstream>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "client/loadgen/load_generator.h"
#include "client/loadgen/request_flags.h"
#include "client/loadgen/result_json.h"
#include "client/rtc_flags.h"
#include "proto/enum_names.h"

ABSL_FLAG(std::string, target, "127.0.0.1:50051",
          "server host:port; or replicas, balanced round robin: "
          "ip:port,ip:port,... or dns:///name:port (docs/DEPLOY.md)");
ABSL_FLAG(int, concurrency, 1,
          "closed loop: concurrent episodes; open loop: most in flight");
ABSL_FLAG(double, rate_rps, 0, "> 0: open loop at this request rate");
ABSL_FLAG(bool, stream, false, "use StreamActions (one stream per episode)");
ABSL_FLAG(double, duration_s, 5, "measured seconds per run (0: unbounded)");
ABSL_FLAG(int64_t, requests, 0, "measured requests per run (0: unbounded)");
ABSL_FLAG(double, warmup_s, 1, "seconds before measuring, per run");
ABSL_FLAG(int, image_size, 224, "pixels per side of each of the 3 views");
ABSL_FLAG(std::string, image_encoding, "jpeg", "jpeg | png | rgb8");
ABSL_FLAG(int, jpeg_quality, 90, "1..100");
ABSL_FLAG(int, frames, 8, "distinct observations, encoded once up front");
ABSL_FLAG(std::string, diagnostics, "summary", "none | summary | full");
ABSL_FLAG(int64_t, timeout_ms, 5000, "deadline of each Act call");
ABSL_FLAG(int, max_attempts, 1,
          "tries per request of UNAVAILABLE / RESOURCE_EXHAUSTED, within "
          "--timeout_ms; 1 = none, so refusals are counted, not retried");
ABSL_FLAG(int64_t, episode_steps, 200, "steps before an episode restarts");
ABSL_FLAG(std::string, sweep, "",
          "comma-separated concurrencies: a closed-loop sweep, JSON array");
ABSL_FLAG(std::string, json, "", "write the results as JSON to this file");
// Real-time chunking asked of every request (docs/MODELS.md); each episode
// carries its state, so every step after its first is guided.
ABSL_FLAG(std::string, rtc_mode, "off", "off | guided | guided_hard | prefix");
ABSL_FLAG(int64_t, rtc_executed_steps, 0, "s: 0..H");
ABSL_FLAG(int64_t, rtc_delay_steps, 0, "d: d <= s and d <= H - s");
ABSL_FLAG(double, rtc_max_guidance_weight, 0,
          "beta of the guided modes; 0: the package default");
ABSL_FLAG(double, wait_for_server_s, 30, "how long to wait for SERVING");
ABSL_FLAG(bool, quiet, false, "no progress lines");
ABSL_FLAG(std::string, priority, "normal",
          "normal | high: the priority level of every request; high needs a "
          "token with the priority role on a server with tokens");
ABSL_FLAG(std::string, model, "",
          "NAME or NAME:VERSION of the served model every request asks for "
          "(docs/MODELS.md); empty = the server's default model");
// Security (docs/SECURITY.md); the token is read from a file so that it
// does not show in `ps` or the shell history.
ABSL_FLAG(std::string, tls_ca_file, "",
          "PEM CA bundle that signed the server's certificate; set = TLS");
ABSL_FLAG(std::string, tls_cert_file, "",
          "PEM client certificate chain, for a server that requires mTLS "
          "(with --tls_key_file and --tls_ca_file)");
ABSL_FLAG(std::string, tls_key_file, "", "PEM key of --tls_cert_file");
ABSL_FLAG(std::string, auth_token_file, "",
          "file holding only the bearer token, sent as `authorization: "
          "Bearer <token>`; without --tls_ca_file only to a loopback address");

namespace gcvla::loadgen {
namespace {

absl::StatusOr<std::vector<int>> Concurrencies() {
  const std::string sweep = absl::GetFlag(FLAGS_sweep);
  if (sweep.empty()) return std::vector<int>{absl::GetFlag(FLAGS_concurrency)};
  std::vector<int> values;
  for (absl::string_view part : absl::StrSplit(sweep, ',')) {
    int c = 0;
    if (!absl::SimpleAtoi(part, &c) || c < 1) {
      return absl::InvalidArgumentError(
          absl::StrCat("--sweep: bad concurrency \"", part, "\""));
    }
    values.push_back(c);
  }
  return values;
}

absl::StatusOr<LoadGenerator::Options> GeneratorOptions() {
  LoadGenerator::Options options;
  options.client.address = absl::GetFlag(FLAGS_target);
  options.client.timeout_ms = absl::GetFlag(FLAGS_timeout_ms);
  options.client.retry.max_attempts = absl::GetFlag(FLAGS_max_attempts);
  options.client.tls_ca_file = absl::GetFlag(FLAGS_tls_ca_file);
  options.client.tls_cert_file = absl::GetFlag(FLAGS_tls_cert_file);
  options.client.tls_key_file = absl::GetFlag(FLAGS_tls_key_file);
  options.client.auth_token_file = absl::GetFlag(FLAGS_auth_token_file);
  absl::StatusOr<v1::Priority> priority =
      ParsePriorityFlag(absl::GetFlag(FLAGS_priority));
  if (!priority.ok()) return priority.status();
  options.client.priority = *priority;
  absl::StatusOr<v1::ModelSpec> model =
      ParseModelFlag(absl::GetFlag(FLAGS_model));
  if (!model.ok()) return model.status();
  options.client.model = *std::move(model);
  options.wait_for_server_s = absl::GetFlag(FLAGS_wait_for_server_s);
  options.frames.image_size = absl::GetFlag(FLAGS_image_size);
  options.frames.jpeg_quality = absl::GetFlag(FLAGS_jpeg_quality);
  options.frames.num_frames = absl::GetFlag(FLAGS_frames);
  absl::StatusOr<v1::ImageEncoding> encoding = ParseWireName<v1::ImageEncoding>(
      absl::GetFlag(FLAGS_image_encoding), "--image_encoding");
  if (!encoding.ok()) return encoding.status();
  options.frames.encoding = *encoding;
  absl::StatusOr<v1::DiagnosticsLevel> diagnostics =
      ParseWireName<v1::DiagnosticsLevel>(absl::GetFlag(FLAGS_diagnostics),
                                          "--diagnostics");
  if (!diagnostics.ok()) return diagnostics.status();
  options.diagnostics = *diagnostics;
  client::RtcFlagValues rtc;
  rtc.mode = absl::GetFlag(FLAGS_rtc_mode);
  rtc.executed_steps = absl::GetFlag(FLAGS_rtc_executed_steps);
  rtc.delay_steps = absl::GetFlag(FLAGS_rtc_delay_steps);
  rtc.max_guidance_weight = absl::GetFlag(FLAGS_rtc_max_guidance_weight);
  absl::StatusOr<v1::RtcOptions> rtc_options = client::RtcOptionsFromFlags(rtc);
  if (!rtc_options.ok()) return rtc_options.status();
  options.rtc = *std::move(rtc_options);
  options.episode_steps = absl::GetFlag(FLAGS_episode_steps);
  options.progress_stream = absl::GetFlag(FLAGS_quiet) ? nullptr : stderr;
  return options;
}

void PrintSummary(const RunResult& r) {
  std::printf(
      "%s %s %s C=%d: %.1f req/s, ok %lld, failed %lld, latency p50 %.2f p90 "
      "%.2f p95 %.2f p99 %.2f max %.2f ms; server queue %.0f preprocess "
      "%.0f compute %.0f us, mean batch %.2f (per batch %.2f)\n",
      r.mode.c_str(), r.transport.c_str(), r.priority.c_str(), r.concurrency,
      r.throughput_rps, static_cast<long long>(r.requests_ok),
      static_cast<long long>(r.requests_failed), r.latency.p50_us / 1e3,
      r.latency.p90_us / 1e3, r.latency.p95_us / 1e3, r.latency.p99_us / 1e3,
      r.latency.max_us / 1e3, r.server.mean_queue_us,
      r.server.mean_preprocess_us, r.server.mean_compute_us,
      r.server.mean_batch_size, r.server.mean_batch_size_per_batch);
  if (r.requests_sent == 0) {
    std::printf(
        "  warning: nothing measured; a closed-loop cycle (C x service time) "
        "outlasts --warmup_s or --duration_s\n");
  }
  for (const auto& [code, count] : r.errors_by_code) {
    std::printf("  errors %s: %lld\n", code.c_str(),
                static_cast<long long>(count));
  }
  if (r.rtc_mode != "off") {
    std::printf("  rtc %s s=%lld d=%lld: applied to %lld of %lld ok\n",
                r.rtc_mode.c_str(),
                static_cast<long long>(r.rtc_executed_steps),
                static_cast<long long>(r.rtc_delay_steps),
                static_cast<long long>(r.rtc_applied),
                static_cast<long long>(r.requests_ok));
  }
  if (r.retries > 0) {
    std::printf("  retries: %lld\n", static_cast<long long>(r.retries));
  }
  if (r.has_schedule) {
    std::printf(
        "  schedule: target %.1f req/s, lag p50 %.2f p99 %.2f max %.2f ms, "
        "%lld late (> 1 ms), %lld unsent\n",
        r.target_rate_rps, r.schedule.lag_us.p50_us / 1e3,
        r.schedule.lag_us.p99_us / 1e3, r.schedule.lag_us.max_us / 1e3,
        static_cast<long long>(r.schedule.late_requests),
        static_cast<long long>(r.schedule.unsent));
  }
  std::fflush(stdout);
}

// Streams have no deadline, so a server that stops answering would hold a
// run forever; past every run's budget the process ends itself.
void StartWatchdog(double budget_s) {
  std::thread([budget_s] {
    absl::SleepFor(absl::Seconds(budget_s));
    std::fprintf(stderr, "gcvla_loadgen: still running after %.0f s, exiting\n",
                 budget_s);
    _exit(3);
  }).detach();
}

int Run() {
  absl::StatusOr<std::vector<int>> concurrencies = Concurrencies();
  absl::StatusOr<LoadGenerator::Options> options = GeneratorOptions();
  if (!concurrencies.ok() || !options.ok()) {
    std::fprintf(
        stderr, "gcvla_loadgen: %s\n",
        (!concurrencies.ok() ? concurrencies.status() : options.status())
            .ToString()
            .c_str());
    return 2;
  }
  absl::StatusOr<std::unique_ptr<LoadGenerator>> generator =
      LoadGenerator::Create(*options);
  if (!generator.ok()) {
    std::fprintf(stderr, "gcvla_loadgen: %s\n",
                 generator.status().ToString().c_str());
    return 1;
  }
  const double per_run_s = absl::GetFlag(FLAGS_warmup_s) +
                           absl::GetFlag(FLAGS_duration_s) +
                           absl::GetFlag(FLAGS_timeout_ms) / 1e3 + 30;
  if (absl::GetFlag(FLAGS_duration_s) > 0) {
    StartWatchdog(per_run_s * concurrencies->size() + 30);
  }
  std::vector<RunResult> results;
  for (int c : *concurrencies) {
    LoadGenerator::Load load;
    load.concurrency = c;
    load.rate_rps = absl::GetFlag(FLAGS_rate_rps);
    load.stream = absl::GetFlag(FLAGS_stream);
    load.duration_s = absl::GetFlag(FLAGS_duration_s);
    load.max_requests = absl::GetFlag(FLAGS_requests);
    load.warmup_s = absl::GetFlag(FLAGS_warmup_s);
    absl::StatusOr<RunResult> result = (*generator)->Run(load);
    if (!result.ok()) {
      std::fprintf(stderr, "gcvla_loadgen: %s\n",
                   result.status().ToString().c_str());
      return 2;
    }
    PrintSummary(*result);
    results.push_back(*std::move(result));
  }
  const std::string json_path = absl::GetFlag(FLAGS_json);
  if (!json_path.empty()) {
    std::ofstream out(json_path);
    out << (absl::GetFlag(FLAGS_sweep).empty()
                ? RunResultToJson(results.front())
                : RunResultsToJson(results))
               .dump(2)
        << "\n";
    if (!out) {
      std::fprintf(stderr, "gcvla_loadgen: cannot write %s\n",
                   json_path.c_str());
      return 1;
    }
  }
  return 0;
}

}  // namespace
}  // namespace gcvla::loadgen

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "gcvla_loadgen [--target HOST:PORT] [--concurrency C | --sweep 1,2,4 | "
      "--rate_rps R] [--stream] [--duration_s S] [--json FILE] [--priority "
      "high] [--model NAME[:VERSION]] [--rtc_mode guided --rtc_executed_steps "
      "S --rtc_delay_steps D]");
  absl::ParseCommandLine(argc, argv);
  return gcvla::loadgen::Run();
}
