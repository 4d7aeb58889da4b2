// ServerSecurity: what gcvla_server's security flags name (SecurityOptions:
// TLS files, bearer tokens, episode-state keys, reflection), read and
// checked once at start-up into the values the rooms use: the port's
// credentials, the tokens PolicyService checks, the keys that sign
// EpisodeStates (docs/SECURITY.md). Immutable once loaded; safe to read from
// any thread.
#ifndef GCVLA_SERVER_SERVER_SECURITY_H_
#define GCVLA_SERVER_SERVER_SECURITY_H_

#include <grpcpp/security/server_credentials.h>

#include <memory>
#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "server/auth_tokens.h"
#include "server/episode_state_keys.h"
#include "server/server_credentials.h"
#include "server/transport_authenticator.h"

namespace gcvla {

struct SecurityOptions {
  // PEM certificate chain and key, both or neither (neither: plaintext);
  // with tls_client_ca_file too, clients must present a certificate that CA
  // signed (mTLS).
  TlsFiles tls;
  // One `<token> <roles> [tenant=NAME] [weight=W]` per line
  // (server/auth_tokens.h); set, every gcvla.v1.PolicyService call needs a
  // bearer token. Health, and reflection when on, need none.
  std::string auth_token_file;
  // One hex HMAC-SHA256 key per line (server/episode_state_keys.h): the
  // first signs EpisodeStates, all verify. Empty: states carry a sha256
  // checksum only, so a client may edit its own (docs/SECURITY.md).
  std::string state_key_file;
  // gRPC server reflection; unset: on without auth_token_file, off with
  // it (reflection lists every method to anyone who can connect).
  std::optional<bool> reflection;

  bool reflection_enabled() const {
    return reflection.value_or(auth_token_file.empty());
  }
};

struct ServerSecurity {
  std::shared_ptr<grpc::ServerCredentials> credentials;
  std::shared_ptr<const AuthTokens> auth_tokens;  // null: no tokens
  // With tokens: checks them at the port, before any message is parsed;
  // its refusal observer is set before the server starts.
  std::shared_ptr<TransportAuthenticator> transport_authenticator;
  EpisodeStateKeys state_keys;  // empty: checksums only
  bool reflection = false;

  // Reads every file `options` names; a bad one fails naming the option
  // (auth_token_file, state_key_file, tls_*) and the path.
  static absl::StatusOr<ServerSecurity> Load(const SecurityOptions& options);
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_SERVER_SECURITY_H_
