#include "server/auth_tokens.h"

#include <openssl/crypto.h>
#include <openssl/sha.h>

#include <algorithm>
#include <cmath>
#include <utility>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "absl/types/span.h"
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
constexpr char kLineFormat[] =
    "`<token> <role>[,<role>...] [tenant=NAME] [weight=W]`";
constexpr char kNameChars[] = "A-Z a-z 0-9 _ . -";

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
      // Quoted only when it cannot hold a token: shorter than any token and
      // printable as it is (an escape such as \x9a adds token characters).
      const bool quotable = name.size() < AuthTokens::kMinTokenChars &&
                            std::all_of(name.begin(), name.end(), [](char c) {
                              return c >= 0x20 && c < 0x7f;
                            });
      return absl::InvalidArgumentError(absl::StrCat(
          "unknown role ",
          quotable ? absl::StrCat("\"", absl::CHexEscape(name), "\"")
                   : absl::StrCat("of ", name.size(),
                                  " bytes (not quoted: it may hold a secret)"),
          "; roles are ", kRoleList));
    }
  }
  return roles;
}

bool IsNameChar(char c) {
  return absl::ascii_isalnum(c) || c == '_' || c == '.' || c == '-';
}

absl::Status CheckTenantName(absl::string_view name) {
  // The value is not quoted: whatever was pasted there (a token?) stays
  // out of the log.
  if (name.empty() || name.size() > AuthTokens::kMaxTenantChars) {
    return absl::InvalidArgumentError(
        absl::StrCat("tenant: a name is 1..", AuthTokens::kMaxTenantChars,
                     " of ", kNameChars, ", got ", name.size(), " characters"));
  }
  for (size_t i = 0; i < name.size(); ++i) {
    if (!IsNameChar(name[i])) {
      return absl::InvalidArgumentError(absl::StrCat(
          "tenant: character ", i + 1, " of the name is outside ", kNameChars));
    }
  }
  return absl::OkStatus();
}

// [+-] digits [. digits] [e [+-] digits], with a digit before or after
// the point: what a person writes as a weight (no hex, no "inf").
bool IsDecimalNumber(absl::string_view text) {
  size_t i = 0;
  auto digits = [&] {
    const size_t start = i;
    while (i < text.size() && absl::ascii_isdigit(text[i])) ++i;
    return i - start;
  };
  if (i < text.size() && (text[i] == '+' || text[i] == '-')) ++i;
  size_t mantissa = digits();
  if (i < text.size() && text[i] == '.') {
    ++i;
    mantissa += digits();
  }
  if (mantissa == 0) return false;
  if (i < text.size() && (text[i] == 'e' || text[i] == 'E')) {
    ++i;
    if (i < text.size() && (text[i] == '+' || text[i] == '-')) ++i;
    if (digits() == 0) return false;
  }
  return i == text.size();
}

absl::StatusOr<double> ParseWeight(absl::string_view value) {
  const std::string range = absl::StrFormat("W is a decimal number in (0, %g]",
                                            AuthTokens::kMaxWeight);
  absl::string_view unsigned_value = value;
  if (!value.empty() && (value[0] == '+' || value[0] == '-')) {
    unsigned_value.remove_prefix(1);
  }
  if (absl::EqualsIgnoreCase(unsigned_value, "inf") ||
      absl::EqualsIgnoreCase(unsigned_value, "infinity") ||
      absl::EqualsIgnoreCase(unsigned_value, "nan")) {
    return absl::InvalidArgumentError(
        absl::StrCat("weight: not finite; ", range));
  }
  double weight = 0;
  if (!IsDecimalNumber(value) || !absl::SimpleAtod(value, &weight)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "weight: not a number (", value.size(), " characters); ", range));
  }
  if (!std::isfinite(weight)) {
    return absl::InvalidArgumentError(
        absl::StrCat("weight: not finite (beyond a double); ", range));
  }
  if (weight <= 0 || weight > AuthTokens::kMaxWeight) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "weight: %g is outside (0, %g]", weight, AuthTokens::kMaxWeight));
  }
  return weight;
}

