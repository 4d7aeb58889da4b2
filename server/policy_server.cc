#include "server/policy_server.h"

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/health_check_service_interface.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "metrics/text_format.h"
#include "models/synthetic_observation.h"
#include "server/auth_tokens.h"
#include "server/episode_state_keys.h"
#include "server/server_credentials.h"

namespace gcvla {

namespace {

absl::Status ValidateConnectionLimits(const PolicyServer::Options& options) {
  const std::pair<const char*, int64_t> at_least_one[] = {
      {"max_message_bytes", options.max_message_bytes},
      {"max_concurrent_streams", options.max_concurrent_streams},
      {"max_connection_idle_ms", options.max_connection_idle_ms},
      {"max_concurrent_decodes", options.max_concurrent_decodes},
  };
  for (const auto& [name, value] : at_least_one) {
    if (value < 1) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " must be at least 1, got ", value));
    }
  }
  const std::pair<const char*, int64_t> not_negative[] = {
      {"max_connection_age_ms", options.max_connection_age_ms},
      {"max_connection_age_grace_ms", options.max_connection_age_grace_ms},
      {"stall_timeout_ms", options.stall_timeout_ms},
  };
  for (const auto& [name, value] : not_negative) {
    if (value < 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " must be >= 0, got ", value));
    }
  }
  return absl::OkStatus();
}

// Keepalive enforcement: a client may ping at most every 10 s; the third
// ping too early closes its connection. The server pings a connection idle
// for a minute and drops it when no answer comes within 20 s (a peer gone
// without a FIN).
constexpr int kMinClientPingIntervalMs = 10000;
constexpr int kMaxPingStrikes = 2;
constexpr int kKeepaliveTimeMs = 60000;
constexpr int kKeepaliveTimeoutMs = 20000;

// How long Drain() waits for calls to stop arriving before Shutdown.
constexpr absl::Duration kDrainQuietPeriod = absl::Milliseconds(100);

// gRPC channel arguments are ints.
int ClampToInt(int64_t value) {
  return static_cast<int>(
      std::min<int64_t>(value, std::numeric_limits<int>::max()));
}

// Reflection for this server only. Linking grpc++_reflection registers its
// plugin for every ServerBuilder in the process (a static initializer), so
// the plugin is removed here when off and added when on.
class ReflectionOption : public grpc::ServerBuilderOption {
 public:
  explicit ReflectionOption(bool enabled) : enabled_(enabled) {}
  void UpdateArguments(grpc::ChannelArguments*) override {}
  void UpdatePlugins(std::vector<std::unique_ptr<grpc::ServerBuilderPlugin>>*
                         plugins) override {
    auto reflection =
        std::make_unique<grpc::reflection::ProtoServerReflectionPlugin>();
    const std::string name = reflection->name();
    plugins->erase(
        std::remove_if(plugins->begin(), plugins->end(),
                       [&](const auto& p) { return p->name() == name; }),
        plugins->end());
    if (enabled_) plugins->push_back(std::move(reflection));
  }

 private:
  const bool enabled_;
};

}  // namespace

