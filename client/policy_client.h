#ifndef GCVLA_CLIENT_POLICY_CLIENT_H_
#define GCVLA_CLIENT_POLICY_CLIENT_H_

#include <grpcpp/channel.h>

#include <cstdint>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "client/act_stream.h"
#include "gcvla/v1/policy.grpc.pb.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::client {

// A blocking client of one gcvla.v1.PolicyService, over plaintext, TLS or
// mTLS, with an optional bearer token on every call. Owns the channel and
// the stub; reads the credential files once, in Create(). Thread-safe:
// calls from any number of threads share the channel; each call gets its
// own context and deadline.
// Every failure is the server's (or gRPC's) status with the same code and
// message, as an absl::Status.
class PolicyClient {
 public:
  struct Options {
    // host:port of the server; any target grpc::CreateChannel accepts.
    std::string address = "127.0.0.1:50051";
    // Deadline of each unary call (Act, GetModelInfo, one health check);
    // must be > 0. Streams have no deadline (an episode may run for hours).
    int64_t timeout_ms = 5000;
    // Largest response the channel accepts, in bytes; must be > 0. FULL
    // diagnostics of a large package can exceed gRPC's 4 MiB default.
    int max_message_bytes = 64 << 20;

    // Security (docs/SECURITY.md). PEM CA bundle that signed the server's
    // certificate; set: TLS, and the address's host name or IP must be in
    // that certificate. Empty: plaintext.
    std::string tls_ca_file;
    // PEM client certificate chain and its key, for a server that requires
    // mTLS; both or neither, and only with tls_ca_file.
    std::string tls_cert_file;
    std::string tls_key_file;
    // Bearer token sent as `authorization: Bearer <token>` on every call,
    // given as the token or as a file holding only it (at most one of the
    // two; a file keeps it out of `ps`). Without tls_ca_file a token is sent
    // only to a loopback address (gRPC local credentials check the peer);
    // elsewhere Create() refuses, as anyone on the path could read it.
    std::string auth_token;
    std::string auth_token_file;
  };

  // Validates `options` (quoting the bad value, naming the field and path of
  // a credential file that cannot be read) and opens the channel. Does not
  // wait for the server: see WaitForServing().
  static absl::StatusOr<std::unique_ptr<PolicyClient>> Create(
      const Options& options);

  // One replan, with the per-call deadline.
  absl::StatusOr<v1::ActResponse> Act(const v1::ActRequest& request);

  absl::StatusOr<v1::ModelInfo> GetModelInfo();

  // Polls grpc.health.v1.Health/Check (overall service, "") until the server
  // answers SERVING. DEADLINE_EXCEEDED after `max_wait`, quoting the last
  // answer; UNIMPLEMENTED at once if the server has no health service.
  absl::Status WaitForServing(absl::Duration max_wait);

  // Opens a StreamActions call: one episode per stream. Never fails here;
  // a broken connection shows up in the first ActStream::Act().
  std::unique_ptr<ActStream> OpenStream();

  const Options& options() const { return options_; }

 private:
  PolicyClient(const Options& options, std::shared_ptr<grpc::Channel> channel);

  // One health check; its result is the SERVING status or why not.
  absl::Status CheckHealthOnce(absl::Time deadline);

  const Options options_;
  const std::shared_ptr<grpc::Channel> channel_;
  const std::unique_ptr<v1::PolicyService::Stub> stub_;
};

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_POLICY_CLIENT_H_