// What the fields after the roles give.
struct LineOptions {
  std::optional<std::string> tenant;
  std::optional<double> weight;
};

// A key as a message may show it: short keys only (a token is at least
// kMinTokenChars), of name characters.
std::string ShownKey(absl::string_view key) {
  bool plain = !key.empty() && key.size() < AuthTokens::kMinTokenChars;
  for (const char c : key) plain = plain && IsNameChar(c);
  return plain ? absl::StrCat("\"", key, "\"")
               : absl::StrCat("of ", key.size(), " characters");
}

absl::StatusOr<LineOptions> ParseOptions(
    const std::vector<absl::string_view>& fields) {
  LineOptions options;
  int tenant_field = 0;
  int weight_field = 0;
  for (size_t i = 2; i < fields.size(); ++i) {
    const int number = static_cast<int>(i) + 1;
    const size_t eq = fields[i].find('=');
    if (eq == absl::string_view::npos) {
      return absl::InvalidArgumentError(
          absl::StrCat("field ", number,
                       ": expected tenant=NAME or weight=W after the "
                       "roles, got a field without '='"));
    }
    const absl::string_view key = fields[i].substr(0, eq);
    const absl::string_view value = fields[i].substr(eq + 1);
    int* seen = key == "tenant"   ? &tenant_field
                : key == "weight" ? &weight_field
                                  : nullptr;
    if (seen == nullptr) {
      return absl::InvalidArgumentError(
          absl::StrCat("field ", number, ": unknown key ", ShownKey(key),
                       "; keys are tenant, weight"));
    }
    if (*seen != 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("field ", number, ": ", key, "= repeats field ", *seen,
                       "; give each key once"));
    }
    *seen = number;
    if (seen == &tenant_field) {
      if (absl::Status named = CheckTenantName(value); !named.ok()) {
        return named;
      }
      options.tenant = std::string(value);
    } else {
      absl::StatusOr<double> weight = ParseWeight(value);
      if (!weight.ok()) return weight.status();
      options.weight = *weight;
    }
  }
  return options;
}

std::string DigestTenantName(absl::Span<const uint8_t> digest) {
  return absl::BytesToHexString(
      absl::string_view(reinterpret_cast<const char*>(digest.data()),
                        AuthTokens::kDigestTenantChars / 2));
}

// The tenants of a file being parsed, and which line gave each what.
class TenantTable {
 public:
  // The index of the tenant of `name` after merging in what line
  // `line_number` gives (`weight`, if any); `digest_named` when the line
  // has no tenant=.
  absl::StatusOr<uint32_t> Merge(const std::string& name, bool digest_named,
                                 std::optional<double> weight,
                                 int line_number) {
    auto [it, inserted] = index_.try_emplace(name, tenants_.size());
    if (inserted) {
      tenants_.push_back({name, weight.value_or(1.0)});
      rows_.push_back({line_number, weight ? line_number : 0, digest_named});
      return it->second;
    }
    Row& row = rows_[it->second];
    AuthTokens::Tenant& tenant = tenants_[it->second];
    if (digest_named) {
      return absl::InvalidArgumentError(
          absl::StrCat("tenant: this line's token has the digest name \"", name,
                       "\", which line ", row.first_line,
                       " already names; give this token tenant=NAME"));
    }
    if (row.digest_named) {
      return absl::InvalidArgumentError(
          absl::StrCat("tenant: \"", name, "\" is the digest name of line ",
                       row.first_line, "'s token; name this tenant otherwise"));
    }
    if (weight.has_value()) {
      if (row.weight_line != 0 && tenant.weight != *weight) {
        return absl::InvalidArgumentError(absl::StrFormat(
            "weight: tenant \"%s\" has weight=%g from line %d, this line "
            "gives %g; give a tenant one weight (on one of its lines, or the "
            "same on each)",
            name, tenant.weight, row.weight_line, *weight));
      }
      if (row.weight_line == 0) {
        tenant.weight = *weight;
        row.weight_line = line_number;
      }
    }
    return it->second;
  }