absl::StatusOr<std::unique_ptr<PolicyServer>> PolicyServer::Start(
    const Options& options, std::unique_ptr<PolicyModel> model) {
  if (absl::Status s = ValidateConnectionLimits(options); !s.ok()) return s;
  std::unique_ptr<PolicyServer> s(new PolicyServer());
  s->options_ = options;
  s->model_ = std::move(model);
  s->metrics_ = std::make_unique<ServerMetrics>(
      &s->registry_,
      ServerMetrics::Info{GCVLA_VERSION, s->model_->fingerprint(),
                          s->model_->config().name});
  EpisodeStateKeys state_keys;
  if (!options.state_key_file.empty()) {
    absl::StatusOr<EpisodeStateKeys> keys =
        EpisodeStateKeys::ReadFile(options.state_key_file);
    if (!keys.ok()) {
      return absl::Status(
          keys.status().code(),
          absl::StrCat("state_key_file ", keys.status().message()));
    }
    state_keys = *std::move(keys);
  }
  absl::StatusOr<RequestDecoder> decoder =
      RequestDecoder::Create(s->model_->config(), s->model_->fingerprint(),
                             options.limits, std::move(state_keys));
  if (!decoder.ok()) return decoder.status();
  s->decoder_ = std::make_unique<RequestDecoder>(*std::move(decoder));
  if (!(options.rollout_sigma >= 0) || !std::isfinite(options.rollout_sigma)) {
    return absl::InvalidArgumentError(
        absl::StrCat("--rollout_sigma must be finite and >= 0, got ",
                     options.rollout_sigma));
  }
  if (options.rollout_sigma > 0 && options.rollout_log_dir.empty()) {
    return absl::InvalidArgumentError(
        "--rollout_sigma > 0 samples latents for Stage-4 collection and "
        "needs --rollout_log_dir to record them");
  }
  if (!options.rollout_log_dir.empty()) {
    absl::StatusOr<std::unique_ptr<RolloutLog>> log =
        RolloutLog::Open({options.rollout_log_dir, s->model_->fingerprint()});
    if (!log.ok()) return log.status();
    s->rollout_log_ = *std::move(log);
  }
  ModelRunner::Options runner_options;
  runner_options.metrics = s->metrics_.get();
  runner_options.rollout_log = s->rollout_log_.get();
  s->runner_ = std::make_unique<ModelRunner>(s->model_.get(), runner_options);
  absl::StatusOr<std::unique_ptr<BatchScheduler<ActTask>>> scheduler =
      BatchScheduler<ActTask>::Create(options.batching, s->runner_.get());
  if (!scheduler.ok()) return scheduler.status();
  s->scheduler_ = *std::move(scheduler);
  PolicyService::Options service_options;
  service_options.access_log = options.access_log;
  service_options.max_concurrent_decodes = options.max_concurrent_decodes;
  service_options.rollout_log = s->rollout_log_.get();
  service_options.rollout_sigma = options.rollout_sigma;
  if (!options.auth_token_file.empty()) {
    absl::StatusOr<AuthTokens> tokens =
        AuthTokens::ReadFile(options.auth_token_file);
    if (!tokens.ok()) {
      return absl::Status(
          tokens.status().code(),
          absl::StrCat("auth_token_file ", tokens.status().message()));
    }
    service_options.auth_tokens =
        std::make_shared<const AuthTokens>(*std::move(tokens));
  }
  s->service_ = std::make_unique<PolicyService>(
      s->model_.get(), s->decoder_.get(), s->scheduler_.get(),
      s->metrics_.get(), service_options);
  if (absl::Status grpc = s->StartGrpc(); !grpc.ok()) return grpc;
  s->UpdateHealth();
  if (options.stall_timeout_ms > 0) {
    StallWatchdog::Options watchdog;
    watchdog.timeout = absl::Milliseconds(options.stall_timeout_ms);
    watchdog.poll_interval = std::clamp(
        watchdog.timeout / 4, absl::Milliseconds(1), absl::Milliseconds(250));
    PolicyServer* server = s.get();
    s->watchdog_ = std::make_unique<StallWatchdog>(
        watchdog,
        [server] { return server->scheduler_->oldest_in_flight_batch_start(); },
        [server](bool stalled, absl::Duration running) {
          server->OnStallChange(stalled, running);
        });
  }
  if (!options.metrics_address.empty()) {
    PolicyServer* server = s.get();
    absl::StatusOr<std::unique_ptr<metrics::MetricsHttpServer>> http =
        metrics::MetricsHttpServer::Start(
            options.metrics_address,
            {[server] { return server->MetricsText(); },
             [server] { return server->serving(); }});
    if (!http.ok()) return http.status();
    s->http_ = *std::move(http);
  }
  return s;
}

absl::Status PolicyServer::StartGrpc() {
  absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> credentials =
      MakeServerCredentials({options_.tls_cert_file, options_.tls_key_file,
                             options_.tls_client_ca_file});
  if (!credentials.ok()) return credentials.status();
  grpc::EnableDefaultHealthCheckService(true);
  grpc::ServerBuilder builder;
  builder.SetOption(
      std::make_unique<ReflectionOption>(options_.reflection_enabled()));
  builder.AddListeningPort(options_.listen_address, *credentials, &port_);
  // gRPC sets SO_REUSEPORT by default: a second server on a taken port would
  // start and silently share its calls. Refuse instead.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.SetMaxReceiveMessageSize(options_.max_message_bytes);
  builder.SetMaxSendMessageSize(options_.max_message_bytes);
  builder.AddChannelArgument(GRPC_ARG_MAX_CONCURRENT_STREAMS,
                             options_.max_concurrent_streams);
  builder.AddChannelArgument(GRPC_ARG_MAX_CONNECTION_IDLE_MS,
                             ClampToInt(options_.max_connection_idle_ms));
  if (options_.max_connection_age_ms > 0) {
    builder.AddChannelArgument(GRPC_ARG_MAX_CONNECTION_AGE_MS,
                               ClampToInt(options_.max_connection_age_ms));
    builder.AddChannelArgument(
        GRPC_ARG_MAX_CONNECTION_AGE_GRACE_MS,
        ClampToInt(options_.max_connection_age_grace_ms));
  }
  builder.AddChannelArgument(
      GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS,
      kMinClientPingIntervalMs);
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MAX_PING_STRIKES, kMaxPingStrikes);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS, kKeepaliveTimeMs);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS,
                             kKeepaliveTimeoutMs);
  builder.RegisterService(service_.get());
  server_ = builder.BuildAndStart();
  if (!server_ || port_ == 0) {
    return absl::UnavailableError(
        absl::StrCat("cannot listen on ", options_.listen_address));
  }
  return absl::OkStatus();
}

