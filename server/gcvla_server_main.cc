// gcvla_server: serves GC-VLA packages over gRPC (gcvla.v1.PolicyService,
// grpc.health.v1, reflection): one package (--model_dir), a model
// repository of versioned packages it reloads (--model_repository), or with
// neither the embedded tiny model. SIGTERM/SIGINT: NOT_SERVING, stop accepting,
// finish in-flight calls within --grace_period_s, exit 0.
#include <semaphore.h>
#include <signal.h>

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <optional>
#include <thread>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "models/allocator_tuning.h"
#include "models/default_model.h"
#include "models/nn/fp32_matmul.h"
#include "models/precision.h"
#include "proto/enum_names.h"
#include "scheduler/batching_policy.h"
#include "server/policy_server.h"

ABSL_FLAG(std::string, model_dir, "",
          "model package directory; empty = the embedded tiny model");
// The model repository (docs/MODELS.md).
ABSL_FLAG(std::string, model_repository, "",
          "serve DIR/<name>/<version>/ packages (instead of --model_dir), "
          "several models at once, reloading versions as they appear");
ABSL_FLAG(std::string, default_model, "",
          "--model_repository: the model requests without a model name get; "
          "empty = the only model (with several, requests must name one)");
ABSL_FLAG(std::string, version_policy, "latest:1",
          "--model_repository: versions served of a model without a "
          "DIR/<name>/version_policy file: latest:N, all, specific:V[,V...]");
ABSL_FLAG(double, repository_poll_s, 5,
          "--model_repository: seconds between scans for new and removed "
          "versions; 0 = only at start and on ReloadModels");
ABSL_FLAG(double, retired_idle_s, 60,
          "a retired version (no longer selected) is unloaded after this "
          "long without a request for its episodes...");
ABSL_FLAG(double, retired_retention_s, 1800,
          "... or this long after it retired, whichever comes first");
ABSL_FLAG(int64_t, max_model_bytes, int64_t{2} << 30,
          "most bytes of F32 weights a package (--model_dir, each repository "
          "version) may need, 4 x the parameters its config.json implies, "
          "checked before its weights are read; loading holds about twice "
          "this at its peak");
ABSL_FLAG(std::string, listen, "127.0.0.1:50051", "gRPC listen address");
ABSL_FLAG(int, max_batch_size, 16, "most requests in one model batch");
ABSL_FLAG(gcvla::BatchingPolicy, batching, gcvla::BatchingPolicy::kEager,
          "when a batch closes: eager = an idle worker takes what is queued "
          "at once (up to --max_batch_size), requests arriving while every "
          "worker is busy form the next batch; fixed_delay = wait for "
          "--max_batch_size requests or --max_queue_delay_us");
ABSL_FLAG(int, contended_max_batch_size, 0,
          "while requests of more than one tenant are in the server (or "
          "finished within the last second), each batch holds one tenant's "
          "requests and at most this many: a light tenant then neither rides "
          "in nor waits long behind a flooding tenant's full batch, at the "
          "cost of smaller batches while tenants share the server; 0 = "
          "batches mix tenants up to --max_batch_size");
ABSL_FLAG(int64_t, max_queue_delay_us, 2000,
          "--batching=fixed_delay only: longest the oldest queued request "
          "waits for its batch to fill");
ABSL_FLAG(int, max_queue_size, 256,
          "most PRIORITY_NORMAL requests queued or being decoded, over every "
          "model; beyond: RESOURCE_EXHAUSTED, or the newest request of a "
          "tenant over its weight's share is pushed out");
ABSL_FLAG(int, high_priority_workers, 0,
          "of the --num_workers, how many run only PRIORITY_HIGH batches: a "
          "robot's request then neither waits behind nor rides in an "
          "evaluation's NORMAL batch, at the cost of the cores held back "
          "from NORMAL work; 0 = every worker takes HIGH first");
ABSL_FLAG(int, high_max_queue_size, 64,
          "most PRIORITY_HIGH requests queued or being decoded: room of "
          "their own, which NORMAL work never takes");
