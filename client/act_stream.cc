#include "client/act_stream.h"

#include <utility>

#include "absl/strings/str_cat.h"
#include "client/grpc_status.h"

namespace gcvla::client {

ActStream::ActStream(v1::PolicyService::StubInterface* stub)
    : call_(stub->StreamActions(&context_)) {}

ActStream::~ActStream() {
  if (!finished_) {
    context_.TryCancel();
    FinishCall().IgnoreError();
  }
}

absl::StatusOr<v1::ActResponse> ActStream::Act(const v1::ActRequest& request) {
  if (finished_) {
    return absl::FailedPreconditionError(
        absl::StrCat("stream already ended: ", final_status_.ToString()));
  }
  // A failed Write or Read means the server ended the call; its status
  // (not a generic "stream broken") is what the caller needs.
  v1::ActResponse response;
  if (!call_->Write(request) || !call_->Read(&response)) {
    absl::Status status = FinishCall();
    if (status.ok()) {
      return absl::InternalError(
          "server ended the stream without answering the request");
    }
    return status;
  }
  return response;
}

absl::Status ActStream::Finish() {
  if (finished_) return final_status_;
  call_->WritesDone();
  return FinishCall();
}

absl::Status ActStream::FinishCall() {
  final_status_ = ToAbslStatus(call_->Finish());
  finished_ = true;
  return final_status_;
}

}  // namespace gcvla::client
