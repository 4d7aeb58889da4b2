// EpisodeState blob -> EpisodeStateCodec::Parse, Verify and Decode (the
// request path's steps; Decode(blob) must agree with them), on a codec
// without keys (sha256 tag) and one with an HMAC key. The first input byte
// picks the codec and whether the harness seals the rest: sealed, the
// harness appends the tag the codec expects (sha256, or HMAC-SHA256 under
// the test key, over u32 len(episode_id) | episode_id | bytes, as
// episode_state_codec.h documents), so mutations reach the layout and range
// checks behind the tag instead of stopping at it. An accepted blob is
// canonical: Encode of what it decodes to gives the same bytes back.
#include <openssl/hmac.h>
#include <openssl/sha.h>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>

#include "server/episode_state_codec.h"
#include "server/episode_state_keys.h"
#include "tests/fuzz/fuzz_util.h"

namespace gcvla {
namespace {

constexpr char kEpisodeId[] = "fuzz-episode";
constexpr char kKeyFile[] =
    "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff\n";

const EpisodeStateKeys& Keys() {
  static const EpisodeStateKeys* keys =
      new EpisodeStateKeys(*EpisodeStateKeys::Parse(kKeyFile, "fuzz"));
  return *keys;
}

std::string Tag(bool keyed, const std::string& signed_bytes) {
  std::string bound;
  const uint32_t n = sizeof(kEpisodeId) - 1;
  for (int i = 0; i < 4; ++i) bound.push_back(static_cast<char>(n >> (8 * i)));
  bound += kEpisodeId;
  bound += signed_bytes;
  unsigned char tag[EVP_MAX_MD_SIZE];
  unsigned int tag_bytes = SHA256_DIGEST_LENGTH;
  const auto* in = reinterpret_cast<const unsigned char*>(bound.data());
  if (keyed) {
    const std::string& secret = Keys().signing_key().secret;
    HMAC(EVP_sha256(), secret.data(), static_cast<int>(secret.size()), in,
         bound.size(), tag, &tag_bytes);
  } else {
    SHA256(in, bound.size(), tag);
  }
  return std::string(reinterpret_cast<const char*>(tag), tag_bytes);
}

}  // namespace
}  // namespace gcvla

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using gcvla::EpisodeStateCodec;
  if (size == 0) return 0;
  const bool sealed = data[0] & 1;
  const bool keyed = data[0] & 2;
  const gcvla::ModelConfig& config = gcvla::fuzz::TinyConfig();
  static const EpisodeStateCodec plain(
      "sha256:" + std::string(64, 'a'), config.gcrf_context_part_dim,
      gcvla::EpisodeStateKeys(), gcvla::fuzz::PreviousChunkFloats());
  static const EpisodeStateCodec signed_codec(
      "sha256:" + std::string(64, 'a'), config.gcrf_context_part_dim,
      gcvla::Keys(), gcvla::fuzz::PreviousChunkFloats());
  const EpisodeStateCodec& codec = keyed ? signed_codec : plain;
  std::string blob(reinterpret_cast<const char*>(data) + 1, size - 1);
  if (sealed) blob += gcvla::Tag(keyed, blob);

  // The request path's steps: Parse once, Verify, Decode what verified.
  const gcvla::ParsedEpisodeState state = EpisodeStateCodec::Parse(blob);
  if (state.status().ok() && !state.empty()) {
    FUZZ_CHECK(
        std::string(state.signed_bytes()) + std::string(state.tag()) == blob,
        "signed bytes and tag are not the blob");
    FUZZ_CHECK(state.h_flow_bytes().size() % 4 == 0 &&
                   state.previous_chunk_bytes().size() % 4 == 0,
               "float parts of %zu and %zu bytes", state.h_flow_bytes().size(),
               state.previous_chunk_bytes().size());
  }
  const absl::StatusOr<EpisodeStateCodec::VerifiedState> verified =
      codec.Verify(state, gcvla::kEpisodeId);
  FUZZ_CHECK(state.status().ok() || verified.status() == state.status(),
             "Verify did not pass on Parse's refusal");
  const absl::StatusOr<gcvla::FlowHistory> history =
      verified.ok() ? codec.Decode(*verified)
                    : absl::StatusOr<gcvla::FlowHistory>(verified.status());
  FUZZ_CHECK(history.status() == codec.Decode(blob, gcvla::kEpisodeId).status(),
             "the split path and Decode(blob) disagree");
  if (!history.ok()) {
    gcvla::fuzz::CheckRefusal(history.status(), "state.blob: ",
                              absl::StatusCode::kFailedPrecondition);
    return 0;
  }
  if (blob.empty()) {
    FUZZ_CHECK(history->step == 0 && history->h_flow.empty() &&
                   history->previous_chunk.empty(),
               "empty blob");
    return 0;
  }
  FUZZ_CHECK(history->step >= 0 && history->step < EpisodeStateCodec::kMaxStep,
             "step %lld", static_cast<long long>(history->step));
  FUZZ_CHECK(
      history->h_flow.empty() || static_cast<int>(history->h_flow.size()) ==
                                     config.gcrf_context_part_dim,
      "h_flow has %zu values", history->h_flow.size());
  for (float v : history->h_flow) {
    FUZZ_CHECK(
        std::isfinite(v) && std::fabs(v) <= EpisodeStateCodec::kMaxAbsHFlow,
        "h_flow value %g", v);
  }
  FUZZ_CHECK(history->previous_chunk.empty() ||
                 static_cast<int>(history->previous_chunk.size()) ==
                     gcvla::fuzz::PreviousChunkFloats(),
             "previous_chunk has %zu values", history->previous_chunk.size());
  for (float v : history->previous_chunk) {
    FUZZ_CHECK(std::isfinite(v) &&
                   std::fabs(v) <= EpisodeStateCodec::kMaxAbsPreviousChunk,
               "previous_chunk value %g", v);
  }
  FUZZ_CHECK(codec.Encode(*history, gcvla::kEpisodeId) == blob,
             "accepted a non-canonical blob");
  return 0;
}
