// Tests for EpisodeStateKeys: the --state_key_file format and its refusals.
#include "server/episode_state_keys.h"

#include <sys/stat.h>
#include <unistd.h>

#include <cstdio>
#include <fstream>
#include <string>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;

const std::string kKeyA = std::string(64, '1');  // 32 bytes of 0x11
const std::string kKeyB = std::string(64, '2');

void ExpectRefused(const std::string& text, const std::string& message) {
  absl::StatusOr<EpisodeStateKeys> keys =
      EpisodeStateKeys::Parse(text, "k.txt");
  ASSERT_FALSE(keys.ok());
  EXPECT_EQ(keys.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(keys.status().message(), message);
}

TEST(EpisodeStateKeysTest, FirstKeySignsAndCommentsAndBlankLinesAreSkipped) {
  absl::StatusOr<EpisodeStateKeys> keys = EpisodeStateKeys::Parse(
      "# signing key first\n\n  " + kKeyB + "  \r\n# old\n" + kKeyA + "\n",
      "k.txt");
  ASSERT_TRUE(keys.ok()) << keys.status();
  ASSERT_EQ(keys->keys().size(), 2u);
  EXPECT_EQ(keys->signing_key().secret, std::string(32, '\x22'));
  // Key ids: the first 4 bytes of sha256(key) (Python hashlib).
  EXPECT_EQ(KeyIdHex(keys->keys()[0].id), "9f72ea0c");
  EXPECT_EQ(KeyIdHex(keys->keys()[1].id), "02d449a3");
  ASSERT_NE(keys->Find(keys->keys()[1].id), nullptr);
  EXPECT_EQ(keys->Find(keys->keys()[1].id)->secret, std::string(32, '\x11'));
  EXPECT_EQ(keys->Find(0xdeadbeef), nullptr);
}

TEST(EpisodeStateKeysTest, UpperCaseHexAndLongerKeysAreAccepted) {
  absl::StatusOr<EpisodeStateKeys> keys =
      EpisodeStateKeys::Parse(std::string(128, 'A'), "k.txt");
  ASSERT_TRUE(keys.ok()) << keys.status();
  EXPECT_EQ(keys->signing_key().secret, std::string(64, '\xaa'));
}

TEST(EpisodeStateKeysTest, ShortKeyIsRefusedNamingFileAndLine) {
  ExpectRefused("# keys\n" + kKeyA + "\n" + std::string(32, 'c') + "\n",
                "k.txt:3: key has 16 bytes, at least 32 are required (64 hex "
                "digits)");
}

TEST(EpisodeStateKeysTest, NonHexLineIsRefusedWithoutQuotingIt) {
  const std::string secretish = "my-secret-passphrase-" + std::string(50, 'x');
  absl::StatusOr<EpisodeStateKeys> keys =
      EpisodeStateKeys::Parse(secretish, "k.txt");
  ASSERT_FALSE(keys.ok());
  EXPECT_EQ(keys.status().message(),
            "k.txt:1: character 1 is not a hex digit (one hex key per line, "
            "e.g. from `openssl rand -hex 32`)");
  EXPECT_THAT(keys.status().message(), Not(HasSubstr("secret")));
}

TEST(EpisodeStateKeysTest, OddHexLengthIsRefused) {
  ExpectRefused(kKeyA + "1", "k.txt:1: odd number of hex digits (65)");
}

TEST(EpisodeStateKeysTest, RepeatedKeyIsRefused) {
  ExpectRefused(kKeyA + "\n" + kKeyB + "\n" + kKeyA,
                "k.txt:3: repeats an earlier key");
}

TEST(EpisodeStateKeysTest, FileWithoutKeyIsRefused) {
  ExpectRefused("# nothing yet\n\n", "k.txt: no key (one hex key per line)");
  ExpectRefused("", "k.txt: no key (one hex key per line)");
}

class EpisodeStateKeyFileTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char path[] = "/tmp/gcvla_state_keys_XXXXXX";
    const int fd = mkstemp(path);
    ASSERT_GE(fd, 0);
    close(fd);
    path_ = path;
    std::ofstream(path_) << kKeyA << "\n";
  }
  void TearDown() override { std::remove(path_.c_str()); }
  std::string path_;
};

TEST_F(EpisodeStateKeyFileTest, PrivateFileIsRead) {
  ASSERT_EQ(chmod(path_.c_str(), 0600), 0);
  absl::StatusOr<EpisodeStateKeys> keys = EpisodeStateKeys::ReadFile(path_);
  ASSERT_TRUE(keys.ok()) << keys.status();
  EXPECT_EQ(keys->keys().size(), 1u);
  ASSERT_EQ(chmod(path_.c_str(), 0640), 0);
  EXPECT_TRUE(EpisodeStateKeys::ReadFile(path_).ok());
}

TEST_F(EpisodeStateKeyFileTest, WorldReadableFileIsRefused) {
  ASSERT_EQ(chmod(path_.c_str(), 0644), 0);
  absl::StatusOr<EpisodeStateKeys> keys = EpisodeStateKeys::ReadFile(path_);
  ASSERT_FALSE(keys.ok());
  EXPECT_EQ(keys.status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(keys.status().message(),
            path_ +
                ": every user may read it (mode 0644), and it holds keys that "
                "sign episode states; chmod 600 it (or 640 with the server's "
                "own group)");
}

TEST_F(EpisodeStateKeyFileTest, MissingFileIsNotFound) {
  EXPECT_EQ(EpisodeStateKeys::ReadFile(path_ + ".missing").status().code(),
            absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace gcvla