ABSL_FLAG(int64_t, high_queue_timeout_us, 0,
          "longest a PRIORITY_HIGH request waits in the queue before "
          "--high_timeout_action; 0 = until its own deadline");
ABSL_FLAG(gcvla::TimeoutAction, high_timeout_action,
          gcvla::TimeoutAction::kReject,
          "reject (DEADLINE_EXCEEDED) or keep (until its own deadline, "
          "behind the requests still within the timeout)");
ABSL_FLAG(int64_t, normal_queue_timeout_us, 0,
          "the same for PRIORITY_NORMAL requests");
ABSL_FLAG(gcvla::TimeoutAction, normal_timeout_action,
          gcvla::TimeoutAction::kReject,
          "the same for PRIORITY_NORMAL requests");
ABSL_FLAG(int, tenant_max_queue_size, 0,
          "most requests one tenant (token file tenant=, see "
          "--auth_token_file) may have queued; 0 = no bound of its own");
ABSL_FLAG(double, tenant_rate_per_s, 0,
          "requests per second one tenant may send on average (token "
          "bucket); 0 = no rate bound");
ABSL_FLAG(double, tenant_burst, 0,
          "requests one tenant may send at once at that rate; 0 = "
          "max(1, --tenant_rate_per_s)");
ABSL_FLAG(int, num_workers, 0,
          "model worker threads, shared by every model and version; 0 = one "
          "per core this process may use (CPU affinity and cgroup quota)");
ABSL_FLAG(int, intra_op_threads, 1,
          "libtorch intra-op threads per process (0: one per core); OpenBLAS "
          "always runs one (docs/BENCHMARKS.md)");
ABSL_FLAG(std::string, device, "cpu", "torch device: cpu, cuda, cuda:1, ...");
ABSL_FLAG(std::string, precision, "fp32",
          "fp32 or bf16: what the model's matmul weights are held and "
          "multiplied in (bf16: the VLM, reader and action expert Linears in "
          "bfloat16 with fp32 accumulation; LayerNorm, softmax, the flow "
          "state, the GCRF and EpisodeState stay fp32; docs/MODELS.md); a "
          "repository model's batching.json \"precision\" overrides it");
ABSL_FLAG(std::string, fp32_matmul, "auto",
          "auto, openblas or onednn: the kernel of fp32 Linears and "
          "attention (auto: oneDNN where it runs AVX-512, for Linears above "
          "2^15 multiply-adds, about 2x OpenBLAS there; else OpenBLAS and "
          "libtorch's softmax; docs/MODELS.md \"fp32 matmul kernel\"); bf16 "
          "models always run oneDNN's bf16 matmuls");
ABSL_FLAG(int, max_instruction_bytes, 1024, "longest instruction, bytes");
// Bounded work per request and per connection.
ABSL_FLAG(int, max_message_bytes, 4 << 20, "largest gRPC message, bytes");
ABSL_FLAG(double, max_abs_normalized_state, 1e4,
          "most |(state - state_mean) / state_std| accepted per entry");
ABSL_FLAG(int64_t, max_decoded_pixels_per_request, 0,
          "most pixels the JPEG/PNG images of one request may decode to, "
          "checked from their headers first; 0 = 3 x max(1920x1200, "
          "(8 image_size)^2)");
ABSL_FLAG(int, max_concurrent_decodes, 4,
          "most requests decoded at once; beyond: RESOURCE_EXHAUSTED "
          "before any decode");
ABSL_FLAG(int, max_concurrent_streams, 64, "most calls per HTTP/2 connection");
ABSL_FLAG(int64_t, max_connection_idle_s, 300,
          "close connections without calls for this long");
ABSL_FLAG(int64_t, max_connection_age_s, 3600,
          "close connections this old (after a 300 s grace for their "
          "calls), so clients rebalance across replicas; 0 = never");
ABSL_FLAG(double, stream_idle_timeout_s, 60,
          "close a StreamActions stream that waits this long for its "
          "client's next message, DEADLINE_EXCEEDED stream idle timeout; "
          "0 = never");
