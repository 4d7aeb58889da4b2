// AuthTokens: the bearer tokens a server accepts, the roles each grants and
// the tenant (name and fair-share weight) each belongs to, read once from a
// token file at start-up. Holds only the sha256 digest of each token, never
// the token itself. Lookups compare the presented token's digest with every
// entry (CRYPTO_memcmp, no early exit), so the time taken shows neither
// which entry matched, nor how much of one did, nor any token's length.
// Immutable after Parse(); safe from any thread.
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

// Who made a call, once authenticated. Without a token file every call is
// this default: every role, tenant "default", weight 1.
struct Caller {
  RoleSet roles = kAllRoles;
  std::string tenant = "default";
  double weight = 1.0;
};

class AuthTokens {
 public:
  // A tenant the token file names: the tokens that share it are one client
  // for fair shares, log budgets and the rollout log's ownership.
  struct Tenant {
    std::string name;
    double weight;
  };

  // Shortest token accepted, in characters: `openssl rand -hex 32` gives 64.
  static constexpr size_t kMinTokenChars = 16;

  // Longest tenant name, in characters.
  static constexpr size_t kMaxTenantChars = 64;
  // Largest weight= accepted: a weight is a share relative to the others,
  // so more range only lets one typo starve every other tenant.
  static constexpr double kMaxWeight = 1000;
  // Characters of the digest named tenant: the first 8 hex digits of the
  // token's sha256, lower case.
  static constexpr size_t kDigestTenantChars = 8;

  // `text` is a token file, one token per line:
  //   <token> <role>[,<role>...] [tenant=NAME] [weight=W]
  // roles from client, priority, admin; blank lines and lines starting with
  // '#' are skipped. A token is RFC 6750 b64token characters
  // (A-Z a-z 0-9 - . _ ~ + /, then '=' padding), at least kMinTokenChars.
  // NAME is 1..kMaxTenantChars of A-Z a-z 0-9 _ . -; a token without
  // tenant= is its own tenant, named by the first kDigestTenantChars hex
  // digits of its sha256. W is a finite number in (0, kMaxWeight]. A
  // tenant's weight is the one its lines give: several lines may give it
  // (all the same) or one line only (the others take it); none gives 1.
  // Refuses (INVALID_ARGUMENT) the first bad line as "<source>:<line>: ..."
  // naming the field and never quoting the token: a repeated token, an
  // unknown key, a field without '=', a repeated key, a bad weight or
  // name, a tenant given two different weights, a tenant name that is
  // another token's digest name, and a file with no token.
  static absl::StatusOr<AuthTokens> Parse(absl::string_view text,
                                          absl::string_view source);
  // Parse() on the file at `path` (`path` is the source); NOT_FOUND when it
  // cannot be read.
  static absl::StatusOr<AuthTokens> ReadFile(const std::string& path);

  // The roles `token` grants; kNoRoles when it is not in the file.
  RoleSet RolesOf(absl::string_view token) const;

  // The caller named by the value of a call's `authorization` metadata
  // ("Bearer <token>", scheme case-insensitive): its token's roles and
  // tenant. UNAUTHENTICATED when it is absent, not a bearer credential, or
  // an unknown token; the message starts with "authorization:" and never
  // quotes the token.
  absl::StatusOr<Caller> Authenticate(
      std::optional<absl::string_view> authorization) const;

  // Every tenant the file names (digest named ones too), in the order of
  // their first line, each once.
  const std::vector<Tenant>& tenants() const { return tenants_; }

  size_t size() const { return entries_.size(); }

 private:
  using Digest = std::array<uint8_t, 32>;
  struct Entry {
    Digest digest;
    RoleSet roles = kNoRoles;
    uint32_t tenant = 0;  // index into tenants_
  };

  AuthTokens() = default;

  // The entry `token` names, by a scan of every entry; null when none.
  const Entry* Find(absl::string_view token) const;

  std::vector<Entry> entries_;
  std::vector<Tenant> tenants_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_AUTH_TOKENS_H_
