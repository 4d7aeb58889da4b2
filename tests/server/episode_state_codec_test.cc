// Tests for EpisodeStateCodec (the EpisodeState blob, unsigned and signed)
// and DefaultSeed.
#include "server/episode_state_codec.h"

#include <openssl/evp.h>
#include <openssl/hmac.h>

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
#include "tests/testing/episode_state_read_counts.h"

namespace gcvla {
namespace {

using ::gcvla::testing_util::ScopedEpisodeStateReadCounts;
using ::testing::HasSubstr;

const std::string kFingerprint = "sha256:" + std::string(64, 'a');
const std::string kOtherFingerprint = "sha256:" + std::string(64, 'b');
const std::string kEpisode = "episode-7";
constexpr int kPartDim = 32;
constexpr int kChunkFloats = 70;  // tiny: H_A 10 x 7 physical dims
constexpr int64_t kInt64Max = std::numeric_limits<int64_t>::max();

void PutLe(uint64_t value, int bytes, std::string* out) {
  for (int i = 0; i < bytes; ++i)
    out->push_back(char((value >> (8 * i)) & 0xff));
}

void PutFloats(const std::vector<float>& values, std::string* out) {
  PutLe(values.size(), 4, out);
  for (float v : values) {
    uint32_t bits;
    std::memcpy(&bits, &v, 4);
    PutLe(bits, 4, out);
  }
}

std::vector<float> Ramp(int n, float start = -3.0f) {
  std::vector<float> values;
  for (int i = 0; i < n; ++i) values.push_back(0.25f * i + start);
  return values;
}

// A previous chunk of the expected width.
std::vector<float> Chunk() { return Ramp(kChunkFloats, -8.0f); }

// A blob without its tag, written field by field independently of the
// codec, so a test can build any content the codec must refuse. Versions
// before 3 carry no previous chunk.
std::string Body(uint16_t version, uint16_t auth, uint32_t key_id,
                 const std::string& fingerprint, int64_t step,
                 const std::vector<float>& h_flow,
                 const std::vector<float>& chunk = Chunk()) {
  std::string blob = "GCES";
  PutLe(version, 2, &blob);
  PutLe(auth, 2, &blob);
  PutLe(key_id, 4, &blob);
  PutLe(fingerprint.size(), 2, &blob);
  blob += fingerprint;
  PutLe(uint64_t(step), 8, &blob);
  PutFloats(h_flow, &blob);
  if (version >= 3) PutFloats(chunk, &blob);
  return blob;
}

// What the tag covers: the episode id, length-prefixed, then the body.
std::string Bound(const std::string& episode_id, const std::string& body) {
  std::string bound;
  PutLe(episode_id.size(), 4, &bound);
  return bound + episode_id + body;
}

// An unsigned (auth 0) blob with its sha256 tag, as any client can make.
std::string ChecksummedBlob(int64_t step, const std::vector<float>& h_flow,
                            const std::string& episode_id = kEpisode,
                            const std::string& fingerprint = kFingerprint,
                            uint16_t version = 3,
                            const std::vector<float>& chunk = Chunk()) {
  const std::string body =
      Body(version, 0, 0, fingerprint, step, h_flow, chunk);
  return body + absl::HexStringToBytes(Sha256Hex(Bound(episode_id, body)));
}

// What the model hands on after step - 1: h_flow and the chunk it answered.
FlowHistory History(int64_t step) { return {step, Ramp(kPartDim), Chunk()}; }

std::string Hmac(const std::string& key, const std::string& bytes) {
  unsigned char mac[EVP_MAX_MD_SIZE];
  unsigned int mac_bytes = 0;
  HMAC(EVP_sha256(), key.data(), int(key.size()),
       reinterpret_cast<const unsigned char*>(bytes.data()), bytes.size(), mac,
       &mac_bytes);
  return std::string(reinterpret_cast<char*>(mac), mac_bytes);
}

EpisodeStateKeys Keys(const std::string& text) {
  absl::StatusOr<EpisodeStateKeys> keys = EpisodeStateKeys::Parse(text, "k");
  EXPECT_TRUE(keys.ok()) << keys.status();
  return keys.ok() ? *keys : EpisodeStateKeys();
}

const std::string kOldKeyHex = std::string(64, '1');
const std::string kNewKeyHex = std::string(64, '2');

void ExpectRefused(const EpisodeStateCodec& codec, const std::string& blob,
                   const std::string& episode_id, absl::StatusCode code,
                   const std::string& message) {
  absl::StatusOr<FlowHistory> decoded = codec.Decode(blob, episode_id);
  ASSERT_FALSE(decoded.ok());
  EXPECT_EQ(decoded.status().code(), code) << decoded.status();
  EXPECT_THAT(decoded.status().message(), HasSubstr(message));
}

class EpisodeStateCodecTest : public ::testing::Test {
 protected:
  EpisodeStateCodec codec_{kFingerprint, kPartDim, EpisodeStateKeys(),
                           kChunkFloats};