std::string PolicyServer::MetricsText() const {
  metrics_->queue_depth.Set(static_cast<double>(scheduler_->queue_depth()));
  return metrics::FormatText(registry_.Collect());
}

PolicyServer::~PolicyServer() {
  Drain(absl::ZeroDuration());
  http_.reset();  // its handlers read the parts below
}

void PolicyServer::UpdateHealth() {
  absl::MutexLock lock(&health_mu_);
  const bool serving = warmed_ && !drained_ && !stalled_;
  serving_ = serving;
  grpc::HealthCheckServiceInterface* health = server_->GetHealthCheckService();
  health->SetServingStatus(serving);  // every service, "" included
  health->SetServingStatus(v1::PolicyService::service_full_name(), serving);
}

void PolicyServer::OnStallChange(bool stalled, absl::Duration running) {
  stalled_ = stalled;
  metrics_->model_stalled.Set(stalled ? 1 : 0);
  if (stalled) {
    metrics_->model_stalls_total.Increment();
    std::fprintf(stderr,
                 "gcvla_server: model stalled: a batch has run for %s "
                 "(stall_timeout_ms %lld); NOT_SERVING until it returns\n",
                 absl::FormatDuration(running).c_str(),
                 static_cast<long long>(options_.stall_timeout_ms));
  } else {
    std::fprintf(stderr, "gcvla_server: model stall over after %s; %s\n",
                 absl::FormatDuration(running).c_str(),
                 drained_  ? "draining"
                 : warmed_ ? "SERVING"
                           : "warming up");
  }
  UpdateHealth();
}

bool PolicyServer::serving() const { return serving_; }

absl::Status PolicyServer::Warmup() {
  const ModelConfig& config = model_->config();
  std::vector<ActInput> batch;
  for (int i = 0; i < options_.batching.max_batch_size; ++i) {
    batch.push_back(SyntheticActInput(config, i));
  }
  for (int size : {1, options_.batching.max_batch_size}) {
    for (const absl::StatusOr<ActResult>& row :
         model_->Act(absl::MakeConstSpan(batch.data(), size))) {
      if (!row.ok()) return row.status();
    }
  }
  warmed_ = true;
  UpdateHealth();
  return absl::OkStatus();
}

void PolicyServer::Drain(absl::Duration grace) {
  if (drained_.exchange(true)) return;
  if (server_ == nullptr) return;  // Start() failed before listening
  UpdateHealth();
  service_->BeginDrain();
  // Stop() closes the open batches at once (queued requests run now rather
  // than wait out a fixed_delay max_queue_delay_us) and returns when they are
  // answered; Shutdown then waits for the calls still open (streams) until
  // the deadline, and cancels them.
  const absl::Time deadline = absl::Now() + grace;
  scheduler_->Stop();
  // Calls that reach the server once Shutdown has begun are cancelled by
  // the transport, and a client cannot tell such a call from one cut off
  // mid-run. Until no call has arrived for kDrainQuietPeriod (within the
  // grace) they are still answered here, UNAVAILABLE: never ran, retry
  // elsewhere.
  while (absl::Now() < deadline &&
         absl::Now() - service_->last_arrival() < kDrainQuietPeriod) {
    absl::SleepFor(absl::Milliseconds(5));
  }
  server_->Shutdown(absl::ToChronoTime(deadline));
}

void PolicyServer::Wait() { server_->Wait(); }

}  // namespace gcvla
