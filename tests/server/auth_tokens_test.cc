// The token file parser and the token lookup of AuthTokens: the line
// format, every refusal naming file:line without quoting the token, roles,
// and lookups that find exactly the right entry.
#include "server/auth_tokens.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <openssl/sha.h>
#include <sys/stat.h>

#include <cstdio>
#include <fstream>
#include <string>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;

constexpr char kClientToken[] = "c0ffee00c0ffee00c0ffee00";
constexpr char kPriorityToken[] = "prio-token_0123456789.~+/==";
constexpr char kAdminToken[] = "admin0admin0admin0";

constexpr RoleSet Roles(Role a) { return static_cast<uint32_t>(a); }
constexpr RoleSet Roles(Role a, Role b) { return Roles(a) | Roles(b); }

AuthTokens ParseOk(const std::string& text) {
  absl::StatusOr<AuthTokens> tokens = AuthTokens::Parse(text, "tokens.txt");
  EXPECT_TRUE(tokens.ok()) << tokens.status();
  return *std::move(tokens);
}

absl::Status ParseError(const std::string& text) {
  return AuthTokens::Parse(text, "tokens.txt").status();
}

TEST(AuthTokensTest, EachTokenGrantsItsOwnRoles) {
  const AuthTokens tokens = ParseOk(absl::StrCat(
      "# simulator fleet\n", kClientToken, " client\n\n", kPriorityToken,
      "\tclient,priority\r\n", "   ", kAdminToken, " admin  \n"));
  EXPECT_EQ(tokens.size(), 3u);
  EXPECT_EQ(tokens.RolesOf(kClientToken), Roles(Role::kClient));
  EXPECT_EQ(tokens.RolesOf(kPriorityToken),
            Roles(Role::kClient, Role::kPriority));
  EXPECT_EQ(tokens.RolesOf(kAdminToken), Roles(Role::kAdmin));
  EXPECT_TRUE(HasRole(tokens.RolesOf(kPriorityToken), Role::kPriority));
  EXPECT_FALSE(HasRole(tokens.RolesOf(kClientToken), Role::kPriority));
}

TEST(AuthTokensTest, NearMissesAndPrefixesAreUnknown) {
  const AuthTokens tokens = ParseOk(absl::StrCat(
      kClientToken, " client\n", kPriorityToken, " client,priority\n"));
  std::string last_byte_changed = kClientToken;
  last_byte_changed.back() = '1';
  const std::string client(kClientToken);
  for (const std::string& candidate :
       {last_byte_changed, client.substr(0, client.size() - 1), client + "0",
        std::string(""), std::string("C0FFEE00C0FFEE00C0FFEE00"),
        client + " "}) {
    EXPECT_EQ(tokens.RolesOf(candidate), kNoRoles) << candidate;
  }
}