  void ExpectRefused(const std::string& blob, absl::StatusCode code,
                     const std::string& message) {
    gcvla::ExpectRefused(codec_, blob, kEpisode, code, message);
  }
};

TEST_F(EpisodeStateCodecTest, RoundTripIsBitExact) {
  FlowHistory history;
  history.step = 123456789;
  history.h_flow = Ramp(kPartDim);
  history.h_flow[0] = -0.0f;
  history.h_flow[1] = std::numeric_limits<float>::denorm_min();
  history.h_flow[2] = EpisodeStateCodec::kMaxAbsHFlow;
  history.h_flow[3] = 0.1f;
  history.previous_chunk = Chunk();
  history.previous_chunk[0] = -0.0f;
  history.previous_chunk[69] = -EpisodeStateCodec::kMaxAbsPreviousChunk;
  history.previous_chunk[5] = 1.0f / 3.0f;
  absl::StatusOr<FlowHistory> decoded =
      codec_.Decode(codec_.Encode(history, kEpisode), kEpisode);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 123456789);
  ASSERT_EQ(decoded->h_flow.size(), 32u);
  EXPECT_EQ(std::memcmp(decoded->h_flow.data(), history.h_flow.data(),
                        32 * sizeof(float)),
            0);
  EXPECT_TRUE(std::signbit(decoded->h_flow[0]));
  ASSERT_EQ(decoded->previous_chunk.size(), 70u);
  EXPECT_EQ(std::memcmp(decoded->previous_chunk.data(),
                        history.previous_chunk.data(), 70 * sizeof(float)),
            0);
  EXPECT_TRUE(std::signbit(decoded->previous_chunk[0]));
}

TEST_F(EpisodeStateCodecTest, EncodeWritesTheDocumentedLayout) {
  const std::string blob = codec_.Encode(History(3), kEpisode);
  // 4 magic + 2 version + 2 auth + 4 key id + 2 length + 71 fingerprint +
  // 8 step + 4 count + 128 floats + 4 count + 280 floats + 32 tag.
  ASSERT_EQ(blob.size(), 541u);
  EXPECT_EQ(blob, ChecksummedBlob(3, Ramp(kPartDim)));
  EXPECT_EQ(blob.substr(0, 14),
            std::string("GCES\x03\x00\x00\x00\x00\x00\x00\x00\x47\x00", 14));
}

TEST_F(EpisodeStateCodecTest, EmptyBlobIsEpisodeStart) {
  absl::StatusOr<FlowHistory> decoded = codec_.Decode("", kEpisode);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 0);
  EXPECT_TRUE(decoded->h_flow.empty());
}

TEST_F(EpisodeStateCodecTest, StepZeroWithoutHistoryRoundTrips) {
  absl::StatusOr<FlowHistory> decoded =
      codec_.Decode(codec_.Encode({}, kEpisode), kEpisode);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 0);
  EXPECT_TRUE(decoded->h_flow.empty());
}

TEST_F(EpisodeStateCodecTest, RefusesTooShortBlob) {
  ExpectRefused("GCES\x03", absl::StatusCode::kInvalidArgument,
                "state.blob: too short: 5 bytes, an episode state has at "
                "least 62");
  ExpectRefused("garbage", absl::StatusCode::kInvalidArgument,
                "state.blob: too short: 7 bytes");
}

