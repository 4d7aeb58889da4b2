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
  if (model == nullptr) {
    return absl::InvalidArgumentError("PolicyServer::Start needs a model");
  }
  Options fixed = options;
  fixed.model_repository.clear();
  const std::string fingerprint = model->fingerprint();
  return StartWith(fixed, nullptr, fingerprint, [&model](ModelManager& models) {
    return models.AddFixed(std::move(model));
  });
}

absl::StatusOr<std::unique_ptr<PolicyServer>> PolicyServer::Start(
    const Options& options, ModelManager::Loader loader) {
  if (options.model_repository.empty()) {
    return absl::InvalidArgumentError(
        "model_repository: a directory is needed to serve a repository");
  }
  if (!options.rollout_log_dir.empty()) {
    return absl::InvalidArgumentError(
        "--rollout_log_dir records Stage-4 rollouts of one frozen policy: "
        "serve it with --model_dir, not --model_repository");
  }
  return StartWith(options, std::move(loader), "", [](ModelManager& models) {
    return models.Reload(/*warm=*/false, /*retry_failed=*/false);
  });
}

absl::StatusOr<std::unique_ptr<PolicyServer>> PolicyServer::StartWith(
    const Options& options, ModelManager::Loader loader,
    const std::string& rollout_fingerprint,
    const std::function<absl::Status(ModelManager&)>& add_models) {
  if (absl::Status s = ValidateConnectionLimits(options); !s.ok()) return s;
  if (options.repository_poll_interval < absl::ZeroDuration() ||
      options.retired_idle < absl::ZeroDuration() ||
      options.retired_retention < absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        "repository_poll_interval, retired_idle and retired_retention must "
        "be >= 0");
  }
  std::unique_ptr<PolicyServer> s(new PolicyServer());
  s->options_ = options;
  s->metrics_ = std::make_unique<ServerMetrics>(&s->registry_, GCVLA_VERSION);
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
  s->state_description_ = EpisodeStateCodec("", 0, state_keys).Description();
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
        RolloutLog::Open({options.rollout_log_dir, rollout_fingerprint});
    if (!log.ok()) return log.status();
    s->rollout_log_ = *std::move(log);
  }
  ModelManager::Options manager;
  manager.repository = options.model_repository;
  manager.default_policy = options.version_policy;
  manager.default_model = options.default_model;
  manager.retired_idle = options.retired_idle;
  manager.retired_retention = options.retired_retention;
  manager.version.batching = options.batching;
  manager.version.limits = options.limits;
  manager.version.state_keys = std::move(state_keys);
  manager.version.runner.metrics = s->metrics_.get();
  manager.version.runner.rollout_log = s->rollout_log_.get();
  manager.metrics = s->metrics_.get();
  s->models_ = std::make_unique<ModelManager>(manager, std::move(loader));
  if (absl::Status added = add_models(*s->models_); !added.ok()) {
    return added;
  }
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
      s->models_.get(), s->metrics_.get(), options.batching.max_queue_size,
      service_options);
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
        [server] { return server->models_->oldest_in_flight_batch_start(); },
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
  models_->PublishMetrics();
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
  if (absl::Status warmed = models_->Warmup(); !warmed.ok()) return warmed;
  if (models_->has_repository()) {
    models_->StartMaintenance(options_.repository_poll_interval);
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
  models_->Stop();
  // Calls that reach the server once Shutdown has begun are cancelled by
  // gRPC before any handler sees them (CANCELLED "CANCELLED",
  // grpc/grpc#41785; the clients retry those too). Until no call has
  // arrived for kDrainQuietPeriod (within the grace) they are still
  // answered here, UNAVAILABLE: never ran, retry elsewhere. Behind nginx,
  // which keeps sending until the replica is gone, that takes the whole
  // grace, and the calls in flight as it ends meet the cancel.
  while (absl::Now() < deadline &&
         absl::Now() - service_->last_arrival() < kDrainQuietPeriod) {
    absl::SleepFor(absl::Milliseconds(5));
  }
  server_->Shutdown(absl::ToChronoTime(deadline));
}

void PolicyServer::Wait() { server_->Wait(); }

}  // namespace gcvla