ABSL_FLAG(int64_t, grpc_memory_quota_mib, 256,
          "most memory gRPC's transport holds for all connections "
          "(buffers, messages not yet parsed); beyond it gRPC resets "
          "streams and closes connections, which clients retry");
ABSL_FLAG(std::string, metrics_address, "127.0.0.1:9464",
          "HTTP side port for /metrics, /healthz, /readyz; empty = none");
ABSL_FLAG(bool, access_log, false,
          "log one stderr line per answered request (errors always are)");
ABSL_FLAG(bool, keep_freed_memory, true,
          "keep freed tensor memory in the heap for reuse (glibc mallopt); "
          "much faster batches, at the cost of a higher resident size");
ABSL_FLAG(double, grace_period_s, 10.0,
          "on SIGTERM, how long in-flight calls may take to finish");
ABSL_FLAG(int64_t, stall_timeout_ms, 30000,
          "a model batch running longer than this reports NOT_SERVING "
          "(health, /readyz) until it returns; 0 = no watchdog");
// Transport security and bearer tokens (docs/SECURITY.md).
ABSL_FLAG(std::string, tls_cert_file, "",
          "PEM server certificate chain; with --tls_key_file serves TLS; "
          "empty = plaintext");
ABSL_FLAG(std::string, tls_key_file, "",
          "PEM private key of --tls_cert_file (unencrypted; chmod 600)");
ABSL_FLAG(std::string, tls_client_ca_file, "",
          "PEM CA bundle; set = mTLS: every client must present a "
          "certificate this CA signed (needs --tls_cert_file)");
ABSL_FLAG(std::string, auth_token_file, "",
          "bearer tokens, one `<token> <role>[,<role>...] [tenant=NAME] "
          "[weight=W]` per line, roles client, priority, admin, '#' "
          "comments; a token without tenant= is its own tenant (named by "
          "the first 8 hex digits of its sha256), weight (0, 1000] defaults "
          "to 1, a tenant's lines give it one weight; set = every "
          "gcvla.v1.PolicyService call needs `authorization: Bearer <token>` "
          "with the client role, PRIORITY_HIGH also the priority role; "
          "health stays open");
ABSL_FLAG(std::optional<bool>, reflection, std::nullopt,
          "--reflection=true|false: serve gRPC server reflection (not behind "
          "tokens); unset = on, but off when --auth_token_file is given");
// Stage 4 (models/python/README.md).
ABSL_FLAG(std::string, rollout_log_dir, "",
          "write one JSON-lines record per computed request (GCRF context, "
          "mu, latent, b_t, router p, Q values, tenant, episode id and "
          "step) and per ReportOutcome call to shards in this directory "
          "(made if missing); empty = no log, ReportOutcome is "
          "FAILED_PRECONDITION");
ABSL_FLAG(int64_t, rollout_log_max_bytes, int64_t{1} << 30,
          "every shard of --rollout_log_dir together, in bytes (all writers "
          "sharing the directory): when a shard begins, the oldest are "
          "removed to keep under it; a record that cannot fit is dropped "
          "(gcvla_rollout_records_dropped_total)");
ABSL_FLAG(int64_t, rollout_log_shard_bytes, int64_t{64} << 20,
          "a rollout-log shard ends before it would pass this many bytes "
          "(>= 4096, <= --rollout_log_max_bytes)");
ABSL_FLAG(int64_t, rollout_log_max_queued_records, 8192,
          "rollout records waiting for the log's writer thread at most; "
          "beyond, they are dropped (counted), so a slow disk never holds up "
          "a batch; a ReportOutcome that finds it full is RESOURCE_EXHAUSTED");
ABSL_FLAG(double, report_outcomes_per_second_per_tenant, 50,
          "ReportOutcome calls a second each tenant may make (a burst of one "
          "second's worth); beyond, RESOURCE_EXHAUSTED");
