// Tests for EpisodeStateCodec (the EpisodeState blob) and DefaultSeed.
#include "server/episode_state_codec.h"

#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/escaping.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "models/package/sha256.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;

const std::string kFingerprint = "sha256:" + std::string(64, 'a');
const std::string kOtherFingerprint = "sha256:" + std::string(64, 'b');
constexpr int kPartDim = 32;

void PutLe(uint64_t value, int bytes, std::string* out) {
  for (int i = 0; i < bytes; ++i)
    out->push_back(char((value >> (8 * i)) & 0xff));
}

// Writes a blob field by field, independently of the codec, and signs it, so
// a test can build any header the codec must refuse behind a valid checksum.
std::string SignedBlob(uint16_t version, const std::string& fingerprint,
                       int64_t step, const std::vector<float>& h_flow) {
  std::string blob = "GCES";
  PutLe(version, 2, &blob);
  PutLe(fingerprint.size(), 2, &blob);
  blob += fingerprint;
  PutLe(uint64_t(step), 8, &blob);
  PutLe(h_flow.size(), 4, &blob);
  for (float v : h_flow) {
    uint32_t bits;
    std::memcpy(&bits, &v, 4);
    PutLe(bits, 4, &blob);
  }
  return blob + absl::HexStringToBytes(Sha256Hex(blob));
}

std::vector<float> Ramp(int n) {
  std::vector<float> values;
  for (int i = 0; i < n; ++i) values.push_back(0.25f * i - 3.0f);
  return values;
}

class EpisodeStateCodecTest : public ::testing::Test {
 protected:
  EpisodeStateCodec codec_{kFingerprint, kPartDim};

  void ExpectRefused(const std::string& blob, absl::StatusCode code,
                     const std::string& message) {
    absl::StatusOr<FlowHistory> decoded = codec_.Decode(blob);
    ASSERT_FALSE(decoded.ok());
    EXPECT_EQ(decoded.status().code(), code) << decoded.status();
    EXPECT_THAT(decoded.status().message(), HasSubstr(message));
  }
};

TEST_F(EpisodeStateCodecTest, RoundTripIsBitExact) {
  FlowHistory history;
  history.step = 123456789012;
  history.h_flow = Ramp(kPartDim);
  history.h_flow[0] = -0.0f;
  history.h_flow[1] = std::numeric_limits<float>::denorm_min();
  history.h_flow[2] = std::numeric_limits<float>::max();
  history.h_flow[3] = 0.1f;
  absl::StatusOr<FlowHistory> decoded = codec_.Decode(codec_.Encode(history));
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 123456789012);
  ASSERT_EQ(decoded->h_flow.size(), 32u);
  EXPECT_EQ(std::memcmp(decoded->h_flow.data(), history.h_flow.data(),
                        32 * sizeof(float)),
            0);
  EXPECT_TRUE(std::signbit(decoded->h_flow[0]));
}

TEST_F(EpisodeStateCodecTest, EncodeWritesTheDocumentedLayout) {
  FlowHistory history{3, Ramp(kPartDim)};
  const std::string blob = codec_.Encode(history);
  // 4 magic + 2 version + 2 length + 71 fingerprint + 8 step + 4 count +
  // 128 floats + 32 checksum.
  ASSERT_EQ(blob.size(), 251u);
  EXPECT_EQ(blob, SignedBlob(1, kFingerprint, 3, Ramp(kPartDim)));
  EXPECT_EQ(blob.substr(0, 8), std::string("GCES\x01\x00\x47\x00", 8));
}

TEST_F(EpisodeStateCodecTest, EmptyBlobIsEpisodeStart) {
  absl::StatusOr<FlowHistory> decoded = codec_.Decode("");
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 0);
  EXPECT_TRUE(decoded->h_flow.empty());
}

TEST_F(EpisodeStateCodecTest, StepZeroWithoutHistoryRoundTrips) {
  absl::StatusOr<FlowHistory> decoded = codec_.Decode(codec_.Encode({}));
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 0);
  EXPECT_TRUE(decoded->h_flow.empty());
}

TEST_F(EpisodeStateCodecTest, RefusesTooShortBlob) {
  ExpectRefused("GCES\x01", absl::StatusCode::kInvalidArgument,
                "state.blob: too short: 5 bytes, an episode state has at "
                "least 52");
}

TEST_F(EpisodeStateCodecTest, RefusesBadMagic) {
  std::string blob = codec_.Encode({2, Ramp(kPartDim)});
  blob[0] = 'X';
  ExpectRefused(blob, absl::StatusCode::kInvalidArgument,
                "state.blob: bad magic");
}

