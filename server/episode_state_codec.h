// EpisodeStateCodec: turns the FlowHistory one replan hands to the next into
// the opaque EpisodeState blob a client sends back, and checks it on return.
// Owns the model fingerprint and the episode-state keys it binds into every
// blob, and the h_flow and previous-chunk widths it expects. Immutable
// after construction; safe from any thread.
#ifndef GCVLA_SERVER_EPISODE_STATE_CODEC_H_
#define GCVLA_SERVER_EPISODE_STATE_CODEC_H_

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "models/act_types.h"
#include "server/episode_state_keys.h"

namespace gcvla {

// Blob layout (little-endian), version 3:
//   "GCES" | u16 version | u16 auth | u32 key_id |
//   u16 n + n fingerprint bytes | i64 step |
//   u32 count + count float32 h_flow |
//   u32 chunk_count + chunk_count float32 previous_chunk | 32-byte tag.
// previous_chunk is the chunk the response answered, normalized, on the
// physical dims (H_A x P row-major): what real-time chunking inpaints the
// next chunk toward. Being the server's own answer inside the tag, a
// client cannot make the server steer toward a chunk it was not given.
// Version 2 (no previous_chunk) and version 1 are refused.
// The tag covers  u32 len(episode_id) | episode_id | every byte before it:
//   auth 1 (with keys): HMAC-SHA256 under the key `key_id` names. Only a
//     holder of the key file can write a blob this server accepts.
//   auth 0 (no keys): sha256, key_id 0. It catches corruption, truncation
//     and a state sent with another episode_id, but a client can recompute
//     it: the state is integrity-checked, not authenticated.
// Either way, every decoded step and h_flow value is range-checked.
class EpisodeStateCodec {
 public:
  static constexpr uint16_t kVersion = 3;
  // A decoded step lies in [0, kMaxStep), so the next one (step + 1) can
  // neither overflow nor leave the range unnoticed: at 10 replans a
  // second, 1e9 steps is three years of one episode.
  static constexpr int64_t kMaxStep = 1'000'000'000;
  // Largest |h_flow[i]| decoded. The model writes a linear projection of a
  // normalized chunk and a correction bounded by epsilon: O(1) values.
  static constexpr float kMaxAbsHFlow = 1e4f;
  // Largest |previous_chunk[i]| decoded: a normalized chunk, O(1) values.
  static constexpr float kMaxAbsPreviousChunk = 1e4f;

  // `model_fingerprint` ("sha256:<hex>") is written into and required of
  // every blob; `h_flow_dim` is the model's gcrf_context_part_dim, and
  // `previous_chunk_floats` its action_horizon x physical dims (0: states
  // carry no chunk, for tests of the rest). With `keys`, blobs are signed
  // with keys.signing_key() and verified with any of them; without, they
  // carry a sha256 checksum.
  EpisodeStateCodec(std::string model_fingerprint, int h_flow_dim,
                    EpisodeStateKeys keys = EpisodeStateKeys(),
                    int previous_chunk_floats = 0);

  // The blob for `history`, bound to `episode_id`.
  std::string Encode(const FlowHistory& history,
                     absl::string_view episode_id) const;

  // An empty blob is an episode start: step 0, empty h_flow. Anything else
  // must be a blob Encode wrote for `episode_id`. INVALID_ARGUMENT
  // "state.blob: ..." when it is malformed, does not verify (edited,
  // forged, or from another episode) or holds an out-of-range step or
  // h_flow or previous_chunk; FAILED_PRECONDITION when it may be genuine
  // but this server cannot continue it: another model, a key this server
  // does not hold, a signed state without keys or an unsigned one with
  // them, version 1 or 2 (from an older server).
  absl::StatusOr<FlowHistory> Decode(absl::string_view blob,
                                     absl::string_view episode_id) const;

  // The model fingerprint a non-empty blob names, NOT verified (Decode by
  // the codec of that model verifies the blob): to route a step to the
  // model version its episode started on. INVALID_ARGUMENT as Decode for a
  // malformed blob.
  static absl::StatusOr<std::string> Fingerprint(absl::string_view blob);
  // OK when a non-empty `blob` is well formed and its tag verifies for
  // `episode_id` under this codec's keys, whatever model it names; the
  // errors are Decode's.
  absl::Status Verify(absl::string_view blob,
                      absl::string_view episode_id) const;

  const std::string& model_fingerprint() const { return model_fingerprint_; }
  bool authenticated() const { return !keys_.empty(); }
  // One sentence for the start-up log: how states are protected.
  std::string Description() const;

 private:
  // The tag of `signed_bytes` (the blob without its tag) for `episode_id`,
  // under `key` (HMAC-SHA256) or, when null, sha256.
  static std::string Tag(const EpisodeStateKeys::Key* key,
                         absl::string_view episode_id,
                         absl::string_view signed_bytes);
  // OK when `blob`'s tag is one this server would have written.
  absl::Status VerifyTag(absl::string_view blob, uint16_t auth, uint32_t key_id,
                         absl::string_view episode_id) const;

  std::string model_fingerprint_;
  int h_flow_dim_;
  int previous_chunk_floats_;
  EpisodeStateKeys keys_;
};

// The x_0 seed of a request without an explicit one: the first 8 bytes
// (little-endian) of sha256(episode_id + '\0' + decimal step). Any replica
// computes the same seed for the same episode step.
uint64_t DefaultSeed(absl::string_view episode_id, int64_t step);

}  // namespace gcvla

#endif  // GCVLA_SERVER_EPISODE_STATE_CODEC_H_
