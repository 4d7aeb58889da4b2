#ifndef GCVLA_CLIENT_POLICY_CLIENT_H_
#define GCVLA_CLIENT_POLICY_CLIENT_H_

#include <grpcpp/channel.h>

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "client/act_stream.h"
#include "client/channel_target.h"
#include "client/retry_policy.h"
#include "gcvla/v1/policy.grpc.pb.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::client {

// A blocking client of gcvla.v1.PolicyService: one server, a proxy, or
// several replicas balanced round robin (channel_target.h), over plaintext,
// TLS or mTLS, with an optional bearer token on every call. Owns the channel
// and the stub; reads the credential files once, in Create(). Thread-safe:
// calls from any number of threads share the channel; each call gets its
// own context and deadline.
// Unary calls that fail UNAVAILABLE or RESOURCE_EXHAUSTED are tried again
// under `retry`, within the call's deadline: on a balanced channel the retry
// goes to the next replica, so a replica killed mid-call costs the episode
// nothing (Episode retries its stream steps the same way).
// Every failure is the server's (or gRPC's) status with the same code and
// message, as an absl::Status.
class PolicyClient {
 public:
  struct Options {
    // host:port of the server; or several replicas: "ip:port,ip:port,..."
    // or a target with a scheme ("dns:///name:port", "ipv4:a:1,b:2"); the
    // rules are ParseAddress's (channel_target.h).
    std::string address = "127.0.0.1:50051";
    // Deadline of each unary call, retries included (Act, GetModelInfo, one
    // health check); must be > 0. A stream step has no deadline (an episode
    // may run for hours), but its retries stop once this much has passed.
    int64_t timeout_ms = 5000;
    // Retries of UNAVAILABLE and RESOURCE_EXHAUSTED; max_attempts = 1
    // turns them off.
    RetryPolicy retry;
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
    // Which served model (docs/MODELS.md) GetModelInfo and every Episode
    // step name; unset: the server's default model.
    v1::ModelSpec model;
    // The priority every Episode step asks for; PRIORITY_HIGH needs a token
    // with the priority role on a server that checks tokens.
    v1::Priority priority = v1::PRIORITY_UNSPECIFIED;
  };

  // Validates `options` (quoting the bad value, naming the field and path of
  // a credential file that cannot be read) and opens the channel. Does not
  // wait for the server: see WaitForServing().
  static absl::StatusOr<std::unique_ptr<PolicyClient>> Create(
      const Options& options);

  // "name" or "name:version" (version >= 1) as a ModelSpec;
  // INVALID_ARGUMENT quoting `text` otherwise.
  static absl::StatusOr<v1::ModelSpec> ParseModelSpec(absl::string_view text);

  // One replan, with the per-call deadline and retries.
  absl::StatusOr<v1::ActResponse> Act(const v1::ActRequest& request);

  absl::StatusOr<v1::ModelInfo> GetModelInfo();

  // Labels a finished episode in the server's Stage-4 rollout log
  // (gcvla_server --rollout_log_dir); FAILED_PRECONDITION from a server
  // that writes none. With the per-call deadline and retries.
  absl::Status ReportOutcome(const std::string& episode_id, bool success);

  // Polls grpc.health.v1.Health/Check (overall service, "") until the server
  // answers SERVING. DEADLINE_EXCEEDED after `max_wait`, quoting the last
  // answer; UNIMPLEMENTED at once if the server has no health service.
  absl::Status WaitForServing(absl::Duration max_wait);

  // Opens a StreamActions call: one episode per stream. Never fails here;
  // a broken connection shows up in the first ActStream::Act().
  std::unique_ptr<ActStream> OpenStream();

  const Options& options() const { return options_; }
  // What options().address became on the channel.
  const ChannelTarget& target() const { return target_; }

  // Tries made after a first one failed, over every call so far (Episode's
  // stream steps included).
  int64_t retries() const { return retries_.load(); }
  void CountRetries(int n) { retries_.fetch_add(n); }

 private:
  PolicyClient(const Options& options, ChannelTarget target,
               std::shared_ptr<grpc::Channel> channel);

  // One unary call under the per-call deadline and the retry policy; `rpc`
  // makes one try with the context it is given.
  template <typename Response>
  absl::StatusOr<Response> CallUnary(
      const std::function<grpc::Status(grpc::ClientContext*, Response*)>& rpc);

  // One health check; its result is the SERVING status or why not.
  absl::Status CheckHealthOnce(absl::Time deadline);

  const Options options_;
  const ChannelTarget target_;
  const std::shared_ptr<grpc::Channel> channel_;
  const std::unique_ptr<v1::PolicyService::Stub> stub_;
  std::atomic<int64_t> retries_{0};
};

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_POLICY_CLIENT_H_
