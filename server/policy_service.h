// PolicyService: the gcvla.v1.PolicyService callback implementation.
// Handlers decode and validate on the gRPC thread that delivered the call,
// schedule an ActTask and return at once; the model worker that runs the
// batch fills the response and Finish()es the reactor. Holds no per-episode
// memory: everything an episode carries is in its EpisodeState.
// Thread-safety: all methods may be called concurrently by gRPC threads;
// BeginDrain() from any thread.
#ifndef GCVLA_SERVER_POLICY_SERVICE_H_
#define GCVLA_SERVER_POLICY_SERVICE_H_

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <functional>
#include <string>

#include "gcvla/v1/policy.grpc.pb.h"
#include "models/policy_model.h"
#include "scheduler/batch_scheduler.h"
#include "server/act_task.h"
#include "server/request_decoder.h"

namespace gcvla {

class PolicyService final : public v1::PolicyService::CallbackService {
 public:
  // Called with the response filled (on OK) and the call's final status.
  using Completion = std::function<void(const grpc::Status&)>;

  // None owned; all must outlive the service.
  PolicyService(const PolicyModel* model, const RequestDecoder* decoder,
                BatchScheduler<ActTask>* scheduler);

  // From now on new requests are answered UNAVAILABLE; in-flight ones finish.
  void BeginDrain() { draining_ = true; }

  grpc::ServerUnaryReactor* Act(grpc::CallbackServerContext* context,
                                const v1::ActRequest* request,
                                v1::ActResponse* response) override;
  grpc::ServerBidiReactor<v1::ActRequest, v1::ActResponse>* StreamActions(
      grpc::CallbackServerContext* context) override;
  grpc::ServerUnaryReactor* GetModelInfo(grpc::CallbackServerContext* context,
                                         const v1::GetModelInfoRequest* request,
                                         v1::ModelInfo* info) override;

  // Decodes `request` and schedules it; `done` runs exactly once, on this
  // thread if the request never reaches the queue, else on a model worker.
  void Submit(const v1::ActRequest& request, v1::ActResponse* response,
              absl::Time deadline, std::function<bool()> is_cancelled,
              Completion done);

 private:
  void Respond(const ActTask& task, absl::StatusOr<ActResult> result,
               const BatchTiming& timing, absl::Time start,
               absl::Duration preprocess, v1::ActResponse* response,
               const Completion& done) const;

  const PolicyModel* const model_;
  const RequestDecoder* const decoder_;
  BatchScheduler<ActTask>* const scheduler_;
  const v1::ModelInfo model_info_;
  std::atomic<bool> draining_{false};
};

grpc::Status ToGrpcStatus(const absl::Status& status);

}  // namespace gcvla

#endif  // GCVLA_SERVER_POLICY_SERVICE_H_
