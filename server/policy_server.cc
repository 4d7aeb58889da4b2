#include "server/policy_server.h"

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/health_check_service_interface.h>

#include "absl/strings/str_cat.h"
#include "metrics/text_format.h"
#include "models/synthetic_observation.h"

namespace gcvla {

absl::StatusOr<std::unique_ptr<PolicyServer>> PolicyServer::Start(
    const Options& options, std::unique_ptr<PolicyModel> model) {
  std::unique_ptr<PolicyServer> s(new PolicyServer());
  s->options_ = options;
  s->model_ = std::move(model);
  s->metrics_ = std::make_unique<ServerMetrics>(
      &s->registry_,
      ServerMetrics::Info{GCVLA_VERSION, s->model_->fingerprint(),
                          s->model_->config().name});
  absl::StatusOr<RequestDecoder> decoder = RequestDecoder::Create(
      s->model_->config(), s->model_->fingerprint(), options.limits);
  if (!decoder.ok()) return decoder.status();
  s->decoder_ = std::make_unique<RequestDecoder>(*std::move(decoder));
  ModelRunner::Options runner_options;
  runner_options.metrics = s->metrics_.get();
  s->runner_ = std::make_unique<ModelRunner>(s->model_.get(), runner_options);
  absl::StatusOr<std::unique_ptr<BatchScheduler<ActTask>>> scheduler =
      BatchScheduler<ActTask>::Create(options.batching, s->runner_.get());
  if (!scheduler.ok()) return scheduler.status();
  s->scheduler_ = *std::move(scheduler);
  PolicyService::Options service_options;
  service_options.access_log = options.access_log;
  s->service_ = std::make_unique<PolicyService>(
      s->model_.get(), s->decoder_.get(), s->scheduler_.get(),
      s->metrics_.get(), service_options);
  if (absl::Status grpc = s->StartGrpc(); !grpc.ok()) return grpc;
  s->SetServing(false);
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
  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  builder.AddListeningPort(options_.listen_address,
                           grpc::InsecureServerCredentials(), &port_);
  // gRPC sets SO_REUSEPORT by default: a second server on a taken port would
  // start and silently share its calls. Refuse instead.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.SetMaxReceiveMessageSize(options_.max_message_bytes);
  builder.SetMaxSendMessageSize(options_.max_message_bytes);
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

void PolicyServer::SetServing(bool serving) {
  serving_ = serving;
  grpc::HealthCheckServiceInterface* health = server_->GetHealthCheckService();
  health->SetServingStatus(serving);  // every service, "" included
  health->SetServingStatus(v1::PolicyService::service_full_name(), serving);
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
  SetServing(true);
  return absl::OkStatus();
}

void PolicyServer::Drain(absl::Duration grace) {
  if (drained_.exchange(true)) return;
  if (server_ == nullptr) return;  // Start() failed before listening
  SetServing(false);
  service_->BeginDrain();
  // Stop() closes the open batches at once (queued requests run now rather
  // than wait out max_queue_delay_us) and returns when they are answered;
  // Shutdown then waits for the calls still open (streams) until the
  // deadline, and cancels them.
  const absl::Time deadline = absl::Now() + grace;
  scheduler_->Stop();
  server_->Shutdown(absl::ToChronoTime(deadline));
}

void PolicyServer::Wait() { server_->Wait(); }

}  // namespace gcvla
