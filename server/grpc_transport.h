// The gRPC listening side of gcvla_server: TransportOptions (the port and
// the per-connection limits, as gcvla_server's flags name them) and
// StartGrpcServer, which builds and starts the grpc::Server with them, the
// transport's memory quota, the keepalive policy, the standard health service
// and, when asked for, reflection. Stateless; call from one thread at start-up.
#ifndef GCVLA_SERVER_GRPC_TRANSPORT_H_
#define GCVLA_SERVER_GRPC_TRANSPORT_H_

#include <grpcpp/grpcpp.h>

#include <cstdint>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace gcvla {

struct TransportOptions {
  // host:port; port 0 picks a free one (StartGrpcServer reports it).
  std::string listen_address = "127.0.0.1:50051";
  // Largest request or response message, in bytes; at least 1. Three
  // 224x224 JPEGs are ~50 KB, three raw 640x480 RGB8 frames 2.8 MB.
  int max_message_bytes = 4 << 20;
  // Concurrent calls (streams) one HTTP/2 connection may carry; at least 1.
  int max_concurrent_streams = 64;
  // A connection without calls for this long is closed; at least 1.
  int64_t max_connection_idle_ms = 5 * 60 * 1000;
  // Connections are closed (GOAWAY) this old, after
  // max_connection_age_grace_ms for their calls to finish, so clients
  // spread over replicas again; 0: never. Both at least 0.
  int64_t max_connection_age_ms = 60 * 60 * 1000;
  int64_t max_connection_age_grace_ms = 5 * 60 * 1000;
  // Most memory gRPC's transport may hold for all connections together
  // (grpc::ResourceQuota): read and write buffers, messages received and
  // not yet parsed. Past it gRPC sheds load: it resets streams
  // (RESOURCE_EXHAUSTED at the client) and closes connections
  // (UNAVAILABLE), both of which the clients retry. A soft bound on gRPC's
  // buffers, not on the process: a message already parsed is outside it
  // (docs/SECURITY.md). At least 1 MiB.
  int64_t memory_quota_bytes = int64_t{256} << 20;

  // INVALID_ARGUMENT naming the first field out of range and its value.
  absl::Status Validate() const;
};

// A started server and the port it listens on.
struct GrpcServer {
  std::unique_ptr<grpc::Server> server;
  int port = 0;
};

// Builds and starts a server for `service` (not owned; must outlive it)
// on `options.listen_address` with `credentials`. UNAVAILABLE naming the
// address when it cannot listen (a taken port is refused, not shared).
absl::StatusOr<GrpcServer> StartGrpcServer(
    const TransportOptions& options,
    std::shared_ptr<grpc::ServerCredentials> credentials, bool reflection,
    grpc::Service* service);

}  // namespace gcvla

#endif  // GCVLA_SERVER_GRPC_TRANSPORT_H_
