#include "server/auth_tokens.h"

#include <openssl/crypto.h>
#include <openssl/sha.h>

#include <utility>

#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "server/read_file.h"

namespace gcvla {
namespace {

struct RoleName {
  const char* name;
  Role role;
};
constexpr RoleName kRoleNames[] = {
    {"client", Role::kClient},
    {"priority", Role::kPriority},
    {"admin", Role::kAdmin},
};
constexpr char kRoleList[] = "client, priority, admin";
constexpr char kLineFormat[] = "`<token> <role>[,<role>...]`";

// RFC 6750 b64token: 1*( ALPHA / DIGIT / "-" / "." / "_" / "~" / "+" / "/" )
// *"=".
bool IsBearerToken(absl::string_view token) {
  size_t i = 0;
  while (i < token.size() &&
         (absl::ascii_isalnum(token[i]) || token[i] == '-' || token[i] == '.' ||
          token[i] == '_' || token[i] == '~' || token[i] == '+' ||
          token[i] == '/')) {
    ++i;
  }
  if (i == 0) return false;
  while (i < token.size() && token[i] == '=') ++i;
  return i == token.size();
}

absl::StatusOr<RoleSet> ParseRoles(absl::string_view field) {
  RoleSet roles = kNoRoles;
  for (absl::string_view name : absl::StrSplit(field, ',')) {
    bool known = false;
    for (const RoleName& row : kRoleNames) {
      if (name == row.name) {
        roles |= static_cast<uint32_t>(row.role);
        known = true;
      }
    }
    if (!known) {
      return absl::InvalidArgumentError(
          absl::StrCat("unknown role \"", absl::CHexEscape(name),
                       "\"; roles are ", kRoleList));
    }
  }
  return roles;
}

}  // namespace

absl::StatusOr<AuthTokens> AuthTokens::Parse(absl::string_view text,
                                             absl::string_view source) {
  AuthTokens tokens;
  std::vector<int> line_of_entry;
  int line_number = 0;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    ++line_number;
    line = absl::StripAsciiWhitespace(line);
    if (line.empty() || line.front() == '#') continue;
    auto refuse = [&](absl::string_view why) {
      return absl::InvalidArgumentError(
          absl::StrCat(source, ":", line_number, ": ", why));
    };
    const std::vector<absl::string_view> fields =
        absl::StrSplit(line, absl::ByAnyChar(" \t"), absl::SkipEmpty());
    if (fields.size() != 2) {
      return refuse(absl::StrCat("expected ", kLineFormat, ", got ",
                                 fields.size(), " fields"));
    }
    const absl::string_view token = fields[0];
    if (!IsBearerToken(token)) {
      return refuse(
          "the token has a character outside A-Z a-z 0-9 - . _ ~ + / (and "
          "trailing =)");
    }
    if (token.size() < kMinTokenChars) {
      return refuse(absl::StrCat("the token has ", token.size(),
                                 " characters, fewer than ", kMinTokenChars,
                                 " (`openssl rand -hex 32` makes one)"));
    }
    absl::StatusOr<RoleSet> roles = ParseRoles(fields[1]);
    if (!roles.ok()) return refuse(roles.status().message());
    Entry entry;
    SHA256(reinterpret_cast<const unsigned char*>(token.data()), token.size(),
           entry.digest.data());
    entry.roles = *roles;
    for (size_t i = 0; i < tokens.entries_.size(); ++i) {
      if (tokens.entries_[i].digest == entry.digest) {
        return refuse(absl::StrCat("the same token as line ", line_of_entry[i],
                                   "; give each token one line"));
      }
    }
    tokens.entries_.push_back(entry);
    line_of_entry.push_back(line_number);
  }
  if (tokens.entries_.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(
        source, ": no tokens, so every call would be refused; write one ",
        kLineFormat, " per line"));
  }
  return tokens;
}

absl::StatusOr<AuthTokens> AuthTokens::ReadFile(const std::string& path) {
  absl::StatusOr<std::string> text = ReadSecretFile(path, "bearer tokens");
  if (!text.ok()) return text.status();
  return Parse(*text, path);
}

RoleSet AuthTokens::RolesOf(absl::string_view token) const {
  Digest digest;
  SHA256(reinterpret_cast<const unsigned char*>(token.data()), token.size(),
         digest.data());
  RoleSet roles = kNoRoles;
  for (const Entry& entry : entries_) {
    // All ones when equal, else zero; every entry is compared either way.
    const uint32_t match =
        0u -
        static_cast<uint32_t>(CRYPTO_memcmp(digest.data(), entry.digest.data(),
                                            digest.size()) == 0);
    roles |= entry.roles & match;
  }
  return roles;
}

absl::StatusOr<RoleSet> AuthTokens::Authenticate(
    std::optional<absl::string_view> authorization) const {
  if (!authorization.has_value()) {
    return absl::UnauthenticatedError(
        "authorization: missing; send metadata `authorization: Bearer "
        "<token>`");
  }
  constexpr absl::string_view kScheme = "bearer ";
  absl::string_view value = absl::StripAsciiWhitespace(*authorization);
  if (!absl::StartsWithIgnoreCase(value, kScheme)) {
    return absl::UnauthenticatedError(
        "authorization: not a bearer token; expected `Bearer <token>`");
  }
  value = absl::StripLeadingAsciiWhitespace(value.substr(kScheme.size()));
  const RoleSet roles = RolesOf(value);
  if (roles == kNoRoles) {
    return absl::UnauthenticatedError("authorization: unknown bearer token");
  }
  return roles;
}

}  // namespace gcvla