TEST_F(EpisodeStateCodecTest, RefusesBadMagic) {
  std::string blob = codec_.Encode(History(2), kEpisode);
  blob[0] = 'X';
  ExpectRefused(blob, absl::StatusCode::kInvalidArgument,
                "state.blob: bad magic");
}

TEST_F(EpisodeStateCodecTest, RefusesUnsupportedVersionNamingIt) {
  ExpectRefused(ChecksummedBlob(2, Ramp(kPartDim), kEpisode, kFingerprint, 4),
                absl::StatusCode::kInvalidArgument,
                "state.blob: unsupported episode state version 4 (this "
                "server reads version 3)");
}

// A genuine state of the version before real-time chunking (no previous
// chunk): refused as a state this server cannot continue, saying why.
TEST_F(EpisodeStateCodecTest, VersionTwoStateIsRefusedNamingTheCause) {
  ExpectRefused(ChecksummedBlob(4, Ramp(kPartDim), kEpisode, kFingerprint, 2),
                absl::StatusCode::kFailedPrecondition,
                "state.blob: episode state version 2 (from a gcvla-serve "
                "before real-time chunking: it does not carry the previous "
                "action chunk) is no longer read, this server reads version "
                "3; start a new episode");
}

// The trigger: a version-1 state (sha256 over the blob, no episode
// binding) edited to step 2^63-1 and h_flow 3e38, checksum recomputed.
TEST_F(EpisodeStateCodecTest, ForgedVersionOneStateIsNoLongerRead) {
  std::string v1 = "GCES";
  PutLe(1, 2, &v1);
  PutLe(kFingerprint.size(), 2, &v1);
  v1 += kFingerprint;
  PutLe(uint64_t(kInt64Max), 8, &v1);
  PutLe(kPartDim, 4, &v1);
  const float big = 3e38f;
  uint32_t bits;
  std::memcpy(&bits, &big, 4);
  for (int i = 0; i < kPartDim; ++i) PutLe(bits, 4, &v1);
  v1 += absl::HexStringToBytes(Sha256Hex(v1));
  ExpectRefused(v1, absl::StatusCode::kFailedPrecondition,
                "state.blob: episode state version 1 (unsigned, from an older "
                "gcvla-serve) is no longer read, this server reads version 3; "
                "start a new episode");
}

TEST_F(EpisodeStateCodecTest, RefusesUnknownAuthKind) {
  std::string body = Body(3, 7, 0, kFingerprint, 2, Ramp(kPartDim));
  ExpectRefused(body + std::string(32, '\0'),
                absl::StatusCode::kInvalidArgument,
                "state.blob: unknown auth kind 7 (0: sha256 checksum, 1: "
                "HMAC-SHA256)");
}

TEST_F(EpisodeStateCodecTest, RefusesTruncatedBlob) {
  std::string blob = codec_.Encode(History(2), kEpisode);
  blob.pop_back();
  ExpectRefused(blob, absl::StatusCode::kInvalidArgument,
                "state.blob: truncated: 540 bytes, its header describes 541");
}

TEST_F(EpisodeStateCodecTest, RefusesFingerprintLengthPastTheEnd) {
  std::string blob = codec_.Encode(History(2), kEpisode);
  blob[12] = '\xff';  // fingerprint length 0xffff + 14 header bytes.
  blob[13] = '\xff';
  ExpectRefused(blob, absl::StatusCode::kInvalidArgument,
                "state.blob: truncated: 541 bytes, the fingerprint length "
                "alone needs 65593");
}

TEST_F(EpisodeStateCodecTest, RefusesHistoryCountPastTheEnd) {
  // h_flow's count (after 14 + 71 + 8 bytes) claims 100 floats: the
  // previous chunk's count would lie beyond the blob.
  std::vector<float> h_flow = Ramp(kPartDim);
  std::string body = Body(3, 0, 0, kFingerprint, 2, h_flow, {});
  body[93] = 100;
  ExpectRefused(body + std::string(32, '\0'),
                absl::StatusCode::kInvalidArgument,
                "state.blob: truncated: 261 bytes, its header describes at "
                "least 533");
}

