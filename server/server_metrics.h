// ServerMetrics: every series gcvla_server exports, registered once in a
// metrics::Registry and held here by reference, so that the request path only
// touches lock-free counters. What a model's batches record is in that
// model's ModelSeries (label model="<name>": one per model name the server
// has served, a bounded set); what one loaded version is, in
// gcvla_model_info{model, version, ...}, removed when it is unloaded; a
// model's series go when it leaves the repository (RemoveModel). Built by
// PolicyServer::Start(); PolicyService, ModelRunner and the HTTP side port read
// it. gRPC codes are plain ints (grpc::StatusCode values), so that ModelRunner
// needs no gRPC header. Thread-safe: every member may be updated from any
// thread.
#ifndef GCVLA_SERVER_SERVER_METRICS_H_
#define GCVLA_SERVER_SERVER_METRICS_H_

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "metrics/family.h"
#include "metrics/registry.h"
#include "server/output_check.h"
#include "server/rollout_log.h"

namespace gcvla {

enum class Rpc : int {
  kAct = 0,
  kStreamActions = 1,
  kGetModelInfo = 2,
  kReportOutcome = 3,
  kListModels = 4,
  kReloadModels = 5,
  // One observation over the openpi websocket front door (server/openpi/).
  kOpenpi = 6,
};
inline constexpr int kNumRpcs = 7;
// grpc::StatusCode runs 0 (OK) .. 16 (UNAUTHENTICATED).
inline constexpr int kNumGrpcCodes = 17;

enum class RejectReason : int {
  kOverload = 0,      // RESOURCE_EXHAUSTED
  kDeadline = 1,      // DEADLINE_EXCEEDED
  kInvalid = 2,       // INVALID_ARGUMENT, FAILED_PRECONDITION
  kDraining = 3,      // UNAVAILABLE
  kCancelled = 4,     // CANCELLED
  kUnauthorized = 5,  // UNAUTHENTICATED, PERMISSION_DENIED
};
inline constexpr int kNumRejectReasons = 6;

const char* RpcName(Rpc rpc);

// How an openpi websocket connection's upgrade ended.
enum class OpenpiConnectionOutcome : int {
  kAccepted = 0,
  kUnauthenticated = 1,  // 401
  kForbidden = 2,        // 403
  kOverLimit = 3,        // 503: --openpi_max_connections open
  kBadRequest = 4,       // not a websocket upgrade, or a broken one
};
const char* OpenpiConnectionOutcomeName(OpenpiConnectionOutcome outcome);
// "OK", "INVALID_ARGUMENT", ...; "UNKNOWN" outside 0..16.
const char* GrpcCodeName(int code);
const char* RejectReasonName(RejectReason reason);

// The series one served model's batches and rows record, label
// model="<name>"; every version of the model shares them.
struct ModelSeries {
  metrics::Histogram* queue_wait_seconds = nullptr;
  metrics::Histogram* compute_seconds = nullptr;
  metrics::Histogram* batch_size = nullptr;
  metrics::Gauge* queue_depth = nullptr;  // set at scrape time
  metrics::Counter* gcrf_router_decisions_total = nullptr;
  metrics::Counter* gcrf_interventions_total = nullptr;
  metrics::Counter* gcrf_selections_total = nullptr;
  metrics::Histogram* gcrf_correction_inf_norm = nullptr;
  metrics::Histogram* gc_valid_slots = nullptr;
  // Rows the model answered out of contract (CheckModelOutput), by the
  // part at fault; each was answered INTERNAL.
  std::array<metrics::Counter*, kNumOutputParts> invalid_model_outputs_total{};
  // Versions that failed to verify, load or warm up (each once per try).
  metrics::Counter* load_failures_total = nullptr;
  // Versions loaded, warmed and switched in.
  metrics::Counter* loads_total = nullptr;
};

struct ServerMetrics {
  // Registers every family in `registry` (which must outlive this) and
  // creates every series not per model, so all of them are exported from
  // the first scrape. `version` is the build's, for gcvla_build_info.
  ServerMetrics(metrics::Registry* registry, const std::string& version);

  // The series of model `name`, created on first use and kept until
  // RemoveModel.
  ModelSeries* ForModel(const std::string& name);
  // Removes every series labelled model="<name>" (its ModelSeries, its
  // gcvla_model_versions; gcvla_model_info goes per version): the model
  // left the repository. The caller guarantees that nothing records into
  // the ModelSeries any more (its versions are unloaded).
  void RemoveModel(const std::string& name);
  // gcvla_model_info{model, version, fingerprint, config_name, precision}
  // = 1 while that version is loaded (precision: PrecisionName).
  void AddModelVersion(const std::string& name, int64_t version,
                       const std::string& fingerprint,
                       const std::string& config_name,
                       const std::string& precision);
  void RemoveModelVersion(const std::string& name, int64_t version,
                          const std::string& fingerprint,
                          const std::string& config_name,
                          const std::string& precision);
  // gcvla_model_versions{model, state}: how many of the model's versions
  // are in each state (state: the ModelVersionState name), set at scrape.
  void SetModelVersionCount(const std::string& name, const std::string& state,
                            int count);

