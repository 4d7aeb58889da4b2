// The token file parser and the token lookup of AuthTokens: the line
// format, every refusal naming file:line without quoting the token, roles,
// and lookups that find exactly the right entry.
#include "server/auth_tokens.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sys/stat.h>

#include <cstdio>
#include <fstream>
#include <string>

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
  absl::StatusOr<RoleSet> ok =
      tokens.Authenticate(absl::StrCat("Bearer ", kClientToken));
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ(*ok, Roles(Role::kClient));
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
       "tokens.txt:2: expected `<token> <role>[,<role>...]`, got 1 fields"},
      {absl::StrCat("#\n", kPriorityToken, " client, priority\n"),
       "tokens.txt:2: expected `<token> <role>[,<role>...]`, got 3 fields"},
      {absl::StrCat(kPriorityToken, " client,root\n"),
       "tokens.txt:1: unknown role \"root\"; roles are client, priority, "
       "admin"},
      {absl::StrCat(kPriorityToken, " client,,priority\n"),
       "tokens.txt:1: unknown role \"\"; roles are client, priority, admin"},
      {absl::StrCat(kPriorityToken, " Client\n"),
       "tokens.txt:1: unknown role \"Client\"; roles are client, priority, "
       "admin"},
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
       "`<token> <role>[,<role>...]` per line"},
  };
  for (const Case& c : cases) {
    const absl::Status status = ParseError(c.text);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.text;
    EXPECT_EQ(status.message(), c.message) << c.text;
  }
}

TEST(AuthTokensTest, RefusalsNeverQuoteTheToken) {
  const std::string token = "not-a-secret-anymore-if-logged";
  for (const std::string& text :
       {token + " client,root\n", token + " client extra\n",
        token + "\" client\n", token + " client\n" + token + " client\n"}) {
    const absl::Status status = ParseError(text);
    ASSERT_FALSE(status.ok()) << text;
    EXPECT_THAT(std::string(status.message()), Not(HasSubstr(token)));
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
            path + ":2: expected `<token> <role>[,<role>...]`, got 1 fields");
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
