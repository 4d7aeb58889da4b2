// The operator's files the server parses at start and on every poll: the
// bearer-token file (AuthTokens::Parse), the episode-state key file
// (EpisodeStateKeys::Parse) and a model's version_policy
// (VersionPolicy::Parse). The first byte picks the parser, the rest is the
// file. Accepted or refused, never a crash; a refusal is INVALID_ARGUMENT
// naming the file and never quotes a token or a key; what is accepted is
// what the file says (each token grants its roles, each key is found by its
// id, a policy prints back to itself; each token is the tenant its line
// names, or its digest-named own, with a weight in range).
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_split.h"
#include "server/auth_tokens.h"
#include "server/episode_state_keys.h"
#include "server/model_repository.h"
#include "tests/fuzz/fuzz_util.h"

namespace gcvla {
namespace {

// The lines a token or key file holds entries on: stripped, neither blank
// nor a comment (both parsers' rule).
std::vector<std::string> EntryLines(const std::string& text) {
  std::vector<std::string> lines;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    line = absl::StripAsciiWhitespace(line);
    if (!line.empty() && line.front() != '#') lines.emplace_back(line);
  }
  return lines;
}

std::vector<std::string> Fields(const std::string& line) {
  return absl::StrSplit(line, absl::ByAnyChar(" \t"), absl::SkipEmpty());
}

// A refusal never quotes a secret of the file (a token or a key).
void CheckDoesNotQuote(const absl::Status& refusal, const std::string& secret,
                       const char* what) {
  FUZZ_CHECK(refusal.message().find(secret) == absl::string_view::npos,
             "the refusal quotes a %s: %s", what, refusal.ToString().c_str());
}

// RFC 6750 b64token characters, as a token is written.
bool IsTokenText(const std::string& word) {
  for (const char c : word) {
    if (!absl::ascii_isalnum(static_cast<unsigned char>(c)) &&
        std::string("-._~+/=").find(c) == std::string::npos) {
      return false;
    }
  }
  return true;
}

// Tenants are unique, named 1..64 name characters, weighted in (0, max].
void CheckTenants(const AuthTokens& tokens) {
  FUZZ_CHECK(
      !tokens.tenants().empty() && tokens.tenants().size() <= tokens.size(),
      "%zu tenants for %zu tokens", tokens.tenants().size(), tokens.size());
  for (size_t i = 0; i < tokens.tenants().size(); ++i) {
    const AuthTokens::Tenant& t = tokens.tenants()[i];
    FUZZ_CHECK(std::isfinite(t.weight) && t.weight > 0 &&
                   t.weight <= AuthTokens::kMaxWeight,
               "tenant '%s' has weight %g", t.name.c_str(), t.weight);
    FUZZ_CHECK(!t.name.empty() && t.name.size() <= AuthTokens::kMaxTenantChars,
               "a tenant name of %zu characters", t.name.size());
    for (size_t j = 0; j < i; ++j) {
      FUZZ_CHECK(tokens.tenants()[j].name != t.name, "tenant '%s' twice",
                 t.name.c_str());
    }
  }
}

void Tokens(const std::string& text) {
  const absl::StatusOr<AuthTokens> tokens =
      AuthTokens::Parse(text, "tokens.txt");
  const std::vector<std::string> lines = EntryLines(text);
  if (!tokens.ok()) {
    fuzz::CheckRefusal(tokens.status(), "tokens.txt");
    for (const std::string& line : lines) {
      const std::vector<std::string> fields = Fields(line);
      // Only what could be a token: long enough and of b64token
      // characters (the parser's fixed texts hold no such run).
      if (fields.empty() || fields[0].size() < AuthTokens::kMinTokenChars ||
          !IsTokenText(fields[0])) {
        continue;
      }
      // Text the file holds elsewhere too (a bad role is quoted) is not
      // only this line's token.
      if (text.find(fields[0], text.find(fields[0]) + 1) != std::string::npos) {
        continue;
      }
      CheckDoesNotQuote(tokens.status(), fields[0], "token");
    }
    return;
  }
  FUZZ_CHECK(!lines.empty(), "no entry line, yet accepted");
  CheckTenants(*tokens);
  for (const std::string& line : lines) {
    const std::vector<std::string> fields = Fields(line);
    const std::string& token = fields.at(0);
    FUZZ_CHECK(tokens->RolesOf(token) != kNoRoles, "line '%s' grants nothing",
               line.c_str());
    const absl::StatusOr<Caller> caller =
        tokens->Authenticate("Bearer " + token);
    FUZZ_CHECK(caller.ok(), "line '%s' does not authenticate", line.c_str());
    FUZZ_CHECK(caller->roles == tokens->RolesOf(token),
               "line '%s': Authenticate and RolesOf disagree", line.c_str());
    std::string tenant;
    for (size_t i = 2; i < fields.size(); ++i) {
      if (absl::StartsWith(fields[i], "tenant=")) tenant = fields[i].substr(7);
    }
    FUZZ_CHECK(
        tenant.empty() ? caller->tenant.size() == AuthTokens::kDigestTenantChars
                       : caller->tenant == tenant,
        "line '%s' is tenant '%s'", line.c_str(), caller->tenant.c_str());
    bool listed = false;
    for (const AuthTokens::Tenant& t : tokens->tenants()) {
      listed =
          listed || (t.name == caller->tenant && t.weight == caller->weight);
    }
    FUZZ_CHECK(listed, "line '%s': tenant '%s' weight %g is not in tenants()",
               line.c_str(), caller->tenant.c_str(), caller->weight);
  }
}

void Keys(const std::string& text) {
  const absl::StatusOr<EpisodeStateKeys> keys =
      EpisodeStateKeys::Parse(text, "keys.txt");
  const std::vector<std::string> lines = EntryLines(text);
  if (!keys.ok()) {
    fuzz::CheckRefusal(keys.status(), "keys.txt");
    for (const std::string& line : lines) {
      if (line.size() < 2 * EpisodeStateKeys::kMinKeyBytes) continue;
      CheckDoesNotQuote(keys.status(), line, "key");
    }
    return;
  }
  FUZZ_CHECK(!keys->empty() && keys->keys().size() == lines.size(),
             "%zu keys from %zu lines", keys->keys().size(), lines.size());
  for (const EpisodeStateKeys::Key& key : keys->keys()) {
    FUZZ_CHECK(key.secret.size() >= EpisodeStateKeys::kMinKeyBytes,
               "a %zu-byte key", key.secret.size());
    FUZZ_CHECK(keys->Find(key.id) == &key, "key %s not found by its id",
               KeyIdHex(key.id).c_str());
  }
}

void Policy(const std::string& text) {
  const absl::StatusOr<VersionPolicy> policy =
      VersionPolicy::Parse(text, "version_policy");
  if (!policy.ok()) {
    fuzz::CheckRefusal(policy.status(), "version_policy");
    return;
  }
  const std::string printed = policy->ToString();
  const absl::StatusOr<VersionPolicy> again =
      VersionPolicy::Parse(printed, "version_policy");
  FUZZ_CHECK(again.ok() && again->ToString() == printed,
             "'%s' does not parse back", printed.c_str());
  const std::vector<int64_t> available = {3, 1, 10, 2, 7};
  const std::vector<int64_t> served = policy->Select(available);
  for (size_t i = 0; i < served.size(); ++i) {
    FUZZ_CHECK(i == 0 || served[i - 1] < served[i], "not ascending");
    FUZZ_CHECK(std::find(available.begin(), available.end(), served[i]) !=
                   available.end(),
               "serves %lld, which is not available",
               static_cast<long long>(served[i]));
  }
}

}  // namespace
}  // namespace gcvla

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  const std::string text(reinterpret_cast<const char*>(data) + 1, size - 1);
  switch (data[0] % 3) {
    case 0:
      gcvla::Tokens(text);
      break;
    case 1:
      gcvla::Keys(text);
      break;
    default:
      gcvla::Policy(text);
  }
  return 0;
}
