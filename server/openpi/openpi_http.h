// The plain-HTTP side of the openpi port: the answer to a request that is
// not a websocket upgrade (GET /healthz 200 "ok\n" while serving, else
// 503; GET / 426; anything else 404), the refusal of an upgrade (401, 403,
// 503) and the upgrade's authentication (header `Authorization: Api-Key
// <token>` or `Bearer <token>`, against the server's AuthTokens, with the
// client role gRPC calls need). Stateless.
#ifndef GCVLA_SERVER_OPENPI_OPENPI_HTTP_H_
#define GCVLA_SERVER_OPENPI_OPENPI_HTTP_H_

#include <boost/beast/http.hpp>
#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "server/auth_tokens.h"

namespace gcvla::openpi {

using HttpRequest =
    boost::beast::http::request<boost::beast::http::string_body>;
using HttpResponse =
    boost::beast::http::response<boost::beast::http::string_body>;

// The caller of an upgrade; every role and tenant "default" without
// tokens. UNAUTHENTICATED (missing, not Api-Key/Bearer, unknown token) or
// PERMISSION_DENIED (no client role); the message never quotes the token.
absl::StatusOr<Caller> AuthenticateUpgrade(
    const AuthTokens* tokens, std::optional<absl::string_view> authorization);

// What a request that is no websocket upgrade gets.
HttpResponse PlainHttpAnswer(const HttpRequest& request, bool serving);

// `status` with a text body ("<text>\n"), Connection: close.
HttpResponse TextResponse(boost::beast::http::status status, unsigned version,
                          absl::string_view text);

}  // namespace gcvla::openpi

#endif  // GCVLA_SERVER_OPENPI_OPENPI_HTTP_H_
