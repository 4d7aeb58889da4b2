#ifndef GCVLA_CLIENT_ACT_STREAM_H_
#define GCVLA_CLIENT_ACT_STREAM_H_

#include <grpcpp/client_context.h>
#include <grpcpp/support/sync_stream.h>

#include <memory>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "gcvla/v1/policy.grpc.pb.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::client {

// One open StreamActions call (one episode), driven in lock step: each Act()
// writes one request and blocks for its answer. Owns the call's context.
// One thread at a time. Once the call has ended (first error, or Finish())
// it stays ended: later calls return FAILED_PRECONDITION naming why.
// Destroying an unfinished stream cancels the call.
class ActStream {
 public:
  // Starts the call on `stub`, which must outlive this stream.
  explicit ActStream(v1::PolicyService::StubInterface* stub);
  ~ActStream();

  ActStream(const ActStream&) = delete;
  ActStream& operator=(const ActStream&) = delete;

  // Writes `request` and reads its response. On failure the call is over and
  // this returns the server's status (code and message).
  absl::StatusOr<v1::ActResponse> Act(const v1::ActRequest& request);

  // Half-closes and returns the call's final status (OK after a clean
  // episode). Idempotent: later calls return the same status.
  absl::Status Finish();

  bool finished() const { return finished_; }

 private:
  // Ends the call (the server's status, or the cancellation) and records it.
  absl::Status FinishCall();

  grpc::ClientContext context_;
  std::unique_ptr<
      grpc::ClientReaderWriterInterface<v1::ActRequest, v1::ActResponse>>
      call_;
  bool finished_ = false;
  absl::Status final_status_;
};

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_ACT_STREAM_H_
