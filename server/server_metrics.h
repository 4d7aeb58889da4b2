// ServerMetrics: every series gcvla_server exports, registered once in a
// metrics::Registry and held here by reference, so that the request path only
// touches lock-free counters. Built by PolicyServer::Start(); PolicyService,
// ModelRunner and the HTTP side port read it. gRPC codes are plain ints
// (grpc::StatusCode values), so that ModelRunner needs no gRPC header.
// Thread-safe: every member may be updated from any thread.
#ifndef GCVLA_SERVER_SERVER_METRICS_H_
#define GCVLA_SERVER_SERVER_METRICS_H_

#include <array>
#include <string>
#include <vector>

#include "metrics/registry.h"
#include "server/output_check.h"

namespace gcvla {

enum class Rpc : int {
  kAct = 0,
  kStreamActions = 1,
  kGetModelInfo = 2,
  kReportOutcome = 3
};
inline constexpr int kNumRpcs = 4;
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
// "OK", "INVALID_ARGUMENT", ...; "UNKNOWN" outside 0..16.
const char* GrpcCodeName(int code);
const char* RejectReasonName(RejectReason reason);

struct ServerMetrics {
  // What the info series carry.
  struct Info {
    std::string version;
    std::string model_fingerprint;
    std::string model_config_name;
  };

  // Registers every family in `registry` (which must outlive this) and
  // creates every series, so all of them are exported from the first scrape.
  ServerMetrics(metrics::Registry* registry, const Info& info);

  // One finished request (or stream message): requests_total{rpc, code},
  // its latency, and for a refused one rejected_requests_total{reason}.
  void RecordRequest(Rpc rpc, int grpc_code, double latency_seconds);

  // Indexed by Rpc, then by grpc code.
  std::array<std::array<metrics::Counter*, kNumGrpcCodes>, kNumRpcs>
      requests_total;
  std::array<metrics::Histogram*, kNumRpcs> request_latency_seconds;
  std::array<metrics::Counter*, kNumRejectReasons> rejected_requests_total;
  metrics::Histogram& queue_wait_seconds;
  metrics::Histogram& preprocess_seconds;
  metrics::Histogram& compute_seconds;
  metrics::Histogram& batch_size;
  metrics::Gauge& queue_depth;  // set from the scheduler at scrape time
  metrics::Gauge& in_flight_requests;
  // 1 while a batch has been in the model longer than stall_timeout_ms.
  metrics::Gauge& model_stalled;
  metrics::Counter& model_stalls_total;
  metrics::Counter& gcrf_router_decisions_total;
  metrics::Counter& gcrf_interventions_total;
  metrics::Counter& gcrf_selections_total;
  metrics::Histogram& gcrf_correction_inf_norm;
  metrics::Histogram& gc_valid_slots;
  // Rows the model answered out of contract (CheckModelOutput), by the
  // part at fault; each was answered INTERNAL.
  std::array<metrics::Counter*, kNumOutputParts> invalid_model_outputs_total;
  // The Stage-4 rollout log (--rollout_log_dir): records written, by kind,
  // and appends that failed (their records are lost).
  metrics::Counter* rollout_step_records_total = nullptr;
  metrics::Counter* rollout_outcome_records_total = nullptr;
  metrics::Counter& rollout_write_errors_total;

 private:
  void RegisterRequestSeries(metrics::Registry* registry);
  static void RegisterInfoSeries(metrics::Registry* registry, const Info& info);
};

// Histogram bounds, exposed for tests and docs.
const std::vector<double>& LatencyBucketsSeconds();
const std::vector<double>& BatchSizeBuckets();
const std::vector<double>& ValidSlotBuckets();
const std::vector<double>& CorrectionInfNormBuckets();

}  // namespace gcvla

#endif  // GCVLA_SERVER_SERVER_METRICS_H_
