// PolicyServer: one serving process's parts wired together: the loaded
// PolicyModel, the request decoder, the BatchScheduler and its ModelRunner,
// the PolicyService, and the grpc::Server with the standard health service
// and reflection, plus the metrics Registry and, when metrics_address is
// set, the HTTP side port (/metrics, /healthz, /readyz = serving()).
// Lifecycle: Start() (listening, health NOT_SERVING) ->
// Warmup() (SERVING) -> Drain() (NOT_SERVING, new calls UNAVAILABLE,
// in-flight calls answered, scheduler stopped). Thread-safety: Drain() may be
// called from any thread, once; the rest from the owning thread.
#ifndef GCVLA_SERVER_POLICY_SERVER_H_
#define GCVLA_SERVER_POLICY_SERVER_H_

#include <grpcpp/grpcpp.h>

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "metrics/metrics_http_server.h"
#include "metrics/registry.h"
#include "models/policy_model.h"
#include "scheduler/batch_scheduler.h"
#include "server/act_task.h"
#include "server/model_runner.h"
#include "server/policy_service.h"
#include "server/request_decoder.h"
#include "server/server_metrics.h"

namespace gcvla {

class PolicyServer {
 public:
  struct Options {
    // host:port; port 0 picks a free one (see port()).
    std::string listen_address = "127.0.0.1:50051";
    BatchScheduler<ActTask>::Options batching;
    RequestLimits limits;
    // Largest request or response message, in bytes.
    int max_message_bytes = 16 << 20;
    // host:port of the HTTP side port; port 0 picks a free one (see
    // metrics_port()); empty serves no HTTP.
    std::string metrics_address;
    // One stderr line per answered request (errors are always logged).
    bool access_log = false;
  };

  static absl::StatusOr<std::unique_ptr<PolicyServer>> Start(
      const Options& options, std::unique_ptr<PolicyModel> model);
  ~PolicyServer();

  // Runs the model on a full synthetic batch, then reports SERVING.
  absl::Status Warmup();
  // NOT_SERVING, refuse new work, wait up to `grace` for in-flight calls,
  // stop the scheduler. Idempotent.
  void Drain(absl::Duration grace);
  // Blocks until the grpc::Server has shut down (after Drain()).
  void Wait();

  int port() const { return port_; }
  const PolicyModel& model() const { return *model_; }
  bool serving() const;
  // Requests waiting for a batch.
  size_t queue_depth() const { return scheduler_->queue_depth(); }
  // The HTTP side port; 0 when metrics_address is empty.
  int metrics_port() const { return http_ ? http_->port() : 0; }
  // What GET /metrics answers: every series, the queue depth sampled now.
  std::string MetricsText() const;

 private:
  PolicyServer() = default;
  void SetServing(bool serving);
  absl::Status StartGrpc();

  Options options_;
  metrics::Registry registry_;
  std::unique_ptr<ServerMetrics> metrics_;
  std::unique_ptr<PolicyModel> model_;
  std::unique_ptr<RequestDecoder> decoder_;
  std::unique_ptr<ModelRunner> runner_;
  std::unique_ptr<BatchScheduler<ActTask>> scheduler_;
  std::unique_ptr<PolicyService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<metrics::MetricsHttpServer> http_;
  int port_ = 0;
  std::atomic<bool> serving_{false};
  std::atomic<bool> drained_{false};
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_POLICY_SERVER_H_