TEST_F(EpisodeStateCodecTest, RefusesTrailingBytes) {
  ExpectRefused(codec_.Encode(History(2), kEpisode) + "xyz",
                absl::StatusCode::kInvalidArgument,
                "state.blob: 3 trailing bytes after the tag");
}

TEST_F(EpisodeStateCodecTest, RefusesChecksumMismatch) {
  std::string blob = codec_.Encode(History(2), kEpisode);
  blob[100] ^= 0x01;  // a bit inside h_flow
  ExpectRefused(blob, absl::StatusCode::kInvalidArgument,
                "state.blob: checksum mismatch: the episode state was edited, "
                "forged, corrupted or issued for another episode_id");
}

// The previous chunk is what real-time chunking steers toward: a client
// that edits it without recomputing the tag is refused.
TEST_F(EpisodeStateCodecTest, EditedPreviousChunkFailsTheChecksum) {
  std::string blob = codec_.Encode(History(2), kEpisode);
  blob[300] ^= 0x40;  // a bit inside previous_chunk (it starts at 229)
  ExpectRefused(blob, absl::StatusCode::kInvalidArgument,
                "state.blob: checksum mismatch");
}

TEST_F(EpisodeStateCodecTest, RefusesWrongPreviousChunkLength) {
  ExpectRefused(
      ChecksummedBlob(2, Ramp(kPartDim), kEpisode, kFingerprint, 3, Ramp(69)),
      absl::StatusCode::kInvalidArgument,
      "state.blob: previous_chunk has 69 floats at step 2, "
      "expected 70");
  ExpectRefused(
      ChecksummedBlob(2, Ramp(kPartDim), kEpisode, kFingerprint, 3, {}),
      absl::StatusCode::kInvalidArgument,
      "state.blob: previous_chunk has 0 floats at step 2, "
      "expected 70");
}

TEST_F(EpisodeStateCodecTest, PreviousChunkIsRangeChecked) {
  std::vector<float> chunk = Chunk();
  chunk[12] = std::numeric_limits<float>::infinity();
  ExpectRefused(
      ChecksummedBlob(2, Ramp(kPartDim), kEpisode, kFingerprint, 3, chunk),
      absl::StatusCode::kInvalidArgument,
      "state.blob: previous_chunk[12] is not finite (inf)");
  chunk[12] = -2e4f;
  ExpectRefused(
      ChecksummedBlob(2, Ramp(kPartDim), kEpisode, kFingerprint, 3, chunk),
      absl::StatusCode::kInvalidArgument,
      "state.blob: previous_chunk[12] = -20000 is outside [-10000, "
      "10000]");
}

TEST_F(EpisodeStateCodecTest, StateOfAnotherEpisodeFailsTheChecksum) {
  const std::string blob = codec_.Encode(History(2), kEpisode);
  gcvla::ExpectRefused(codec_, blob, "episode-8",
                       absl::StatusCode::kInvalidArgument,
                       "state.blob: checksum mismatch");
}