ABSL_FLAG(double, rollout_sigma, 0,
          "> 0 (with --rollout_log_dir): Stage-4 collection, every request "
          "samples its residual latent z = mu + sigma * eps (eps from the "
          "request's seed) instead of the value-guided selection");
// Episode states (docs/SECURITY.md).
ABSL_FLAG(std::string, state_key_file, "",
          "HMAC-SHA256 keys for EpisodeStates, one hex key (>= 32 bytes, "
          "`openssl rand -hex 32`) per line, '#' comments, not readable by "
          "every user; the first signs, all verify, so keys rotate without "
          "ending episodes; replicas sharing it continue each other's "
          "episodes. Empty = states are integrity-checked only");

ABSL_FLAG(std::string, openpi_listen, "",
          "host:port of openpi's websocket policy protocol (openpi_client's "
          "WebsocketClientPolicy; server/openpi/), e.g. 127.0.0.1:8000; port 0 "
          "picks a free one. Empty = off. TLS (wss), --auth_token_file "
          "(Authorization: Api-Key <token>) and --stream_idle_timeout_s apply "
          "to it too");
ABSL_FLAG(std::string, openpi_mapping, "",
          "with --openpi_listen: the JSON file that maps observation keys to "
          "cameras, state and prompt, and says which action dims are returned "
          "(deploy/openpi/libero.json, deploy/openpi/aloha.json)");
ABSL_FLAG(int64_t, openpi_max_message_bytes, int64_t{16} << 20,
          "largest openpi websocket message, bytes; a larger one closes the "
          "connection (1009)");
ABSL_FLAG(int, openpi_max_connections, 256,
          "most open openpi connections; more are refused 503");
ABSL_FLAG(int64_t, openpi_request_timeout_ms, 30000,
          "each openpi observation's deadline, ms (openpi clients send none)");
ABSL_FLAG(int, openpi_threads, 2,
          "threads of the openpi front door (websocket framing, msgpack, "
          "mapping)");