TEST(AuthTokensTest, AuthenticateReadsABearerValue) {
  const AuthTokens tokens = ParseOk(absl::StrCat(kClientToken, " client\n"));
  absl::StatusOr<Caller> ok =
      tokens.Authenticate(absl::StrCat("Bearer ", kClientToken));
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ(ok->roles, Roles(Role::kClient));
  // The scheme is case-insensitive (RFC 7235).
  EXPECT_TRUE(tokens.Authenticate(absl::StrCat("bearer  ", kClientToken)).ok());

  const absl::Status missing = tokens.Authenticate(std::nullopt).status();
  EXPECT_EQ(missing.code(), absl::StatusCode::kUnauthenticated);
  EXPECT_THAT(missing.message(), HasSubstr("authorization: missing"));
  const absl::Status basic =
      tokens.Authenticate(absl::StrCat("Basic ", kClientToken)).status();
  EXPECT_EQ(basic.code(), absl::StatusCode::kUnauthenticated);
  EXPECT_THAT(basic.message(), HasSubstr("authorization: not a bearer token"));
  const absl::Status unknown =
      tokens.Authenticate("Bearer 0000000000000000000000").status();
  EXPECT_EQ(unknown.code(), absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(unknown.message(), "authorization: unknown bearer token");
  EXPECT_EQ(tokens.Authenticate(kClientToken).status().code(),
            absl::StatusCode::kUnauthenticated);  // no scheme
}

TEST(AuthTokensTest, MalformedLinesAreRefusedByFileAndLine) {
  const std::string good = absl::StrCat(kClientToken, " client\n");
  struct Case {
    std::string text;
    std::string message;
  };
  const Case cases[] = {
      {good + kPriorityToken + "\n",
       "tokens.txt:2: expected `<token> <role>[,<role>...] [tenant=NAME] "
       "[weight=W]`, got 1 field"},
      {absl::StrCat("#\n", kPriorityToken, " client, priority\n"),
       "tokens.txt:2: unknown role \"\"; roles are client, priority, admin "
       "(the roles are one field: no space after a comma)"},
      {absl::StrCat(kPriorityToken, " client,root\n"),
       "tokens.txt:1: unknown role \"root\"; roles are client, priority, "
       "admin"},
      {absl::StrCat(kPriorityToken, " client,,priority\n"),
       "tokens.txt:1: unknown role \"\"; roles are client, priority, admin"},
      {absl::StrCat(kPriorityToken, " Client\n"),
       "tokens.txt:1: unknown role \"Client\"; roles are client, priority, "
       "admin"},
      // A role field that could hold a token (as long as one, or with bytes
      // whose escapes spell token characters) is not quoted: found by
      // fuzz_settings_files, where "\x9a-token-..." quoted the token
      // "9a-token-..." of another line.
      {absl::StrCat(kPriorityToken, " client,", kAdminToken, "\n"),
       absl::StrCat("tokens.txt:1: unknown role of ", sizeof(kAdminToken) - 1,
                    " bytes (not quoted: it may hold a secret); roles are "
                    "client, priority, admin")},
      {absl::StrCat(kPriorityToken, " adm\x9a-token\n"),
       "tokens.txt:1: unknown role of 10 bytes (not quoted: it may hold a "
       "secret); roles are client, priority, admin"},
      {"short123 client\n",
       "tokens.txt:1: the token has 8 characters, fewer than 16 (`openssl "
       "rand -hex 32` makes one)"},
      {"secret\"quoted\"token client\n",
       "tokens.txt:1: the token has a character outside A-Z a-z 0-9 - . _ ~ "
       "+ / (and trailing =)"},
      {"abc==def0123456789 client\n",
       "tokens.txt:1: the token has a character outside A-Z a-z 0-9 - . _ ~ "
       "+ / (and trailing =)"},
      {good + "\n" + kClientToken + " client,priority\n",
       "tokens.txt:3: the same token as line 1; give each token one line"},
      {"# only a comment\n\n",
       "tokens.txt: no tokens, so every call would be refused; write one "
       "`<token> <role>[,<role>...] [tenant=NAME] [weight=W]` per line"},
  };
  for (const Case& c : cases) {
    const absl::Status status = ParseError(c.text);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.text;
    EXPECT_EQ(status.message(), c.message) << c.text;
  }
}

// The first 8 hex digits of the token's sha256, computed here apart from
// the parser.
std::string DigestName(const std::string& token) {
  unsigned char digest[SHA256_DIGEST_LENGTH];
  SHA256(reinterpret_cast<const unsigned char*>(token.data()), token.size(),
         digest);
  return absl::BytesToHexString(
             absl::string_view(reinterpret_cast<char*>(digest), 32))
      .substr(0, 8);
}

TEST(AuthTokensTest, TenantsShareAWeightGivenOnAnyOfTheirLines) {
  constexpr char kLabToken2[] = "lab-second-token-000";
  constexpr char kOwnToken[] = "own-tenant-token-000";
  const AuthTokens tokens = ParseOk(absl::StrCat(
      kClientToken, " client tenant=lab\n",                        //
      kPriorityToken, " client,priority weight=2.5 tenant=lab\n",  //
      kLabToken2, " client tenant=lab weight=2.5\n",               //
      kOwnToken, " client weight=.5e0\n",                          //
      kAdminToken, " admin tenant=ops.team_1-x\n"));
  ASSERT_EQ(tokens.tenants().size(), 3u);
  EXPECT_EQ(tokens.tenants()[0].name, "lab");
  EXPECT_EQ(tokens.tenants()[0].weight, 2.5);  // from line 2, lines 1 and 3 too
  EXPECT_EQ(tokens.tenants()[1].name, DigestName(kOwnToken));
  EXPECT_EQ(tokens.tenants()[1].weight, 0.5);
  EXPECT_EQ(tokens.tenants()[2].name, "ops.team_1-x");
  EXPECT_EQ(tokens.tenants()[2].weight, 1.0);

  absl::StatusOr<Caller> lab =
      tokens.Authenticate(absl::StrCat("Bearer ", kClientToken));
  ASSERT_TRUE(lab.ok()) << lab.status();
  EXPECT_EQ(lab->tenant, "lab");
  EXPECT_EQ(lab->weight, 2.5);
  EXPECT_EQ(lab->roles, Roles(Role::kClient));
  absl::StatusOr<Caller> priority =
      tokens.Authenticate(absl::StrCat("Bearer ", kPriorityToken));
  ASSERT_TRUE(priority.ok()) << priority.status();
  EXPECT_EQ(priority->tenant, "lab");
  EXPECT_EQ(priority->roles, Roles(Role::kClient, Role::kPriority));
  absl::StatusOr<Caller> own =
      tokens.Authenticate(absl::StrCat("Bearer ", kOwnToken));
  ASSERT_TRUE(own.ok()) << own.status();
  EXPECT_EQ(own->tenant, DigestName(kOwnToken));
  EXPECT_EQ(own->weight, 0.5);
}

TEST(AuthTokensTest, ATokenWithoutTenantIsItsOwnDigestNamedTenant) {
  const AuthTokens tokens = ParseOk(absl::StrCat(
      kClientToken, " client\n", kPriorityToken, " client,priority\n"));
  ASSERT_EQ(tokens.tenants().size(), 2u);
  const std::string first = DigestName(kClientToken);
  const std::string second = DigestName(kPriorityToken);
  ASSERT_NE(first, second);
  EXPECT_EQ(tokens.tenants()[0].name, first);
  EXPECT_EQ(tokens.tenants()[1].name, second);
  EXPECT_EQ(tokens.tenants()[0].weight, 1.0);
  EXPECT_EQ(tokens.Authenticate(absl::StrCat("Bearer ", kClientToken))->tenant,
            first);
  EXPECT_EQ(
      tokens.Authenticate(absl::StrCat("Bearer ", kPriorityToken))->tenant,
      second);
  // A digest name is the token's digest, never the token's own text.
  EXPECT_EQ(first.size(), AuthTokens::kDigestTenantChars);
  EXPECT_EQ(std::string(kClientToken).find(first), std::string::npos);
}

TEST(AuthTokensTest, TheDefaultCallerIsTenantDefault) {
  const Caller caller;
  EXPECT_EQ(caller.tenant, "default");
  EXPECT_EQ(caller.weight, 1.0);
  EXPECT_EQ(caller.roles, kAllRoles);
}

TEST(AuthTokensTest, BadTenantAndWeightFieldsAreRefusedByLineAndField) {
  const std::string a = absl::StrCat(kClientToken, " client");
  const std::string b = absl::StrCat(kPriorityToken, " client");
  struct Case {
    std::string text;
    std::string message;
  };
  const Case cases[] = {
      {a + " foo=1\n",
       "tokens.txt:1: field 3: unknown key \"foo\"; keys are tenant, weight"},
      {a + " tenant=lab Weight=2\n",
       "tokens.txt:1: field 4: unknown key \"Weight\"; keys are tenant, "
       "weight"},
      {a + " =2\n",
       "tokens.txt:1: field 3: unknown key of 0 characters; keys are tenant, "
       "weight"},
      {a + " tenant\n",
       "tokens.txt:1: field 3: expected tenant=NAME or weight=W after the "
       "roles, got a field without '='"},
      {a + " tenant=lab tenant=lab\n",
       "tokens.txt:1: field 4: tenant= repeats field 3; give each key once"},
      {a + " weight=1 tenant=x weight=1\n",
       "tokens.txt:1: field 5: weight= repeats field 3; give each key once"},
      {a + " weight=0\n", "tokens.txt:1: weight: 0 is outside (0, 1000]"},
      {a + " weight=-2\n", "tokens.txt:1: weight: -2 is outside (0, 1000]"},
      {a + " weight=1000.5\n",
       "tokens.txt:1: weight: 1000.5 is outside (0, 1000]"},
      {a + " weight=abc\n",
       "tokens.txt:1: weight: not a number (3 characters); W is a decimal "
       "number in (0, 1000]"},
      {a + " weight=\n",
       "tokens.txt:1: weight: not a number (0 characters); W is a decimal "
       "number in (0, 1000]"},
      {a + " weight=2x\n",
       "tokens.txt:1: weight: not a number (2 characters); W is a decimal "
       "number in (0, 1000]"},
      {a + " weight=inf\n",
       "tokens.txt:1: weight: not finite; W is a decimal number in (0, 1000]"},
      {a + " weight=1e999\n",
       "tokens.txt:1: weight: not finite (beyond a double); W is a decimal "
       "number in (0, 1000]"},
      {a + " weight=0x10\n",
       "tokens.txt:1: weight: not a number (4 characters); W is a decimal "
       "number in (0, 1000]"},
      {a + " weight=1e\n",
       "tokens.txt:1: weight: not a number (2 characters); W is a decimal "
       "number in (0, 1000]"},
      {a + " weight=.\n",
       "tokens.txt:1: weight: not a number (1 characters); W is a decimal "
       "number in (0, 1000]"},
      {a + " weight=nan\n",
       "tokens.txt:1: weight: not finite; W is a decimal number in (0, 1000]"},
      {a + " weight=-Infinity\n",
       "tokens.txt:1: weight: not finite; W is a decimal number in (0, 1000]"},
      {a + " tenant=\n",
       "tokens.txt:1: tenant: a name is 1..64 of A-Z a-z 0-9 _ . -, got 0 "
       "characters"},
      {a + " tenant=" + std::string(65, 'x') + "\n",
       "tokens.txt:1: tenant: a name is 1..64 of A-Z a-z 0-9 _ . -, got 65 "
       "characters"},
      {a + " tenant=lab/1\n",
       "tokens.txt:1: tenant: character 4 of the name is outside A-Z a-z 0-9 "
       "_ . -"},
      {a + " tenant=lab weight=2\n" + b + " tenant=lab weight=3\n",
       "tokens.txt:2: weight: tenant \"lab\" has weight=2 from line 1, this "
       "line gives 3; give a tenant one weight (on one of its lines, or the "
       "same on each)"},
      {a + " tenant=lab\n" + b + " tenant=lab weight=2\n" + kAdminToken +
           " admin tenant=lab weight=1\n",
       "tokens.txt:3: weight: tenant \"lab\" has weight=2 from line 2, this "
       "line gives 1; give a tenant one weight (on one of its lines, or the "
       "same on each)"},
      {a + "\n" + b + " tenant=" + DigestName(kClientToken) + "\n",
       absl::StrCat("tokens.txt:2: tenant: \"", DigestName(kClientToken),
                    "\" is the digest name of line 1's token; name this "
                    "tenant otherwise")},
      {b + " tenant=" + DigestName(kClientToken) + "\n" + a + "\n",
       absl::StrCat("tokens.txt:2: tenant: this line's token has the digest "
                    "name \"",
                    DigestName(kClientToken),
                    "\", which line 1 already names; give this token "
                    "tenant=NAME")},
  };
  for (const Case& c : cases) {
    const absl::Status status = ParseError(c.text);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.text;
    EXPECT_EQ(status.message(), c.message) << c.text;
  }
}

TEST(AuthTokensTest, RefusalsNeverQuoteTheToken) {
  const std::string token = "not-a-secret-anymore-if-logged";
  const std::string other = "another-secret-token-000";
  for (const std::string& text :
       {token + " client,root\n", token + " client extra\n",
        token + "\" client\n", token + " client\n" + token + " client\n",
        token + " client " + other + "\n", token + " client " + other + "=1\n",
        token + " client tenant=" + other + "/\n",
        token + " client tenant=" + other + std::string(64, 'x') + "\n",
        token + " client weight=" + other + "\n",
        token + " client tenant=a weight=1\n" + other +
            " client tenant=a weight=2\n"}) {
    const absl::Status status = ParseError(text);
    ASSERT_FALSE(status.ok()) << text;
    EXPECT_THAT(std::string(status.message()), Not(HasSubstr(token)));
    EXPECT_THAT(std::string(status.message()), Not(HasSubstr(other)));
  }
}

TEST(AuthTokensTest, ReadFileNamesAMissingFile) {
  const absl::Status status =
      AuthTokens::ReadFile("/nonexistent/tokens.txt").status();
  EXPECT_EQ(status.code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(status.message(),
              HasSubstr("/nonexistent/tokens.txt: cannot read"));
}

TEST(AuthTokensTest, ReadFileUsesThePathAsTheSource) {
  const std::string path = ::testing::TempDir() + "/auth_tokens_test.txt";
  std::ofstream(path) << kClientToken << " client\nbad-line\n";
  ASSERT_EQ(chmod(path.c_str(), 0600), 0);  // others may not read tokens
  const absl::Status status = AuthTokens::ReadFile(path).status();
  EXPECT_EQ(status.message(),
            path +
                ":2: expected `<token> <role>[,<role>...] [tenant=NAME] "
                "[weight=W]`, got 1 field");
  std::ofstream(path) << kClientToken << " client\n";
  absl::StatusOr<AuthTokens> tokens = AuthTokens::ReadFile(path);
  std::remove(path.c_str());
  ASSERT_TRUE(tokens.ok()) << tokens.status();
  EXPECT_EQ(tokens->RolesOf(kClientToken), Roles(Role::kClient));
}

TEST(AuthTokensTest, ReadFileRefusesATokenFileOthersMayRead) {
  const std::string path = ::testing::TempDir() + "/auth_tokens_open.txt";
  std::ofstream(path) << kClientToken << " client\n";
  ASSERT_EQ(chmod(path.c_str(), 0644), 0);
  const absl::Status status = AuthTokens::ReadFile(path).status();
  std::remove(path.c_str());
  EXPECT_EQ(status.code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(status.message(),
            path +
                ": every user may read it (mode 0644), and it holds bearer "
                "tokens; chmod 600 it (or 640 with the server's own group)");
}

}  // namespace
}  // namespace gcvla