TEST_F(EpisodeStateCodecTest, RefusesUnsupportedVersionNamingIt) {
  ExpectRefused(SignedBlob(2, kFingerprint, 2, Ramp(kPartDim)),
                absl::StatusCode::kInvalidArgument,
                "state.blob: unsupported episode state version 2 (this "
                "server reads version 1)");
}

TEST_F(EpisodeStateCodecTest, RefusesTruncatedBlob) {
  std::string blob = codec_.Encode({2, Ramp(kPartDim)});
  blob.pop_back();
  ExpectRefused(blob, absl::StatusCode::kInvalidArgument,
                "state.blob: truncated: 250 bytes, its header describes 251");
}

TEST_F(EpisodeStateCodecTest, RefusesFingerprintLengthPastTheEnd) {
  std::string blob = codec_.Encode({2, Ramp(kPartDim)});
  blob[6] = '\xff';  // fingerprint length 0x00ff + 8 header bytes.
  ExpectRefused(blob, absl::StatusCode::kInvalidArgument,
                "state.blob: truncated: 251 bytes, the fingerprint length "
                "alone needs 307");
}

TEST_F(EpisodeStateCodecTest, RefusesTrailingBytes) {
  ExpectRefused(codec_.Encode({2, Ramp(kPartDim)}) + "xyz",
                absl::StatusCode::kInvalidArgument,
                "state.blob: 3 trailing bytes after the checksum");
}

TEST_F(EpisodeStateCodecTest, RefusesChecksumMismatch) {
  std::string blob = codec_.Encode({2, Ramp(kPartDim)});
  blob[100] ^= 0x01;  // a bit inside h_flow
  ExpectRefused(blob, absl::StatusCode::kInvalidArgument,
                "state.blob: checksum mismatch");
}

TEST_F(EpisodeStateCodecTest, RefusesNonFiniteHistory) {
  std::vector<float> h_flow = Ramp(kPartDim);
  h_flow[5] = std::numeric_limits<float>::infinity();
  ExpectRefused(SignedBlob(1, kFingerprint, 2, h_flow),
                absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow[5] is not finite (inf)");
  h_flow[5] = std::nanf("");
  ExpectRefused(SignedBlob(1, kFingerprint, 2, h_flow),
                absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow[5] is not finite (nan)");
}

TEST_F(EpisodeStateCodecTest, RefusesNegativeStep) {
  ExpectRefused(SignedBlob(1, kFingerprint, -1, Ramp(kPartDim)),
                absl::StatusCode::kInvalidArgument,
                "state.blob: step -1 is negative");
}

TEST_F(EpisodeStateCodecTest, RefusesWrongHistoryLength) {
  ExpectRefused(SignedBlob(1, kFingerprint, 2, Ramp(31)),
                absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow has 31 floats at step 2, expected 32");
}

TEST_F(EpisodeStateCodecTest, RefusesEmptyHistoryAfterEpisodeStart) {
  ExpectRefused(SignedBlob(1, kFingerprint, 4, {}),
                absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow has 0 floats at step 4, expected 32");
}

TEST_F(EpisodeStateCodecTest, ForeignFingerprintIsFailedPrecondition) {
  EpisodeStateCodec other(kOtherFingerprint, kPartDim);
  ExpectRefused(
      other.Encode({2, Ramp(kPartDim)}), absl::StatusCode::kFailedPrecondition,
      "state.blob: episode state is from model " + kOtherFingerprint +
          ", this server runs " + kFingerprint + "; start a new episode");
}

TEST(DefaultSeedTest, MatchesSha256OfEpisodeAndStep) {
  // First 8 bytes (little-endian) of sha256("ep-1\0" "0"), from Python's
  // hashlib: another server or a client can recompute it.
  EXPECT_EQ(DefaultSeed("ep-1", 0), 2327586027905488466ull);
  EXPECT_EQ(DefaultSeed("ep-1", 1), 9433508298993239275ull);
  EXPECT_EQ(DefaultSeed("ep-2", 0), 17187283373589932091ull);
}

TEST(DefaultSeedTest, IsDeterministicAndDiffersByStepAndEpisode) {
  EXPECT_EQ(DefaultSeed("episode-42", 7), DefaultSeed("episode-42", 7));
  EXPECT_NE(DefaultSeed("episode-42", 7), DefaultSeed("episode-42", 8));
  EXPECT_NE(DefaultSeed("episode-42", 7), DefaultSeed("episode-43", 7));
  // The separator keeps ("a1", 2) and ("a", 12) apart.
  EXPECT_NE(DefaultSeed("a1", 2), DefaultSeed("a", 12));
}

}  // namespace
}  // namespace gcvla
