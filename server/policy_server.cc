#include "server/policy_server.h"

#include <grpcpp/health_check_service_interface.h>

#include <algorithm>
#include <cstdio>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "metrics/text_format.h"
#include "scheduler/usable_cores.h"

namespace gcvla {

namespace {

// The scheduler's options as the server runs it: num_workers 0 takes the
// cores this process may use; each tenant of the token file gets the
// tenants' bounds with its own weight.
ActScheduler::Options SchedulingOptions(const ActScheduler::Options& flags,
                                        const ServerSecurity& security) {
  ActScheduler::Options options = flags;
  if (options.num_workers == 0) options.num_workers = UsableCores();
  if (security.auth_tokens != nullptr) {
    for (const AuthTokens::Tenant& tenant : security.auth_tokens->tenants()) {
      ActScheduler::TenantOptions& t = options.tenants[tenant.name];
      t = options.default_tenant;
      t.weight = tenant.weight;
    }
  }
  return options;
}

// How long Drain() waits for calls to stop arriving before Shutdown.
constexpr absl::Duration kDrainQuietPeriod = absl::Milliseconds(100);

}  // namespace

absl::StatusOr<std::unique_ptr<PolicyServer>> PolicyServer::Start(
    const Options& options, std::unique_ptr<PolicyModel> model) {
  if (model == nullptr) {
    return absl::InvalidArgumentError("PolicyServer::Start needs a model");
  }
  Options fixed = options;
  fixed.repository.directory.clear();
  const std::string fingerprint = model->fingerprint();
  return StartWith(fixed, nullptr, fingerprint, [&model](ModelManager& models) {
    return models.AddFixed(std::move(model));
  });
}

absl::StatusOr<std::unique_ptr<PolicyServer>> PolicyServer::Start(
    const Options& options, ModelManager::Loader loader) {
  if (options.repository.directory.empty()) {
    return absl::InvalidArgumentError(
        "model_repository: a directory is needed to serve a repository");
  }
  if (!options.rollout.directory.empty()) {
    return absl::InvalidArgumentError(
        "--rollout_log_dir records Stage-4 rollouts of one frozen policy: "
        "serve it with --model_dir, not --model_repository");
  }
  return StartWith(options, std::move(loader), "", [](ModelManager& models) {
    return models.Reload(/*warm=*/false, /*retry_failed=*/false);
  });
}

absl::Status PolicyServer::Validate(const Options& options) {
  for (const absl::Status& s :
       {options.transport.Validate(), options.repository.Validate(),
        options.rollout.Validate()}) {
    if (!s.ok()) return s;
  }
  if (options.health.stall_timeout_ms < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("stall_timeout_ms must be >= 0, got ",
                     options.health.stall_timeout_ms));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<PolicyServer>> PolicyServer::StartWith(
    const Options& options, ModelManager::Loader loader,
    const std::string& rollout_fingerprint,
    const std::function<absl::Status(ModelManager&)>& add_models) {
  if (absl::Status valid = Validate(options); !valid.ok()) return valid;
  absl::StatusOr<ServerSecurity> security =
      ServerSecurity::Load(options.security);
  if (!security.ok()) return security.status();
  std::unique_ptr<PolicyServer> s(new PolicyServer());
  s->options_ = options;
  s->metrics_ = std::make_unique<ServerMetrics>(&s->registry_, GCVLA_VERSION);
  s->state_description_ =
      EpisodeStateCodec("", 0, security->state_keys).Description();
  if (!options.rollout.directory.empty()) {
    RolloutLog::Options rollout = options.rollout;
    rollout.fingerprint = rollout_fingerprint;
    absl::StatusOr<std::unique_ptr<RolloutLog>> log =
        RolloutLog::Open(rollout, s->metrics_->RolloutCounters());
    if (!log.ok()) return log.status();
    s->rollout_log_ = *std::move(log);
  }
  absl::StatusOr<std::unique_ptr<ActScheduler>> scheduler =
      ActScheduler::Create(SchedulingOptions(options.scheduling, *security));
  if (!scheduler.ok()) return scheduler.status();
  s->scheduler_ = *std::move(scheduler);
  ModelManager::Options manager;
  manager.repository = options.repository;
  manager.version.queue = options.batching;
  manager.version.scheduler = s->scheduler_.get();
  manager.version.limits = options.limits;
  manager.version.state_keys = security->state_keys;
  manager.version.runner.rollout_log = s->rollout_log_.get();
  manager.metrics = s->metrics_.get();
  s->models_ = std::make_unique<ModelManager>(manager, std::move(loader));
  if (absl::Status added = add_models(*s->models_); !added.ok()) {
    return added;
  }
  PolicyService::Parts parts;
  parts.models = s->models_.get();
  parts.metrics = s->metrics_.get();
  parts.auth_tokens = security->auth_tokens;
  parts.rollout_log = s->rollout_log_.get();
  s->service_ = std::make_unique<PolicyService>(options.service, parts);
  if (security->transport_authenticator != nullptr) {
    security->transport_authenticator->SetRefusalObserver(
        [service = s->service_.get()](Rpc rpc, const absl::Status& refused) {
          service->RecordTransportRefusal(rpc, refused);
        });
  }
  if (absl::Status grpc = s->StartGrpc(*security); !grpc.ok()) return grpc;
  if (absl::Status openpi = s->StartOpenpi(*security); !openpi.ok()) {
    return openpi;
  }
  s->UpdateHealth();
  if (absl::Status health = s->StartHealthReporting(); !health.ok()) {
    return health;
  }
  return s;
}

absl::Status PolicyServer::StartHealthReporting() {
  const HealthOptions& health = options_.health;
  if (health.stall_timeout_ms > 0) {
    StallWatchdog::Options watchdog;
    watchdog.timeout = absl::Milliseconds(health.stall_timeout_ms);
    watchdog.poll_interval = std::clamp(
        watchdog.timeout / 4, absl::Milliseconds(1), absl::Milliseconds(250));
    watchdog_ = std::make_unique<StallWatchdog>(
        watchdog, [this] { return models_->oldest_in_flight_batch_start(); },
        [this](bool stalled, absl::Duration running) {
          OnStallChange(stalled, running);
        });
  }
  if (!health.metrics_address.empty()) {
    absl::StatusOr<std::unique_ptr<metrics::MetricsHttpServer>> http =
        metrics::MetricsHttpServer::Start(
            health.metrics_address,
            {[this] { return MetricsText(); }, [this] { return serving(); }});
    if (!http.ok()) return http.status();
    http_ = *std::move(http);
  }
  return absl::OkStatus();
}

absl::Status PolicyServer::StartGrpc(const ServerSecurity& security) {
  absl::StatusOr<GrpcServer> grpc =
      StartGrpcServer(options_.transport, security.credentials,
                      security.reflection, service_.get());
  if (!grpc.ok()) return grpc.status();
  server_ = std::move(grpc->server);
  port_ = grpc->port;
  return absl::OkStatus();
}

absl::Status PolicyServer::StartOpenpi(const ServerSecurity& security) {
  if (options_.openpi.listen_address.empty()) return absl::OkStatus();
  openpi::OpenpiFrontDoor::Options options = options_.openpi;
  options.idle_timeout_ms = options_.service.stream_idle_timeout_ms;
  openpi::OpenpiFrontDoor::Parts parts;
  parts.service = service_.get();
  parts.models = models_.get();
  parts.metrics = metrics_.get();
  parts.auth_tokens = security.auth_tokens;
  parts.tls = options_.security.tls;
  parts.serving = [this] { return serving(); };
  absl::StatusOr<std::unique_ptr<openpi::OpenpiFrontDoor>> door =
      openpi::OpenpiFrontDoor::Start(options, parts);
  if (!door.ok()) return door.status();
  openpi_ = *std::move(door);
  return absl::OkStatus();
}

std::string PolicyServer::MetricsText() const {
  models_->PublishMetrics();
  for (const auto& [name, t] : scheduler_->tenant_stats()) {
    metrics_->SetTenant({name, t.weight, t.accepted, t.tasks_run, t.refused,
                         t.pushed_out, t.queued});
  }
  metrics_->SetLevelQueued("high", scheduler_->level_depth(Priority::kHigh));
  metrics_->SetLevelQueued("normal",
                           scheduler_->level_depth(Priority::kNormal));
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
                 static_cast<long long>(options_.health.stall_timeout_ms));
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
    models_->StartMaintenance();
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
  if (openpi_ != nullptr) openpi_->BeginDrain();
  // Stop() closes the open batches at once (queued requests run now rather
  // than wait out a fixed_delay max_queue_delay_us) and returns when they are
  // answered; Shutdown then waits for the calls still open (streams) until
  // the deadline, and cancels them.
  const absl::Time deadline = absl::Now() + grace;
  models_->Stop();
  scheduler_->Stop();
  // Every observation it submitted is answered now: the websockets close
  // (1001) as their answers are written.
  if (openpi_ != nullptr) openpi_->Stop(deadline);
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
