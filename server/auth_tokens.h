// AuthTokens: the bearer tokens a server accepts and the roles each grants,
// read once from a token file at start-up. Holds only the sha256 digest of
// each token, never the token itself. Lookups compare the presented token's
// digest with every entry (CRYPTO_memcmp, no early exit), so the time taken
// shows neither which entry matched, nor how much of one did, nor any
// token's length. Immutable after Parse(); safe from any thread.
#ifndef GCVLA_SERVER_AUTH_TOKENS_H_
#define GCVLA_SERVER_AUTH_TOKENS_H_

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

// What a token lets its holder do. One bit each, so a RoleSet holds several.
enum class Role : uint32_t {
  kClient = 1u << 0,    // every call but ReloadModels
  kPriority = 1u << 1,  // requests with PRIORITY_HIGH (with kClient)
  kAdmin = 1u << 2,     // ReloadModels (alone: it needs no kClient)
};
using RoleSet = uint32_t;
inline constexpr RoleSet kNoRoles = 0;
inline constexpr RoleSet kAllRoles = 0x7;
constexpr bool HasRole(RoleSet roles, Role role) {
  return (roles & static_cast<uint32_t>(role)) != 0;
}

class AuthTokens {
 public:
  // Shortest token accepted, in characters: `openssl rand -hex 32` gives 64.
  static constexpr size_t kMinTokenChars = 16;

  // `text` is a token file: one `<token> <role>[,<role>...]` per line,
  // roles from client, priority, admin; blank lines and lines starting with
  // '#' are skipped. A token is RFC 6750 b64token characters
  // (A-Z a-z 0-9 - . _ ~ + /, then '=' padding), at least kMinTokenChars.
  // Refuses (INVALID_ARGUMENT) the first bad line as "<source>:<line>: ..."
  // without quoting the token, a repeated token, and a file with no token.
  static absl::StatusOr<AuthTokens> Parse(absl::string_view text,
                                          absl::string_view source);
  // Parse() on the file at `path` (`path` is the source); NOT_FOUND when it
  // cannot be read.
  static absl::StatusOr<AuthTokens> ReadFile(const std::string& path);

  // The roles `token` grants; kNoRoles when it is not in the file.
  RoleSet RolesOf(absl::string_view token) const;

  // The roles granted by the value of a call's `authorization` metadata
  // ("Bearer <token>", scheme case-insensitive). UNAUTHENTICATED when it is
  // absent, not a bearer credential, or an unknown token; the message starts
  // with "authorization:" and never quotes the token.
  absl::StatusOr<RoleSet> Authenticate(
      std::optional<absl::string_view> authorization) const;

  size_t size() const { return entries_.size(); }

 private:
  using Digest = std::array<uint8_t, 32>;
  struct Entry {
    Digest digest;
    RoleSet roles = kNoRoles;
  };

  AuthTokens() = default;

  std::vector<Entry> entries_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_AUTH_TOKENS_H_
