#include "server/server_metrics.h"

#include <optional>

#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "metrics/builder.h"

namespace gcvla {
namespace {

using metrics::Counter;
using metrics::Gauge;
using metrics::Histogram;
using metrics::Registry;

// Taken during static initialization, i.e. as the process starts.
const absl::Time kProcessStart = absl::Now();

constexpr const char* kGrpcCodeNames[kNumGrpcCodes] = {
    "OK",
    "CANCELLED",
    "UNKNOWN",
    "INVALID_ARGUMENT",
    "DEADLINE_EXCEEDED",
    "NOT_FOUND",
    "ALREADY_EXISTS",
    "PERMISSION_DENIED",
    "RESOURCE_EXHAUSTED",
    "FAILED_PRECONDITION",
    "ABORTED",
    "OUT_OF_RANGE",
    "UNIMPLEMENTED",
    "INTERNAL",
    "UNAVAILABLE",
    "DATA_LOSS",
    "UNAUTHENTICATED",
};

std::optional<RejectReason> ReasonFor(int grpc_code) {
  switch (grpc_code) {
    case 8:  // RESOURCE_EXHAUSTED
      return RejectReason::kOverload;
    case 4:  // DEADLINE_EXCEEDED
      return RejectReason::kDeadline;
    case 3:  // INVALID_ARGUMENT
    case 9:  // FAILED_PRECONDITION
      return RejectReason::kInvalid;
    case 14:  // UNAVAILABLE
      return RejectReason::kDraining;
    case 1:  // CANCELLED
      return RejectReason::kCancelled;
    case 16:  // UNAUTHENTICATED
    case 7:   // PERMISSION_DENIED
      return RejectReason::kUnauthorized;
    default:
      return std::nullopt;
  }
}

Histogram& SingleHistogram(Registry* r, const std::string& name,
                           const std::string& help,
                           const std::vector<double>& bounds) {
  return metrics::BuildHistogram().Name(name).Help(help).Register(*r).Add(
      {}, bounds);
}

Gauge& SingleGauge(Registry* r, const std::string& name,
                   const std::string& help) {
  return metrics::BuildGauge().Name(name).Help(help).Register(*r).Add({});
}

Counter& SingleCounter(Registry* r, const std::string& name,
                       const std::string& help) {
  return metrics::BuildCounter().Name(name).Help(help).Register(*r).Add({});
}

}  // namespace

const char* RpcName(Rpc rpc) {
  switch (rpc) {
    case Rpc::kAct:
      return "Act";
    case Rpc::kStreamActions:
      return "StreamActions";
    case Rpc::kGetModelInfo:
      return "GetModelInfo";
    case Rpc::kReportOutcome:
      return "ReportOutcome";
    case Rpc::kListModels:
      return "ListModels";
    case Rpc::kReloadModels:
      return "ReloadModels";
    case Rpc::kOpenpi:
      return "openpi";
  }
  return "unknown";
}

const char* OpenpiConnectionOutcomeName(OpenpiConnectionOutcome outcome) {
  static constexpr const char* kNames[] = {
      "accepted", "unauthenticated", "forbidden", "over_limit", "bad_request"};
  return kNames[static_cast<int>(outcome)];
}

const char* GrpcCodeName(int code) {
  return code >= 0 && code < kNumGrpcCodes ? kGrpcCodeNames[code] : "UNKNOWN";
}

const char* RejectReasonName(RejectReason reason) {
  static constexpr const char* kNames[kNumRejectReasons] = {
      "overload", "deadline",  "invalid",
      "draining", "cancelled", "unauthorized"};
  return kNames[static_cast<int>(reason)];
}

const std::vector<double>& LatencyBucketsSeconds() {
  static const std::vector<double> kBounds = {
      0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025,
      0.05,   0.1,     0.25,   0.5,   1,      2.5,   5,    10};
  return kBounds;
}

const std::vector<double>& BatchSizeBuckets() {
  static const std::vector<double> kBounds = {1, 2, 4, 8, 16, 32, 64, 128};
  return kBounds;
}

const std::vector<double>& ValidSlotBuckets() {
  static const std::vector<double> kBounds = {0, 100, 200, 300};
  return kBounds;
}

const std::vector<double>& CorrectionInfNormBuckets() {
  static const std::vector<double> kBounds = {0,   0.005, 0.01, 0.025, 0.05,
                                              0.1, 0.15,  0.2,  0.5,   1};
  return kBounds;
}

ServerMetrics::ServerMetrics(Registry* r, const std::string& version)
    : preprocess_seconds(SingleHistogram(
          r, "gcvla_preprocess_seconds",
          "Time to validate and decode one request (images decoded, resized).",
          LatencyBucketsSeconds())),
      in_flight_requests(SingleGauge(
          r, "gcvla_in_flight_requests",
          "Act requests and stream messages received and not yet answered.")),
      model_stalled(SingleGauge(
          r, "gcvla_model_stalled",
          "1 while a model batch has run longer than --stall_timeout_ms "
          "(the server reports NOT_SERVING meanwhile), else 0.")),
      model_stalls_total(SingleCounter(
          r, "gcvla_model_stalls_total",
          "Times a model batch ran longer than --stall_timeout_ms.")),
      act_requests_parsed_total(SingleCounter(
          r, "gcvla_act_requests_parsed_total",
          "ActRequest messages parsed and handed to the service (Act calls "
          "and StreamActions messages); calls refused at the transport for "
          "their token add none.")),
      stream_idle_closes_total(SingleCounter(
          r, "gcvla_stream_idle_closes_total",
          "StreamActions streams closed DEADLINE_EXCEEDED for waiting longer "
          "than --stream_idle_timeout_s for their next message.")),
      openpi_connections(SingleGauge(
          r, "gcvla_openpi_connections",
          "Open websockets of the openpi front door (--openpi_listen).")),
      rollout_write_errors_total(SingleCounter(
          r, "gcvla_rollout_write_errors_total",
          "Writes to the rollout log (--rollout_log_dir) that failed; their "
          "records are lost (gcvla_rollout_records_dropped_total).")),
      rollout_shards_removed_total(SingleCounter(
          r, "gcvla_rollout_shards_removed_total",
          "Rollout-log shards removed, oldest first, to keep the directory "
          "under --rollout_log_max_bytes.")) {
  auto& dropped =
      metrics::BuildCounter()
          .Name("gcvla_rollout_records_dropped_total")
          .Help(
              "Rollout-log records lost, never a request: queue_full (the "
              "writer thread was --rollout_log_max_queued_records behind), "
              "write_failed (the disk refused them), over_bound (no room "
              "under --rollout_log_max_bytes).")
          .LabelNames({"reason"})
          .Register(*r);
  for (int i = 0; i < RolloutLog::kNumDrops; ++i) {
    rollout_records_dropped_total[i] = &dropped.Add(
        {{"reason", RolloutLog::DropName(static_cast<RolloutLog::Drop>(i))}});
  }
  auto& rollout = metrics::BuildCounter()
                      .Name("gcvla_rollout_records_total")
                      .Help(
                          "Records written to the rollout log "
                          "(--rollout_log_dir), by kind: one step per "
                          "computed request, one outcome per ReportOutcome.")
                      .LabelNames({"kind"})
                      .Register(*r);
  rollout_step_records_total = &rollout.Add({{"kind", "step"}});
  rollout_outcome_records_total = &rollout.Add({{"kind", "outcome"}});
  auto& openpi = metrics::BuildCounter()
                     .Name("gcvla_openpi_connections_total")
                     .Help(
                         "Connections to the openpi front door, by how their "
                         "websocket upgrade ended: accepted, unauthenticated "
                         "(401), forbidden (403), over_limit (503, "
                         "--openpi_max_connections), bad_request (not a "
                         "websocket upgrade, or a broken one).")
                     .LabelNames({"outcome"})
                     .Register(*r);
  for (int i = 0; i < int(openpi_connections_total.size()); ++i) {
    openpi_connections_total[i] = &openpi.Add(
        {{"outcome", OpenpiConnectionOutcomeName(
                         static_cast<OpenpiConnectionOutcome>(i))}});
  }
  RegisterRequestSeries(r);
  RegisterModelFamilies(r);
  RegisterInfoSeries(r, version);
}

void ServerMetrics::RegisterModelFamilies(Registry* r) {
  auto histogram = [r](const char* name, const char* help) {
    return &metrics::BuildHistogram()
                .Name(name)
                .Help(help)
                .LabelNames({"model"})
                .Register(*r);
  };
  auto counter = [r](const char* name, const char* help) {
    return &metrics::BuildCounter()
                .Name(name)
                .Help(help)
                .LabelNames({"model"})
                .Register(*r);
  };
  queue_wait_family_ = histogram(
      "gcvla_queue_wait_seconds",
      "Time a computed request waited in the batch queue (enqueue to batch "
      "start).");
  compute_family_ =
      histogram("gcvla_compute_seconds",
                "Time of one model batch (PolicyModel::Act), per batch.");
  batch_size_family_ =
      histogram("gcvla_batch_size", "Requests per model batch.");
  queue_depth_family_ = &metrics::BuildGauge()
                             .Name("gcvla_queue_depth")
                             .Help("Requests queued and not yet in a batch.")
                             .LabelNames({"model"})
                             .Register(*r);
  router_decisions_family_ =
      counter("gcvla_gcrf_router_decisions_total",
              "Computed requests whose GCRF router alone decided b_t = 1 (p >= "
              "router_threshold), whatever the request's GCRF mode.");
  interventions_family_ = counter(
      "gcvla_gcrf_interventions_total",
      "Computed requests where the GCRF correction was applied (b_t = 1 "
      "after the request's GCRF mode).");
  selections_family_ = counter(
      "gcvla_gcrf_selections_total",
      "Computed requests whose value head kept the residual mu (Q(c, mu) > "
      "Q(c, 0) + m).");
  correction_family_ = histogram(
      "gcvla_gcrf_correction_inf_norm",
      "Infinity norm of the selected GCRF correction d_t, per computed "
      "request (bounded by epsilon).");
  valid_slots_family_ = histogram(
      "gcvla_gc_valid_slots", "Valid GC slots (of 300) per computed request.");
  invalid_outputs_family_ =
      &metrics::BuildCounter()
           .Name("gcvla_invalid_model_outputs_total")
           .Help(
               "Rows the model answered with non-finite or out-of-contract "
               "values, answered INTERNAL instead; by the part at fault.")
           .LabelNames({"model", "part"})
           .Register(*r);
  loads_family_ =
      counter("gcvla_model_loads_total",
              "Model versions verified, loaded, warmed up and switched in.");
  load_failures_family_ = counter(
      "gcvla_model_load_failures_total",
      "Model versions that failed to verify, load or warm up (each try); "
      "the version serving before stays.");
  model_info_family_ = &metrics::BuildGauge()
                            .Name("gcvla_model_info")
                            .Help("Each loaded model version; always 1.")
                            .LabelNames({"model", "version", "fingerprint",
                                         "config_name", "precision"})
                            .Register(*r);
  model_versions_family_ =
      &metrics::BuildGauge()
           .Name("gcvla_model_versions")
           .Help(
               "Versions of each model by state (loading, warming, serving, "
               "retired, failed).")
           .LabelNames({"model", "state"})
           .Register(*r);
  tenant_requests_family_ =
      &metrics::BuildCounter()
           .Name("gcvla_tenant_requests_total")
           .Help(
               "Act requests (and stream messages) by tenant (the token "
               "file's tenant=; default without tokens) and what the "
               "scheduler did with them: accepted into the queue, computed, "
               "refused (no room, tenant bound or rate), pushed_out (queued, "
               "then dropped for a tenant under its share).")
           .LabelNames({"tenant", "outcome"})
           .Register(*r);
  tenant_queued_family_ =
      &metrics::BuildGauge()
           .Name("gcvla_tenant_queued")
           .Help("Requests of each tenant queued or being decoded now.")
           .LabelNames({"tenant"})
           .Register(*r);
  tenant_weight_family_ =
      &metrics::BuildGauge()
           .Name("gcvla_tenant_weight")
           .Help(
               "Each tenant's weight: its share of the workers when several "
               "are backlogged.")
           .LabelNames({"tenant"})
           .Register(*r);
  level_queued_family_ =
      &metrics::BuildGauge()
           .Name("gcvla_queued_requests")
           .Help(
               "Requests queued for a batch, by priority level, over every "
               "model.")
           .LabelNames({"priority"})
           .Register(*r);
}

void ServerMetrics::SetTenant(const TenantSample& sample) {
  absl::MutexLock lock(&tenants_mu_);
  const std::pair<const char*, int64_t> outcomes[] = {
      {"accepted", sample.accepted},
      {"computed", sample.computed},
      {"refused", sample.refused},
      {"pushed_out", sample.pushed_out}};
  for (const auto& [outcome, count] : outcomes) {
    metrics::Counter& counter = tenant_requests_family_->Add(
        {{"tenant", sample.tenant}, {"outcome", outcome}});
    const double behind = static_cast<double>(count) - counter.Value();
    if (behind > 0) counter.Increment(behind);
  }
  tenant_queued_family_->Add({{"tenant", sample.tenant}})
      .Set(static_cast<double>(sample.queued));
  tenant_weight_family_->Add({{"tenant", sample.tenant}}).Set(sample.weight);
}

void ServerMetrics::SetLevelQueued(const std::string& priority, int queued) {
  level_queued_family_->Add({{"priority", priority}})
      .Set(static_cast<double>(queued));
}

ModelSeries* ServerMetrics::ForModel(const std::string& name) {
  absl::MutexLock lock(&models_mu_);
  std::unique_ptr<ModelSeries>& series = models_[name];
  if (series != nullptr) return series.get();
  series = std::make_unique<ModelSeries>();
  const metrics::Labels model = {{"model", name}};
  series->queue_wait_seconds =
      &queue_wait_family_->Add(model, LatencyBucketsSeconds());
  series->compute_seconds =
      &compute_family_->Add(model, LatencyBucketsSeconds());
  series->batch_size = &batch_size_family_->Add(model, BatchSizeBuckets());
  series->queue_depth = &queue_depth_family_->Add(model);
  series->gcrf_router_decisions_total = &router_decisions_family_->Add(model);
  series->gcrf_interventions_total = &interventions_family_->Add(model);
  series->gcrf_selections_total = &selections_family_->Add(model);
  series->gcrf_correction_inf_norm =
      &correction_family_->Add(model, CorrectionInfNormBuckets());
  series->gc_valid_slots = &valid_slots_family_->Add(model, ValidSlotBuckets());
  for (int i = 0; i < kNumOutputParts; ++i) {
    series->invalid_model_outputs_total[i] = &invalid_outputs_family_->Add(
        {{"model", name},
         {"part", OutputPartName(static_cast<OutputPart>(i))}});
  }
  series->loads_total = &loads_family_->Add(model);
  series->load_failures_total = &load_failures_family_->Add(model);
  return series.get();
}

void ServerMetrics::AddModelVersion(const std::string& name, int64_t version,
                                    const std::string& fingerprint,
                                    const std::string& config_name,
                                    const std::string& precision) {
  model_info_family_
      ->Add({{"model", name},
             {"version", std::to_string(version)},
             {"fingerprint", fingerprint},
             {"config_name", config_name},
             {"precision", precision}})
      .Set(1);
}

void ServerMetrics::RemoveModelVersion(const std::string& name, int64_t version,
                                       const std::string& fingerprint,
                                       const std::string& config_name,
                                       const std::string& precision) {
  model_info_family_->Remove({{"model", name},
                              {"version", std::to_string(version)},
                              {"fingerprint", fingerprint},
                              {"config_name", config_name},
                              {"precision", precision}});
}

void ServerMetrics::RemoveModel(const std::string& name) {
  absl::MutexLock lock(&models_mu_);
  const metrics::Labels model = {{"model", name}};
  for (auto* family : {queue_wait_family_, compute_family_, batch_size_family_,
                       correction_family_, valid_slots_family_}) {
    family->Remove(model);
  }
  for (auto* family :
       {router_decisions_family_, interventions_family_, selections_family_,
        loads_family_, load_failures_family_}) {
    family->Remove(model);
  }
  queue_depth_family_->Remove(model);
  for (int i = 0; i < kNumOutputParts; ++i) {
    invalid_outputs_family_->Remove(
        {{"model", name},
         {"part", OutputPartName(static_cast<OutputPart>(i))}});
  }
  for (const std::string& state : version_states_[name]) {
    model_versions_family_->Remove({{"model", name}, {"state", state}});
  }
  version_states_.erase(name);
  models_.erase(name);
}

void ServerMetrics::SetModelVersionCount(const std::string& name,
                                         const std::string& state, int count) {
  {
    absl::MutexLock lock(&models_mu_);
    version_states_[name].insert(state);
  }
  model_versions_family_->Add({{"model", name}, {"state", state}})
      .Set(static_cast<double>(count));
}

void ServerMetrics::RegisterRequestSeries(Registry* r) {
  auto& requests =
      metrics::BuildCounter()
          .Name("gcvla_requests_total")
          .Help(
              "Finished requests (StreamActions: per message), by RPC and "
              "gRPC code.")
          .LabelNames({"rpc", "code"})
          .Register(*r);
  auto& latency =
      metrics::BuildHistogram()
          .Name("gcvla_request_latency_seconds")
          .Help(
              "Time from receiving a request (or stream message) to its "
              "answer.")
          .LabelNames({"rpc"})
          .Register(*r);
  for (int rpc = 0; rpc < kNumRpcs; ++rpc) {
    const char* name = RpcName(static_cast<Rpc>(rpc));
    for (int code = 0; code < kNumGrpcCodes; ++code) {
      requests_total[rpc][code] =
          &requests.Add({{"rpc", name}, {"code", GrpcCodeName(code)}});
    }
    request_latency_seconds[rpc] =
        &latency.Add({{"rpc", name}}, LatencyBucketsSeconds());
  }
  auto& rejected = metrics::BuildCounter()
                       .Name("gcvla_rejected_requests_total")
                       .Help("Requests answered without a result, by reason.")
                       .LabelNames({"reason"})
                       .Register(*r);
  for (int i = 0; i < kNumRejectReasons; ++i) {
    rejected_requests_total[i] = &rejected.Add(
        {{"reason", RejectReasonName(static_cast<RejectReason>(i))}});
  }
}

void ServerMetrics::RegisterInfoSeries(Registry* r,
                                       const std::string& version) {
  metrics::BuildGauge()
      .Name("gcvla_build_info")
      .Help("The gcvla-serve build; always 1.")
      .LabelNames({"version"})
      .Register(*r)
      .Add({{"version", version}})
      .Set(1);
  SingleGauge(r, "gcvla_process_start_time_seconds",
              "Start time of the process since the Unix epoch, in seconds.")
      .Set(absl::ToDoubleSeconds(kProcessStart - absl::UnixEpoch()));
}

void ServerMetrics::RecordRequest(Rpc rpc, int grpc_code,
                                  double latency_seconds) {
  const int r = static_cast<int>(rpc);
  const int code = grpc_code >= 0 && grpc_code < kNumGrpcCodes ? grpc_code : 2;
  requests_total[r][code]->Increment();
  request_latency_seconds[r]->Observe(latency_seconds);
  if (std::optional<RejectReason> reason = ReasonFor(code)) {
    rejected_requests_total[static_cast<int>(*reason)]->Increment();
  }
}

RolloutLog::Counters ServerMetrics::RolloutCounters() const {
  RolloutLog::Counters c;
  c.step_records = rollout_step_records_total;
  c.outcome_records = rollout_outcome_records_total;
  c.write_errors = &rollout_write_errors_total;
  c.dropped_records = rollout_records_dropped_total;
  c.shards_removed = &rollout_shards_removed_total;
  return c;
}

}  // namespace gcvla