namespace gcvla {
namespace {

TorchPolicyModel::Options TorchOptions() {
  TorchPolicyModel::Options options;
  options.device = absl::GetFlag(FLAGS_device);
  options.intra_op_threads = absl::GetFlag(FLAGS_intra_op_threads);
  // Run() refused a bad --precision before any load.
  options.precision =
      ParsePrecision(absl::GetFlag(FLAGS_precision)).value_or(Precision::kFp32);
  // A repository version's files must lie in the repository; a
  // --model_dir's in its directory (the default).
  options.package.root = absl::GetFlag(FLAGS_model_repository);
  options.package.max_model_bytes = static_cast<uint64_t>(
      std::max<int64_t>(0, absl::GetFlag(FLAGS_max_model_bytes)));
  return options;
}
// The one place that picks the PolicyModel implementation the server gets:
// a package directory (--model_dir, each version of --model_repository), in
// `precision` (a repository model's batching.json) or else --precision.
absl::StatusOr<std::unique_ptr<PolicyModel>> LoadPackage(
    const std::string& dir, std::optional<Precision> precision) {
  TorchPolicyModel::Options options = TorchOptions();
  options.precision = precision.value_or(options.precision);
  absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
      TorchPolicyModel::Load(dir, options);
  if (!model.ok()) return model.status();
  return std::unique_ptr<PolicyModel>(*std::move(model));
}
// --model_dir, or the embedded default without it.
absl::StatusOr<std::unique_ptr<PolicyModel>> LoadModel() {
  const std::string dir = absl::GetFlag(FLAGS_model_dir);
  if (!dir.empty()) return LoadPackage(dir, std::nullopt);
  absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
      LoadDefaultModel(TorchOptions());
  if (!model.ok()) return model.status();
  return std::unique_ptr<PolicyModel>(*std::move(model));
}
// Flag seconds as a duration; NaN and negative ones stay negative for
// PolicyServer::Start to refuse.
absl::Duration Seconds(double seconds) {
  if (!(seconds >= 0)) return absl::Seconds(-1);
  return absl::Seconds(std::min(seconds, 1e9));
}
// Flag seconds as milliseconds, saturated so that no value overflows
// (negative ones stay negative for PolicyServer::Start to refuse).
int64_t SecondsToMs(int64_t seconds) {
  constexpr int64_t kMaxSeconds = int64_t{1} << 40;
  return std::clamp<int64_t>(seconds, -1, kMaxSeconds) * 1000;
}

// Each flag sets one field of one group of PolicyServer::Options.
PolicyServer::Options ServerOptions() {
  PolicyServer::Options o;
  TransportOptions& transport = o.transport;
  transport.listen_address = absl::GetFlag(FLAGS_listen);
  transport.max_message_bytes = absl::GetFlag(FLAGS_max_message_bytes);
  transport.max_concurrent_streams =
      absl::GetFlag(FLAGS_max_concurrent_streams);
  transport.max_connection_idle_ms =
      SecondsToMs(absl::GetFlag(FLAGS_max_connection_idle_s));
  transport.max_connection_age_ms =
      SecondsToMs(absl::GetFlag(FLAGS_max_connection_age_s));
  transport.memory_quota_bytes =
      std::clamp<int64_t>(absl::GetFlag(FLAGS_grpc_memory_quota_mib), -1,
                          int64_t{1} << 30) *
      (int64_t{1} << 20);

  SecurityOptions& security = o.security;
  security.tls.tls_cert_file = absl::GetFlag(FLAGS_tls_cert_file);
  security.tls.tls_key_file = absl::GetFlag(FLAGS_tls_key_file);
  security.tls.tls_client_ca_file = absl::GetFlag(FLAGS_tls_client_ca_file);
  security.auth_token_file = absl::GetFlag(FLAGS_auth_token_file);
  security.state_key_file = absl::GetFlag(FLAGS_state_key_file);
  security.reflection = absl::GetFlag(FLAGS_reflection);

  ModelManager::RepositoryOptions& repository = o.repository;
  repository.directory = absl::GetFlag(FLAGS_model_repository);
  repository.default_model = absl::GetFlag(FLAGS_default_model);
  repository.poll_interval = Seconds(absl::GetFlag(FLAGS_repository_poll_s));
  repository.retired_idle = Seconds(absl::GetFlag(FLAGS_retired_idle_s));
  repository.retired_retention =
      Seconds(absl::GetFlag(FLAGS_retired_retention_s));

  ActScheduler::QueueOptions& batching = o.batching;
  batching.policy = absl::GetFlag(FLAGS_batching);
  batching.max_batch_size = absl::GetFlag(FLAGS_max_batch_size);
  batching.contended_max_batch_size =
      absl::GetFlag(FLAGS_contended_max_batch_size);
  batching.max_queue_delay_us = absl::GetFlag(FLAGS_max_queue_delay_us);

  ActScheduler::Options& scheduling = o.scheduling;
  scheduling.num_workers = absl::GetFlag(FLAGS_num_workers);
  scheduling.high_priority_workers = absl::GetFlag(FLAGS_high_priority_workers);
  ActScheduler::LevelOptions& high =
      scheduling.levels[static_cast<int>(Priority::kHigh)];
  high.max_queued = absl::GetFlag(FLAGS_high_max_queue_size);
  high.queue_timeout_us = absl::GetFlag(FLAGS_high_queue_timeout_us);
  high.timeout_action = absl::GetFlag(FLAGS_high_timeout_action);
  ActScheduler::LevelOptions& normal =
      scheduling.levels[static_cast<int>(Priority::kNormal)];
  normal.max_queued = absl::GetFlag(FLAGS_max_queue_size);
  normal.queue_timeout_us = absl::GetFlag(FLAGS_normal_queue_timeout_us);
  normal.timeout_action = absl::GetFlag(FLAGS_normal_timeout_action);
  for (ActScheduler::LevelOptions& level : scheduling.levels) {
    level.max_reserved = absl::GetFlag(FLAGS_max_concurrent_decodes);
  }
  ActScheduler::TenantOptions& tenant = scheduling.default_tenant;
  tenant.max_queued = absl::GetFlag(FLAGS_tenant_max_queue_size);
  tenant.rate_per_second = absl::GetFlag(FLAGS_tenant_rate_per_s);
  tenant.burst = absl::GetFlag(FLAGS_tenant_burst);

  RequestLimits& limits = o.limits;
  limits.max_instruction_bytes = absl::GetFlag(FLAGS_max_instruction_bytes);
  limits.max_abs_normalized_state =
      absl::GetFlag(FLAGS_max_abs_normalized_state);
  limits.max_decoded_pixels_per_request =
      absl::GetFlag(FLAGS_max_decoded_pixels_per_request);

  o.service.access_log = absl::GetFlag(FLAGS_access_log);

  o.service.outcomes.per_tenant_per_second =
      absl::GetFlag(FLAGS_report_outcomes_per_second_per_tenant);
  o.service.stream_idle_timeout_ms = absl::ToInt64Milliseconds(
      Seconds(absl::GetFlag(FLAGS_stream_idle_timeout_s)));

  o.rollout.directory = absl::GetFlag(FLAGS_rollout_log_dir);
  o.rollout.directory_max_bytes = absl::GetFlag(FLAGS_rollout_log_max_bytes);
  o.rollout.shard_max_bytes = absl::GetFlag(FLAGS_rollout_log_shard_bytes);
  o.rollout.max_queued_records =
      absl::GetFlag(FLAGS_rollout_log_max_queued_records);
  o.rollout.latent_sigma =
      static_cast<float>(absl::GetFlag(FLAGS_rollout_sigma));

  o.health.metrics_address = absl::GetFlag(FLAGS_metrics_address);
  o.health.stall_timeout_ms = absl::GetFlag(FLAGS_stall_timeout_ms);

  openpi::OpenpiFrontDoor::Options& openpi = o.openpi;
  openpi.listen_address = absl::GetFlag(FLAGS_openpi_listen);
  openpi.mapping_file = absl::GetFlag(FLAGS_openpi_mapping);
  openpi.max_message_bytes = absl::GetFlag(FLAGS_openpi_max_message_bytes);
  openpi.max_connections = absl::GetFlag(FLAGS_openpi_max_connections);
  openpi.request_timeout_ms = absl::GetFlag(FLAGS_openpi_request_timeout_ms);
  openpi.threads = absl::GetFlag(FLAGS_openpi_threads);
  return o;
}

void LogSecurity(const SecurityOptions& o) {
  const bool tls = !o.tls.tls_cert_file.empty();
  const bool tokens = !o.auth_token_file.empty();
  std::fprintf(
      stderr, "gcvla_server: transport %s; bearer tokens %s; reflection %s\n",
      !tls                               ? "plaintext"
      : o.tls.tls_client_ca_file.empty() ? "TLS"
                                         : "mTLS (client certificates "
                                           "required)",
      tokens ? "required" : "off", o.reflection_enabled() ? "on" : "off");
  if (tokens && !tls) {
    std::fprintf(stderr,
                 "gcvla_server: WARNING: --auth_token_file without "
                 "--tls_cert_file: tokens cross the network in clear text; "
                 "anyone on the path can read and replay them\n");
  }
}

void LogStartup(const PolicyServer& server, const PolicyServer::Options& o) {
  const std::string dir = absl::GetFlag(FLAGS_model_dir);
  const std::string source = !o.repository.directory.empty()
                                 ? "repository " + o.repository.directory
                             : dir.empty() ? "embedded default"
                                           : dir;
  const v1::ListModelsResponse models = server.models().List();
  for (const v1::ModelStatus& model : models.models()) {
    for (const v1::ModelVersionStatus& v : model.versions()) {
      std::fprintf(
          stderr,
          "gcvla_server: model %s%s version %lld (%s) %s, fingerprint "
          "%s%s%s%s%s\n",
          model.name().c_str(), model.default_model() ? " (default)" : "",
          static_cast<long long>(v.version()), source.c_str(),
          WireName(v.state()).c_str(), v.fingerprint().c_str(),
          v.precision().empty() ? "" : ", precision ", v.precision().c_str(),
          v.reason().empty() ? "" : ": ", v.reason().c_str());
    }
  }
  std::fprintf(stderr,
               "gcvla_server: device %s, precision %s\n"
               "gcvla_server: batching policy=%s max_batch_size=%d "
               "contended_max_batch_size=%d max_queue_delay_us=%lld%s; "
               "queues HIGH %d, NORMAL %d; num_workers=%d (shared)\n"
               "gcvla_server: listening on %s (port %d)\n",
               absl::GetFlag(FLAGS_device).c_str(),
               absl::GetFlag(FLAGS_precision).c_str(),
               std::string(BatchingPolicyName(o.batching.policy)).c_str(),
               o.batching.max_batch_size, o.batching.contended_max_batch_size,
               static_cast<long long>(o.batching.max_queue_delay_us),
               o.batching.policy == BatchingPolicy::kEager ? " (unused)" : "",
               o.scheduling.levels[0].max_queued,
               o.scheduling.levels[1].max_queued, server.num_workers(),
               o.transport.listen_address.c_str(), server.port());
  if (o.health.metrics_address.empty()) {
    std::fprintf(stderr, "gcvla_server: metrics off, access log %s\n",
                 o.service.access_log ? "on" : "off");
  } else {
    std::fprintf(stderr,
                 "gcvla_server: metrics on http://%s/metrics (port %d), "
                 "/healthz, /readyz; access log %s\n",
                 o.health.metrics_address.c_str(), server.metrics_port(),
                 o.service.access_log ? "on" : "off");
  }
  if (!o.openpi.listen_address.empty()) {
    std::fprintf(stderr,
                 "gcvla_server: openpi websocket listening on %s (port %d)\n",
                 o.openpi.listen_address.c_str(), server.openpi_port());
  }
  std::fprintf(stderr, "gcvla_server: %s\n",
               server.episode_state_description().c_str());
}

// Libraries start threads before main (OpenBLAS's pool), so blocking the
// signals cannot cover every thread; a handler that posts a semaphore can.
sem_t stop_requested;
volatile sig_atomic_t stop_signal = 0;

void OnStopSignal(int signal_number) {
  stop_signal = signal_number;
  sem_post(&stop_requested);  // async-signal-safe
}

// A stop signal during start-up (model load, warm-up) ends the process
// cleanly at the next stage boundary, before it ever reports SERVING.
bool StopRequestedDuring(const char* stage) {
  if (stop_signal == 0) return false;
  std::fprintf(stderr, "gcvla_server: signal %d during %s; exiting\n",
               int(stop_signal), stage);
  return true;
}

// What a drained server says last: every request the scheduler accepted was
// run (and answered with its row) or rejected with an error, none dropped.
void LogFinalCounts(const PolicyServer& server) {
  const ActScheduler::Stats s = server.scheduler_stats();
  const int64_t rejected =
      s.rejected_expired + s.rejected_cancelled + s.pushed_out;
  std::fprintf(stderr,
               "gcvla_server: stopped: %lld requests accepted, %lld run, "
               "%lld rejected in the queue, %lld unaccounted\n",
               static_cast<long long>(s.accepted),
               static_cast<long long>(s.tasks_run),
               static_cast<long long>(rejected),
               static_cast<long long>(s.accepted - s.tasks_run - rejected));
}

int Run() {
  sem_init(&stop_requested, /*pshared=*/0, /*value=*/0);
  struct sigaction action = {};
  action.sa_handler = OnStopSignal;
  sigemptyset(&action.sa_mask);
  sigaction(SIGTERM, &action, nullptr);
  sigaction(SIGINT, &action, nullptr);

  if (absl::StatusOr<Precision> precision =
          ParsePrecision(absl::GetFlag(FLAGS_precision));
      !precision.ok()) {
    std::fprintf(stderr, "gcvla_server: --precision: %s\n",
                 std::string(precision.status().message()).c_str());
    return 1;
  }
  absl::StatusOr<Fp32Matmul> fp32_matmul =
      ParseFp32Matmul(absl::GetFlag(FLAGS_fp32_matmul));
  if (!fp32_matmul.ok()) {
    std::fprintf(stderr, "gcvla_server: --fp32_matmul: %s\n",
                 std::string(fp32_matmul.status().message()).c_str());
    return 1;
  }
  SetFp32Matmul(*fp32_matmul);
  std::fprintf(stderr, "gcvla_server: fp32 matmul kernel %s\n",
               DescribeFp32Matmul().c_str());
  PolicyServer::Options options = ServerOptions();
  absl::StatusOr<VersionPolicy> policy = VersionPolicy::Parse(
      absl::GetFlag(FLAGS_version_policy), "--version_policy");
  if (!policy.ok()) {
    std::fprintf(stderr, "gcvla_server: %s\n",
                 policy.status().ToString().c_str());
    return 1;
  }
  options.repository.default_policy = *std::move(policy);
  absl::StatusOr<std::unique_ptr<PolicyServer>> server;
  if (!options.repository.directory.empty()) {
    if (!absl::GetFlag(FLAGS_model_dir).empty()) {
      std::fprintf(stderr,
                   "gcvla_server: --model_dir and --model_repository are "
                   "exclusive: a single package is a repository of one "
                   "model (DIR/<name>/1/)\n");
      return 1;
    }
    std::fprintf(stderr, "gcvla_server: loading model repository %s\n",
                 options.repository.directory.c_str());
    server = PolicyServer::Start(options, LoadPackage);
  } else {
    std::fprintf(stderr, "gcvla_server: loading model %s\n",
                 absl::GetFlag(FLAGS_model_dir).empty()
                     ? "(embedded default)"
                     : absl::GetFlag(FLAGS_model_dir).c_str());
    absl::StatusOr<std::unique_ptr<PolicyModel>> model = LoadModel();
    if (!model.ok()) {
      std::fprintf(stderr, "gcvla_server: %s\n",
                   model.status().ToString().c_str());
      return 1;
    }
    if (StopRequestedDuring("model load")) return 0;
    server = PolicyServer::Start(options, *std::move(model));
  }
  if (!server.ok()) {
    std::fprintf(stderr, "gcvla_server: %s\n",
                 server.status().ToString().c_str());
    return 1;
  }
  LogStartup(**server, options);
  LogSecurity(options.security);
  std::fprintf(stderr, "gcvla_server: warming up\n");
  if (StopRequestedDuring("start-up")) return 0;
  if (absl::Status s = (*server)->Warmup(); !s.ok()) {
    std::fprintf(stderr, "gcvla_server: warm-up failed: %s\n",
                 s.ToString().c_str());
    return 1;
  }
  if (StopRequestedDuring("warm-up")) return 0;
  std::fprintf(stderr, "gcvla_server: warm-up done, SERVING\n");

  std::thread stopper([&] {
    while (sem_wait(&stop_requested) != 0) {
    }  // EINTR: wait again
    std::fprintf(stderr, "gcvla_server: signal %d, draining (grace %.1f s)\n",
                 int(stop_signal), absl::GetFlag(FLAGS_grace_period_s));
    (*server)->Drain(absl::Seconds(absl::GetFlag(FLAGS_grace_period_s)));
  });
  (*server)->Wait();
  stopper.join();
  LogFinalCounts(**server);
  return 0;
}

}  // namespace
}  // namespace gcvla

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "gcvla_server [--model_dir DIR] [--listen ADDR] ...");
  absl::ParseCommandLine(argc, argv);
  if (absl::GetFlag(FLAGS_keep_freed_memory) &&
      !gcvla::KeepFreedMemoryForReuse()) {
    std::fprintf(stderr, "gcvla_server: glibc refused the malloc tuning\n");
  }
  return gcvla::Run();
}