  // What the scheduler counted for one tenant (ActScheduler::TenantStats).
  struct TenantSample {
    std::string tenant;
    double weight = 1.0;
    int64_t accepted = 0;
    int64_t computed = 0;
    int64_t refused = 0;
    int64_t pushed_out = 0;
    int queued = 0;
  };
  // Set at scrape: gcvla_tenant_requests_total{tenant, outcome} (accepted,
  // computed, refused, pushed_out), gcvla_tenant_queued{tenant} and
  // gcvla_tenant_weight{tenant}. Tenants are those of the token file and
  // "default": a bounded set.
  void SetTenant(const TenantSample& sample);
  // gcvla_queued_requests{priority}: requests queued per level, at scrape.
  void SetLevelQueued(const std::string& priority, int queued);

  // One finished request (or stream message): requests_total{rpc, code},
  // its latency, and for a refused one rejected_requests_total{reason}.
  void RecordRequest(Rpc rpc, int grpc_code, double latency_seconds);

  // Indexed by Rpc, then by grpc code.
  std::array<std::array<metrics::Counter*, kNumGrpcCodes>, kNumRpcs>
      requests_total;
  std::array<metrics::Histogram*, kNumRpcs> request_latency_seconds;
  std::array<metrics::Counter*, kNumRejectReasons> rejected_requests_total;
  metrics::Histogram& preprocess_seconds;
  metrics::Gauge& in_flight_requests;
  // 1 while a batch has been in the model longer than stall_timeout_ms.
  metrics::Gauge& model_stalled;
  metrics::Counter& model_stalls_total;
  // ActRequest messages gRPC parsed and handed to PolicyService (Act calls,
  // StreamActions messages): a call refused at the transport adds none.
  metrics::Counter& act_requests_parsed_total;
  // StreamActions streams closed for waiting longer than
  // --stream_idle_timeout_s for their next message.
  metrics::Counter& stream_idle_closes_total;
  // The openpi websocket front door: open websockets, and connections by
  // how their upgrade ended (OpenpiConnectionOutcome).
  metrics::Gauge& openpi_connections;
  std::array<metrics::Counter*, 5> openpi_connections_total{};
  // The Stage-4 rollout log (--rollout_log_dir): records written, by kind,
  // writes that failed, records lost by reason, shards removed to keep the
  // directory bound. RolloutCounters() hands them to the log's writer.
  metrics::Counter* rollout_step_records_total = nullptr;
  metrics::Counter* rollout_outcome_records_total = nullptr;
  metrics::Counter& rollout_write_errors_total;
  std::array<metrics::Counter*, RolloutLog::kNumDrops>
      rollout_records_dropped_total{};
  metrics::Counter& rollout_shards_removed_total;
  RolloutLog::Counters RolloutCounters() const;

 private:
  void RegisterRequestSeries(metrics::Registry* registry);
  void RegisterModelFamilies(metrics::Registry* registry);
  static void RegisterInfoSeries(metrics::Registry* registry,
                                 const std::string& version);

  metrics::Family<metrics::Histogram>* queue_wait_family_ = nullptr;
  metrics::Family<metrics::Histogram>* compute_family_ = nullptr;
  metrics::Family<metrics::Histogram>* batch_size_family_ = nullptr;
  metrics::Family<metrics::Gauge>* queue_depth_family_ = nullptr;
  metrics::Family<metrics::Counter>* router_decisions_family_ = nullptr;
  metrics::Family<metrics::Counter>* interventions_family_ = nullptr;
  metrics::Family<metrics::Counter>* selections_family_ = nullptr;
  metrics::Family<metrics::Histogram>* correction_family_ = nullptr;
  metrics::Family<metrics::Histogram>* valid_slots_family_ = nullptr;
  metrics::Family<metrics::Counter>* invalid_outputs_family_ = nullptr;
  metrics::Family<metrics::Counter>* load_failures_family_ = nullptr;
  metrics::Family<metrics::Counter>* loads_family_ = nullptr;
  metrics::Family<metrics::Gauge>* model_info_family_ = nullptr;
  metrics::Family<metrics::Gauge>* model_versions_family_ = nullptr;
  metrics::Family<metrics::Counter>* tenant_requests_family_ = nullptr;
  metrics::Family<metrics::Gauge>* tenant_queued_family_ = nullptr;
  metrics::Family<metrics::Gauge>* tenant_weight_family_ = nullptr;
  metrics::Family<metrics::Gauge>* level_queued_family_ = nullptr;
  // Orders SetTenant()'s catch-up of its counters with the scheduler's.
  absl::Mutex tenants_mu_;
  absl::Mutex models_mu_;
  std::map<std::string, std::unique_ptr<ModelSeries>> models_
      ABSL_GUARDED_BY(models_mu_);
  // The state labels of gcvla_model_versions set per model.
  std::map<std::string, std::set<std::string>> version_states_
      ABSL_GUARDED_BY(models_mu_);
};

// Histogram bounds, exposed for tests and docs.
const std::vector<double>& LatencyBucketsSeconds();
const std::vector<double>& BatchSizeBuckets();
const std::vector<double>& ValidSlotBuckets();
const std::vector<double>& CorrectionInfNormBuckets();

}  // namespace gcvla

#endif  // GCVLA_SERVER_SERVER_METRICS_H_
