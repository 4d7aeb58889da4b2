#include "server/server_security.h"

#include <utility>

#include "absl/strings/str_cat.h"

namespace gcvla {
namespace {

absl::Status Named(const char* option, const absl::Status& status) {
  return absl::Status(status.code(),
                      absl::StrCat(option, " ", status.message()));
}

}  // namespace

absl::StatusOr<ServerSecurity> ServerSecurity::Load(
    const SecurityOptions& options) {
  ServerSecurity security;
  if (!options.auth_token_file.empty()) {
    absl::StatusOr<AuthTokens> tokens =
        AuthTokens::ReadFile(options.auth_token_file);
    if (!tokens.ok()) return Named("auth_token_file", tokens.status());
    security.auth_tokens =
        std::make_shared<const AuthTokens>(*std::move(tokens));
    security.transport_authenticator =
        std::make_shared<TransportAuthenticator>(security.auth_tokens);
  }
  absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> credentials =
      MakeServerCredentials(options.tls, security.transport_authenticator);
  if (!credentials.ok()) return credentials.status();
  security.credentials = *std::move(credentials);
  if (!options.state_key_file.empty()) {
    absl::StatusOr<EpisodeStateKeys> keys =
        EpisodeStateKeys::ReadFile(options.state_key_file);
    if (!keys.ok()) return Named("state_key_file", keys.status());
    security.state_keys = *std::move(keys);
  }
  security.reflection = options.reflection_enabled();
  return security;
}

}  // namespace gcvla
