#ifndef GCVLA_CLIENT_GRPC_STATUS_H_
#define GCVLA_CLIENT_GRPC_STATUS_H_

#include <grpcpp/support/status.h>

#include "absl/status/status.h"

namespace gcvla::client {

// The gRPC status as an absl::Status: same code (the enums share values),
// the server's message verbatim.
inline absl::Status ToAbslStatus(const grpc::Status& status) {
  if (status.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()),
                      status.error_message());
}

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_GRPC_STATUS_H_