  std::vector<AuthTokens::Tenant> Take() && { return std::move(tenants_); }

 private:
  struct Row {
    int first_line;
    int weight_line;  // 0: no line gave the weight yet
    bool digest_named;
  };
  std::vector<AuthTokens::Tenant> tenants_;
  std::vector<Row> rows_;
  absl::flat_hash_map<std::string, uint32_t> index_;
};

}  // namespace

absl::StatusOr<AuthTokens> AuthTokens::Parse(absl::string_view text,
                                             absl::string_view source) {
  AuthTokens tokens;
  TenantTable tenants;
  absl::flat_hash_map<std::string, int> line_of_digest;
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
    if (fields.size() < 2) {
      return refuse(absl::StrCat("expected ", kLineFormat, ", got ",
                                 fields.size(), " field"));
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
    if (!roles.ok()) {
      return refuse(absl::StrCat(
          roles.status().message(),
          fields.size() > 2 && absl::EndsWith(fields[1], ",")
              ? " (the roles are one field: no space after a comma)"
              : ""));
    }
    absl::StatusOr<LineOptions> options = ParseOptions(fields);
    if (!options.ok()) return refuse(options.status().message());
    Entry entry;
    SHA256(reinterpret_cast<const unsigned char*>(token.data()), token.size(),
           entry.digest.data());
    entry.roles = *roles;
    auto [seen, first] = line_of_digest.try_emplace(
        std::string(entry.digest.begin(), entry.digest.end()), line_number);
    if (!first) {
      return refuse(absl::StrCat("the same token as line ", seen->second,
                                 "; give each token one line"));
    }
    const bool digest_named = !options->tenant.has_value();
    absl::StatusOr<uint32_t> tenant = tenants.Merge(
        digest_named ? DigestTenantName(entry.digest) : *options->tenant,
        digest_named, options->weight, line_number);
    if (!tenant.ok()) return refuse(tenant.status().message());
    entry.tenant = *tenant;
    tokens.entries_.push_back(entry);
  }
  if (tokens.entries_.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(
        source, ": no tokens, so every call would be refused; write one ",
        kLineFormat, " per line"));
  }
  tokens.tenants_ = std::move(tenants).Take();
  return tokens;
}

absl::StatusOr<AuthTokens> AuthTokens::ReadFile(const std::string& path) {
  absl::StatusOr<std::string> text = ReadSecretFile(path, "bearer tokens");
  if (!text.ok()) return text.status();
  return Parse(*text, path);
}

const AuthTokens::Entry* AuthTokens::Find(absl::string_view token) const {
  Digest digest;
  SHA256(reinterpret_cast<const unsigned char*>(token.data()), token.size(),
         digest.data());
  size_t found = 0;  // 1 + the matching entry's index; 0: none
  for (size_t i = 0; i < entries_.size(); ++i) {
    // All ones when equal, else zero; every entry is compared either way.
    const size_t match =
        size_t{0} - static_cast<size_t>(CRYPTO_memcmp(digest.data(),
                                                      entries_[i].digest.data(),
                                                      digest.size()) == 0);
    found |= (i + 1) & match;
  }
  return found == 0 ? nullptr : &entries_[found - 1];
}

RoleSet AuthTokens::RolesOf(absl::string_view token) const {
  const Entry* entry = Find(token);
  return entry == nullptr ? kNoRoles : entry->roles;
}

absl::StatusOr<Caller> AuthTokens::Authenticate(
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
  const Entry* entry = Find(value);
  if (entry == nullptr || entry->roles == kNoRoles) {
    return absl::UnauthenticatedError("authorization: unknown bearer token");
  }
  const Tenant& tenant = tenants_[entry->tenant];
  return Caller{entry->roles, tenant.name, tenant.weight};
}

}  // namespace gcvla