TEST_F(EpisodeStateCodecTest, RefusesNonFiniteHistory) {
  std::vector<float> h_flow = Ramp(kPartDim);
  h_flow[5] = std::numeric_limits<float>::infinity();
  ExpectRefused(ChecksummedBlob(2, h_flow), absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow[5] is not finite (inf)");
  h_flow[5] = std::nanf("");
  ExpectRefused(ChecksummedBlob(2, h_flow), absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow[5] is not finite (nan)");
}

// The trigger on the current format: checksum recomputed.
TEST_F(EpisodeStateCodecTest, HugeHistoryValueIsRefusedNamingItsIndex) {
  std::vector<float> h_flow = Ramp(kPartDim);
  h_flow[7] = 3e38f;
  ExpectRefused(ChecksummedBlob(2, h_flow), absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow[7] = 3e+38 is outside [-10000, 10000]");
  h_flow[7] = -10001.0f;
  ExpectRefused(ChecksummedBlob(2, h_flow), absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow[7] = -10001 is outside [-10000, 10000]");
  h_flow[7] = -10000.0f;
  EXPECT_TRUE(codec_.Decode(ChecksummedBlob(2, h_flow), kEpisode).ok());
}

TEST_F(EpisodeStateCodecTest, StepOutsideRangeIsRefusedWhateverTheChecksum) {
  ExpectRefused(ChecksummedBlob(kInt64Max, Ramp(kPartDim)),
                absl::StatusCode::kInvalidArgument,
                "state.blob: step 9223372036854775807 is outside [0, "
                "1000000000)");
  ExpectRefused(ChecksummedBlob(-1, Ramp(kPartDim)),
                absl::StatusCode::kInvalidArgument,
                "state.blob: step -1 is outside [0, 1000000000)");
  ExpectRefused(ChecksummedBlob(EpisodeStateCodec::kMaxStep, Ramp(kPartDim)),
                absl::StatusCode::kInvalidArgument,
                "state.blob: step 1000000000 is outside [0, 1000000000)");
  absl::StatusOr<FlowHistory> last = codec_.Decode(
      ChecksummedBlob(EpisodeStateCodec::kMaxStep - 1, Ramp(kPartDim)),
      kEpisode);
  ASSERT_TRUE(last.ok()) << last.status();
  EXPECT_EQ(last->step, 999999999);
}

TEST_F(EpisodeStateCodecTest, RefusesWrongHistoryLength) {
  ExpectRefused(ChecksummedBlob(2, Ramp(31)),
                absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow has 31 floats at step 2, expected 32");
}

TEST_F(EpisodeStateCodecTest, RefusesEmptyHistoryAfterEpisodeStart) {
  ExpectRefused(ChecksummedBlob(4, {}), absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow has 0 floats at step 4, expected 32");
}

TEST_F(EpisodeStateCodecTest, ForeignFingerprintIsFailedPrecondition) {
  EpisodeStateCodec other(kOtherFingerprint, kPartDim);
  ExpectRefused(
      other.Encode(History(2), kEpisode), absl::StatusCode::kFailedPrecondition,
      "state.blob: episode state is from model " + kOtherFingerprint +
          ", this server runs " + kFingerprint + "; start a new episode");
}

TEST_F(EpisodeStateCodecTest, ForeignFingerprintIsCutAndEscapedInTheMessage) {
  const std::string hostile = std::string(1000, 'f') + "\n";
  absl::StatusOr<FlowHistory> decoded = codec_.Decode(
      ChecksummedBlob(2, Ramp(kPartDim), kEpisode, hostile), kEpisode);
  ASSERT_EQ(decoded.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(decoded.status().message(),
              HasSubstr(std::string(128, 'f') + "...[+873 bytes]"));
  EXPECT_LT(decoded.status().message().size(), 400u);
}

TEST_F(EpisodeStateCodecTest, SignedStateIsRefusedWithoutKeys) {
  EpisodeStateCodec signing(kFingerprint, kPartDim, Keys(kOldKeyHex));
  ExpectRefused(signing.Encode(History(2), kEpisode),
                absl::StatusCode::kFailedPrecondition,
                "state.blob: episode state is signed (key id ");
  ExpectRefused(signing.Encode(History(2), kEpisode),
                absl::StatusCode::kFailedPrecondition,
                ") and this server has no --state_key_file to verify it; "
                "start a new episode");
}

TEST_F(EpisodeStateCodecTest, DescriptionSaysIntegrityCheckedOnly) {
  EXPECT_THAT(codec_.Description(),
              HasSubstr("episode states are integrity-checked only (sha256), "
                        "not authenticated"));
  EXPECT_THAT(codec_.Description(), HasSubstr("--state_key_file"));
  EXPECT_FALSE(codec_.authenticated());
}

// ---- Signed states (--state_key_file) -------------------------------------

class SignedEpisodeStateTest : public ::testing::Test {
 protected:
  EpisodeStateKeys old_keys_ = Keys(kOldKeyHex);
  EpisodeStateKeys rotated_keys_ = Keys(kNewKeyHex + "\n" + kOldKeyHex);
  EpisodeStateCodec old_{kFingerprint, kPartDim, old_keys_, kChunkFloats};
  EpisodeStateCodec rotated_{kFingerprint, kPartDim, rotated_keys_,
                             kChunkFloats};

  // A blob signed with the old key, whatever it holds: what a holder of
  // the key (or a server with a bug) could write.
  std::string SignedWithOldKey(int64_t step, const std::vector<float>& h_flow,
                               const std::vector<float>& chunk = Chunk()) {
    const std::string body = Body(3, 1, old_keys_.signing_key().id,
                                  kFingerprint, step, h_flow, chunk);
    return body + Hmac(old_keys_.signing_key().secret, Bound(kEpisode, body));
  }
};

TEST_F(SignedEpisodeStateTest, RoundTripIsBitExactAndTagIsHmacSha256) {
  const FlowHistory history = History(41);
  const std::string blob = old_.Encode(history, kEpisode);
  EXPECT_EQ(blob, SignedWithOldKey(41, Ramp(kPartDim)));
  EXPECT_EQ(blob.substr(4, 4), std::string("\x03\x00\x01\x00", 4));
  absl::StatusOr<FlowHistory> decoded = old_.Decode(blob, kEpisode);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 41);
  EXPECT_EQ(decoded->h_flow, history.h_flow);
  EXPECT_EQ(decoded->previous_chunk, history.previous_chunk);
}

TEST_F(SignedEpisodeStateTest, KeyIdIsTheSha256PrefixOfTheKey) {
  // sha256 of 32 bytes of 0x11 begins 02d449a3 (Python hashlib).
  EXPECT_EQ(KeyIdHex(old_keys_.signing_key().id), "02d449a3");
  EXPECT_EQ(std::string(old_.Encode({}, kEpisode).substr(8, 4)),
            std::string("\x02\xd4\x49\xa3", 4));
}

TEST_F(SignedEpisodeStateTest, OldKeysStateVerifiesAfterRotation) {
  const std::string from_old = old_.Encode(History(5), kEpisode);
  absl::StatusOr<FlowHistory> decoded = rotated_.Decode(from_old, kEpisode);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 5);
  // The rotated server signs with the new key, which the old one lacks.
  const std::string from_rotated = rotated_.Encode(History(6), kEpisode);
  EXPECT_NE(from_rotated.substr(8, 4), from_old.substr(8, 4));
  ExpectRefused(old_, from_rotated, kEpisode,
                absl::StatusCode::kFailedPrecondition,
                "state.blob: episode state is signed with key id " +
                    KeyIdHex(rotated_keys_.signing_key().id) +
                    ", which this server does not hold; start a new episode");
}

TEST_F(SignedEpisodeStateTest, EditedByteIsRefused) {
  std::string blob = old_.Encode(History(2), kEpisode);
  blob[110] ^= 0x01;  // a bit inside h_flow
  ExpectRefused(old_, blob, kEpisode, absl::StatusCode::kInvalidArgument,
                "state.blob: signature does not verify: the episode state was "
                "edited, forged, corrupted or issued for another episode_id; "
                "send next_state back unchanged, with the episode_id it was "
                "issued for");
}

// An attacker edits step and h_flow and recomputes the sha256 tag.
TEST_F(SignedEpisodeStateTest, ForgedStateWithRecomputedChecksumIsRefused) {
  std::vector<float> h_flow = Ramp(kPartDim);
  h_flow[0] = 3e38f;
  const std::string body =
      Body(3, 1, old_keys_.signing_key().id, kFingerprint, kInt64Max, h_flow);
  const std::string forged =
      body + absl::HexStringToBytes(Sha256Hex(Bound(kEpisode, body)));
  ExpectRefused(old_, forged, kEpisode, absl::StatusCode::kInvalidArgument,
                "state.blob: signature does not verify");
  // Or made into an unsigned state: this server takes only signed ones.
  ExpectRefused(old_, ChecksummedBlob(kInt64Max, h_flow), kEpisode,
                absl::StatusCode::kFailedPrecondition,
                "state.blob: episode state is not signed and this server "
                "accepts only signed states (--state_key_file); start a new "
                "episode");
}

TEST_F(SignedEpisodeStateTest, ReplayIntoAnotherEpisodeIsRefused) {
  const std::string blob = old_.Encode(History(2), kEpisode);
  ExpectRefused(old_, blob, "episode-8", absl::StatusCode::kInvalidArgument,
                "state.blob: signature does not verify");
  // A prefix of the id does not verify either (the length is bound).
  ExpectRefused(old_, blob, "episode-", absl::StatusCode::kInvalidArgument,
                "state.blob: signature does not verify");
}

TEST_F(SignedEpisodeStateTest, OtherModelsStateIsFailedPrecondition) {
  EpisodeStateCodec other_model(kOtherFingerprint, kPartDim, old_keys_);
  ExpectRefused(old_, other_model.Encode(History(2), kEpisode), kEpisode,
                absl::StatusCode::kFailedPrecondition,
                "state.blob: episode state is from model " + kOtherFingerprint +
                    ", this server runs " + kFingerprint +
                    "; start a new episode");
}

TEST_F(SignedEpisodeStateTest, UnknownKeyIdIsFailedPrecondition) {
  std::string blob = old_.Encode(History(2), kEpisode);
  blob.replace(8, 4, "\xde\xad\xbe\xef", 4);
  ExpectRefused(old_, blob, kEpisode, absl::StatusCode::kFailedPrecondition,
                "state.blob: episode state is signed with key id deadbeef, "
                "which this server does not hold; start a new episode");
}

// Defence in depth: a leaked key still cannot push the step past its bound
// or feed the model huge history values.
TEST_F(SignedEpisodeStateTest, SignedStateIsStillRangeChecked) {
  ExpectRefused(old_, SignedWithOldKey(kInt64Max, Ramp(kPartDim)), kEpisode,
                absl::StatusCode::kInvalidArgument,
                "state.blob: step 9223372036854775807 is outside [0, "
                "1000000000)");
  std::vector<float> h_flow = Ramp(kPartDim);
  h_flow[31] = 3e38f;
  ExpectRefused(old_, SignedWithOldKey(2, h_flow), kEpisode,
                absl::StatusCode::kInvalidArgument,
                "state.blob: h_flow[31] = 3e+38 is outside [-10000, 10000]");
  std::vector<float> chunk = Chunk();
  chunk[3] = std::nanf("");
  ExpectRefused(old_, SignedWithOldKey(2, Ramp(kPartDim), chunk), kEpisode,
                absl::StatusCode::kInvalidArgument,
                "state.blob: previous_chunk[3] is not finite (nan)");
}

// A chunk the client would like the server to steer toward, in a state it
// forged with a recomputed sha256 tag or edited under the signature.
TEST_F(SignedEpisodeStateTest, ForgedOrEditedPreviousChunkIsRefused) {
  std::vector<float> injected = Chunk();
  injected[0] = 5.0f;
  const std::string body = Body(3, 1, old_keys_.signing_key().id, kFingerprint,
                                2, Ramp(kPartDim), injected);
  ExpectRefused(old_,
                body + absl::HexStringToBytes(Sha256Hex(Bound(kEpisode, body))),
                kEpisode, absl::StatusCode::kInvalidArgument,
                "state.blob: signature does not verify");
  std::string genuine = old_.Encode(History(2), kEpisode);
  genuine[232] ^= 0x01;  // previous_chunk[0]
  ExpectRefused(old_, genuine, kEpisode, absl::StatusCode::kInvalidArgument,
                "state.blob: signature does not verify");
}

TEST_F(SignedEpisodeStateTest, DescriptionNamesSigningAndVerifyingKeyIds) {
  EXPECT_TRUE(rotated_.authenticated());
  // sha256 of 32 bytes of 0x22 begins 9f72ea0c.
  EXPECT_EQ(rotated_.Description(),
            "episode states are signed with HMAC-SHA256 key id 9f72ea0c; 2 "
            "keys verify (9f72ea0c, 02d449a3)");
}

// The request path reads a state once: Parse keeps the header's fields and
// the parts' places, and Verify and Decode read only that value.
TEST_F(EpisodeStateCodecTest, ParseReadsTheHeaderOnceForVerifyAndDecode) {
  const std::string blob = ChecksummedBlob(5, Ramp(kPartDim));
  ScopedEpisodeStateReadCounts counts;
  const ParsedEpisodeState state = EpisodeStateCodec::Parse(blob);
  ASSERT_TRUE(state.status().ok()) << state.status();
  EXPECT_FALSE(state.empty());
  EXPECT_EQ(state.version(), EpisodeStateCodec::kVersion);
  EXPECT_EQ(state.auth(), 0);
  EXPECT_EQ(state.key_id(), 0u);
  EXPECT_EQ(state.fingerprint(), kFingerprint);
  EXPECT_EQ(state.step(), 5);
  EXPECT_EQ(state.h_flow_bytes().size(), 4u * kPartDim);
  EXPECT_EQ(state.previous_chunk_bytes().size(), 4u * kChunkFloats);
  EXPECT_EQ(std::string(state.signed_bytes()) + std::string(state.tag()), blob);
  absl::StatusOr<EpisodeStateCodec::VerifiedState> verified =
      codec_.Verify(state, kEpisode);
  ASSERT_TRUE(verified.ok()) << verified.status();
  absl::StatusOr<FlowHistory> decoded = codec_.Decode(*verified);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 5);
  EXPECT_EQ(decoded->h_flow, Ramp(kPartDim));
  EXPECT_EQ(decoded->previous_chunk, Chunk());
  EXPECT_EQ(counts.parses(), 1);
  EXPECT_EQ(counts.tag_checks(), 1);
}

TEST_F(EpisodeStateCodecTest, DecodeOfABlobParsesItAndChecksItsTagOnce) {
  const std::string blob = codec_.Encode(History(3), kEpisode);
  ScopedEpisodeStateReadCounts counts;
  ASSERT_TRUE(codec_.Decode(blob, kEpisode).ok());
  EXPECT_EQ(counts.parses(), 1);
  EXPECT_EQ(counts.tag_checks(), 1);
}

// A malformed state's refusal is Decode's, kept for the decoder to report
// in field order; no tag is computed over it.
TEST_F(EpisodeStateCodecTest, MalformedStateIsRefusedByParseWithoutATag) {
  for (const std::string& blob :
       {std::string("garbage"), ChecksummedBlob(1, Ramp(kPartDim)) + "x",
        ChecksummedBlob(1, Ramp(kPartDim), kEpisode, kFingerprint, 2)}) {
    ScopedEpisodeStateReadCounts counts;
    const ParsedEpisodeState state = EpisodeStateCodec::Parse(blob);
    const absl::Status decoded = codec_.Decode(blob, kEpisode).status();
    ASSERT_FALSE(state.status().ok());
    EXPECT_EQ(state.status(), decoded);
    EXPECT_EQ(codec_.Verify(state, kEpisode).status(), decoded);
    EXPECT_EQ(counts.tag_checks(), 0);
  }
}

TEST_F(EpisodeStateCodecTest, EmptyStateVerifiesAndDecodesToAnEpisodeStart) {
  ScopedEpisodeStateReadCounts counts;
  const ParsedEpisodeState state = EpisodeStateCodec::Parse("");
  EXPECT_TRUE(state.empty());
  absl::StatusOr<EpisodeStateCodec::VerifiedState> verified =
      codec_.Verify(state, kEpisode);
  ASSERT_TRUE(verified.ok()) << verified.status();
  absl::StatusOr<FlowHistory> decoded = codec_.Decode(*verified);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->step, 0);
  EXPECT_TRUE(decoded->h_flow.empty());
  EXPECT_EQ(counts.tag_checks(), 0);
}

// What one codec verified (under its keys) another does not decode.
TEST_F(EpisodeStateCodecTest, OnlyTheVerifyingCodecDecodesAState) {
  const EpisodeStateCodec twin(kFingerprint, kPartDim, EpisodeStateKeys(),
                               kChunkFloats);
  const std::string blob = codec_.Encode(History(2), kEpisode);
  absl::StatusOr<EpisodeStateCodec::VerifiedState> verified =
      twin.Verify(EpisodeStateCodec::Parse(blob), kEpisode);
  ASSERT_TRUE(verified.ok()) << verified.status();
  absl::StatusOr<FlowHistory> decoded = codec_.Decode(*verified);
  ASSERT_FALSE(decoded.ok());
  EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInternal);
  EXPECT_TRUE(twin.Decode(*verified).ok());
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
