#include "server/openpi/openpi_http.h"

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace gcvla::openpi {

namespace http = boost::beast::http;

absl::StatusOr<Caller> AuthenticateUpgrade(
    const AuthTokens* tokens, std::optional<absl::string_view> authorization) {
  if (tokens == nullptr) return Caller{};
  if (!authorization.has_value()) {
    return absl::UnauthenticatedError(
        "authorization: missing; send the header `Authorization: Api-Key "
        "<token>`");
  }
  absl::string_view value = absl::StripAsciiWhitespace(*authorization);
  std::optional<std::string> bearer;
  for (absl::string_view scheme : {"api-key ", "bearer "}) {
    if (value.size() > scheme.size() &&
        absl::StartsWithIgnoreCase(value, scheme)) {
      bearer = absl::StrCat("Bearer ", absl::StripLeadingAsciiWhitespace(
                                           value.substr(scheme.size())));
    }
  }
  if (!bearer.has_value()) {
    return absl::UnauthenticatedError(
        "authorization: expected `Api-Key <token>` or `Bearer <token>`");
  }
  absl::StatusOr<Caller> caller = tokens->Authenticate(*bearer);
  if (!caller.ok()) return caller.status();
  if (!HasRole(caller->roles, Role::kClient)) {
    return absl::PermissionDeniedError(
        "authorization: the token lacks the client role, which the openpi "
        "websocket needs");
  }
  return caller;
}

HttpResponse TextResponse(http::status status, unsigned version,
                          absl::string_view text) {
  HttpResponse response(status, version);
  response.set(http::field::server, "gcvla-serve");
  response.set(http::field::content_type, "text/plain; charset=utf-8");
  response.keep_alive(false);
  response.body() = absl::StrCat(text, "\n");
  response.prepare_payload();
  return response;
}

HttpResponse PlainHttpAnswer(const HttpRequest& request, bool serving) {
  const absl::string_view target(request.target().data(),
                                 request.target().size());
  const bool get = request.method() == http::verb::get;
  if (get && target == "/healthz") {
    return TextResponse(
        serving ? http::status::ok : http::status::service_unavailable,
        request.version(), serving ? "ok" : "not serving");
  }
  if (get && target == "/") {
    HttpResponse response = TextResponse(
        http::status::upgrade_required, request.version(),
        "this is an openpi websocket policy server: connect with a "
        "websocket client (openpi_client.websocket_client_policy)");
    response.set(http::field::upgrade, "websocket");
    return response;
  }
  return TextResponse(http::status::not_found, request.version(),
                      "not found: this port serves the openpi websocket at / "
                      "and GET /healthz");
}

}  // namespace gcvla::openpi
