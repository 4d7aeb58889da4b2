#include "server/policy_service.h"

#include <memory>
#include <utility>

#include "absl/strings/str_cat.h"
#include "server/model_info.h"
#include "server/response_encoder.h"

namespace gcvla {
namespace {

absl::Time DeadlineOf(const grpc::CallbackServerContext* context) {
  const auto deadline = context->deadline();
  if (deadline == std::chrono::system_clock::time_point::max()) {
    return absl::InfiniteFuture();
  }
  return absl::FromChrono(deadline);
}

int64_t Micros(absl::Duration d) { return absl::ToInt64Microseconds(d); }

// One episode per stream, answered in order: read, act, write, read...
class StreamReactor
    : public grpc::ServerBidiReactor<v1::ActRequest, v1::ActResponse> {
 public:
  StreamReactor(PolicyService* service, grpc::CallbackServerContext* context)
      : service_(service), deadline_(DeadlineOf(context)) {
    StartRead(&request_);
  }

  void OnReadDone(bool ok) override {
    if (!ok) {  // the client closed its side: the episode is over
      Finish(grpc::Status::OK);
      return;
    }
    if (episode_id_.empty()) episode_id_ = request_.episode_id();
    if (request_.episode_id() != episode_id_) {
      Finish(grpc::Status(
          grpc::StatusCode::INVALID_ARGUMENT,
          absl::StrCat("episode_id: a stream carries one episode (\"",
                       episode_id_, "\"), got \"", request_.episode_id(),
                       "\"")));
      return;
    }
    service_->Submit(
        request_, &response_, deadline_, [this] { return cancelled_.load(); },
        [this](const grpc::Status& status) {
          if (status.ok()) {
            StartWrite(&response_);
          } else {
            Finish(status);
          }
        });
  }

  void OnWriteDone(bool ok) override {
    if (!ok) {
      Finish(grpc::Status(grpc::StatusCode::CANCELLED, "stream write failed"));
      return;
    }
    StartRead(&request_);
  }

  void OnCancel() override { cancelled_ = true; }
  void OnDone() override { delete this; }

 private:
  PolicyService* const service_;
  const absl::Time deadline_;
  std::string episode_id_;
  v1::ActRequest request_;
  v1::ActResponse response_;
  std::atomic<bool> cancelled_{false};
};

}  // namespace

grpc::Status ToGrpcStatus(const absl::Status& status) {
  return grpc::Status(static_cast<grpc::StatusCode>(status.code()),
                      std::string(status.message()));
}

PolicyService::PolicyService(const PolicyModel* model,
                             const RequestDecoder* decoder,
                             BatchScheduler<ActTask>* scheduler)
    : model_(model),
      decoder_(decoder),
      scheduler_(scheduler),
      model_info_(MakeModelInfo(model->config(), model->fingerprint(),
                                model->config().ToJson(), decoder->limits())) {}

grpc::ServerUnaryReactor* PolicyService::Act(
    grpc::CallbackServerContext* context, const v1::ActRequest* request,
    v1::ActResponse* response) {
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  Submit(
      *request, response, DeadlineOf(context),
      [context] { return context->IsCancelled(); },
      [reactor](const grpc::Status& status) { reactor->Finish(status); });
  return reactor;
}

grpc::ServerBidiReactor<v1::ActRequest, v1::ActResponse>*
PolicyService::StreamActions(grpc::CallbackServerContext* context) {
  return new StreamReactor(this, context);
}

grpc::ServerUnaryReactor* PolicyService::GetModelInfo(
    grpc::CallbackServerContext* context, const v1::GetModelInfoRequest*,
    v1::ModelInfo* info) {
  *info = model_info_;
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  reactor->Finish(grpc::Status::OK);
  return reactor;
}

void PolicyService::Submit(const v1::ActRequest& request,
                           v1::ActResponse* response, absl::Time deadline,
                           std::function<bool()> is_cancelled,
                           Completion done) {
  const absl::Time start = absl::Now();
  if (draining_) {
    done(grpc::Status(grpc::StatusCode::UNAVAILABLE,
                      "server is draining; retry on another replica"));
    return;
  }
  absl::StatusOr<DecodedRequest> decoded = decoder_->Decode(request);
  if (!decoded.ok()) {
    done(ToGrpcStatus(decoded.status()));
    return;
  }
  const absl::Duration preprocess = absl::Now() - start;
  const Priority priority =
      decoded->priority == 0 ? Priority::kHigh : Priority::kNormal;
  auto task = std::make_unique<ActTask>(
      std::move(*decoded), deadline, priority, std::move(is_cancelled),
      [this, start, preprocess, response, done](
          const ActTask& task, absl::StatusOr<ActResult> result,
          const BatchTiming& timing) {
        Respond(task, std::move(result), timing, start, preprocess, response,
                done);
      });
  if (absl::Status status = scheduler_->Schedule(&task); !status.ok()) {
    done(ToGrpcStatus(status));  // the task stayed with us, never queued
  }
}

void PolicyService::Respond(const ActTask& task,
                            absl::StatusOr<ActResult> result,
                            const BatchTiming& timing, absl::Time start,
                            absl::Duration preprocess,
                            v1::ActResponse* response,
                            const Completion& done) const {
  if (!result.ok()) {
    done(ToGrpcStatus(result.status()));
    return;
  }
  EncodeActResponse(*result, task.request(), model_->config(),
                    model_->fingerprint(), decoder_->codec(), response);
  v1::ServerTiming* t = response->mutable_timing();
  t->set_queue_us(Micros(timing.batch_start - task.enqueue_time()));
  t->set_preprocess_us(Micros(preprocess));
  t->set_compute_us(Micros(timing.compute));
  t->set_batch_size(timing.batch_size);
  t->set_total_us(Micros(absl::Now() - start));
  done(grpc::Status::OK);
}

}  // namespace gcvla
