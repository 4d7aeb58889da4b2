// TransportAuthenticator: checks the bearer token of every
// gcvla.v1.PolicyService call inside gRPC's server auth filter, from the
// call's initial metadata alone, before the call is matched to a handler and
// so before any of its messages is deserialized (a 4 MiB ActRequest of two
// million empty images parses into ~200 MiB: issue 28 item 3). A refused call
// is answered UNAUTHENTICATED with AuthTokens' message and handed to the
// refusal observer (counted and logged as PolicyService answers are); roles
// (PERMISSION_DENIED) stay PolicyService's, which checks the token again.
// Other services (health, reflection) pass untouched. Installed on the port's
// core credentials by MakeServerCredentials. Thread-safety: Check() and the
// observer run on gRPC's transport threads, concurrently;
// SetRefusalObserver() only before the server starts.
#ifndef GCVLA_SERVER_TRANSPORT_AUTHENTICATOR_H_
#define GCVLA_SERVER_TRANSPORT_AUTHENTICATOR_H_

#include <grpc/grpc_security.h>

#include <functional>
#include <memory>
#include <optional>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "server/auth_tokens.h"
#include "server/server_metrics.h"

namespace gcvla {

class TransportAuthenticator {
 public:
  // Called once per refused call, with the method it named.
  using RefusalObserver =
      std::function<void(Rpc rpc, const absl::Status& refused)>;

  explicit TransportAuthenticator(std::shared_ptr<const AuthTokens> tokens);

  void SetRefusalObserver(RefusalObserver observer) {
    observer_ = std::move(observer);
  }

  // The verdict on a call of `path` ("/gcvla.v1.PolicyService/Act") that
  // carries `authorization` (nullopt: no such metadata): OK for a path
  // outside gcvla.v1.PolicyService or a known token, else AuthTokens'
  // UNAUTHENTICATED. Reports a refusal to the observer.
  absl::Status Check(absl::string_view path,
                     std::optional<absl::string_view> authorization) const;

  // Makes `authenticator` the auth metadata processor of `credentials`
  // (core credentials, plaintext or TLS, not yet bound to a port); the
  // credentials keep it alive.
  static void InstallOn(std::shared_ptr<TransportAuthenticator> authenticator,
                        grpc_server_credentials* credentials);

 private:
  // grpc_auth_metadata_processor::process: decides at once, on the calling
  // transport thread.
  static void Process(void* state, grpc_auth_context* context,
                      const grpc_metadata* md, size_t num_md,
                      grpc_process_auth_metadata_done_cb done, void* user_data);

  const std::shared_ptr<const AuthTokens> tokens_;
  RefusalObserver observer_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_TRANSPORT_AUTHENTICATOR_H_
