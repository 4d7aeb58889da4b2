// EpisodeStateCodec: turns the FlowHistory one replan hands to the next into
// the opaque EpisodeState blob a client sends back, and checks it on return:
// Parse (once, where a request enters), Verify (the tag), Decode.
// Owns the model fingerprint and the episode-state keys it binds into every
// blob, and the h_flow and previous-chunk widths it expects. Immutable
// after construction; safe from any thread.
#ifndef GCVLA_SERVER_EPISODE_STATE_CODEC_H_
#define GCVLA_SERVER_EPISODE_STATE_CODEC_H_

#include <atomic>
#include <cstdint>
#include <string>
#include <utility>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "models/act_types.h"
#include "server/episode_state_keys.h"
#include "server/parsed_episode_state.h"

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

  // A request's state read once, where the request enters: length, magic,
  // version, auth kind and exact size checked, the header's fields and the
  // parts' places kept; NOT verified. Never fails: a malformed blob's
  // refusal (Decode's INVALID_ARGUMENT, or FAILED_PRECONDITION for version 1
  // or 2) is the result's status(). An empty blob is an episode start.
  static ParsedEpisodeState Parse(absl::string_view blob);

  // A state whose tag verified under one codec's keys for one episode_id:
  // only Verify() makes one, and only that codec's Decode() reads it, so no
  // unverified byte reaches the range checks or the model.
  class VerifiedState {
   public:
    const ParsedEpisodeState& parsed() const { return parsed_; }

   private:
    friend class EpisodeStateCodec;
    VerifiedState(const EpisodeStateCodec* verifier, ParsedEpisodeState parsed)
        : verifier_(verifier), parsed_(std::move(parsed)) {}
    const EpisodeStateCodec* verifier_;
    ParsedEpisodeState parsed_;
  };

  // The tag check, whatever model the state names; runs the HMAC, so only
  // under an admission reservation (PolicyService::Submit). An empty state
  // verifies as itself. Errors: `state`'s own status(), else
  // FAILED_PRECONDITION when this server cannot check it (a key it does
  // not hold, a signed state without keys or an unsigned one with them),
  // else INVALID_ARGUMENT when the tag does not verify (edited, forged, or
  // from another episode).
  absl::StatusOr<VerifiedState> Verify(const ParsedEpisodeState& state,
                                       absl::string_view episode_id) const;
  // An empty state is step 0 with empty h_flow. FAILED_PRECONDITION when
  // the state is from another model; INVALID_ARGUMENT "state.blob: ..."
  // when it holds an out-of-range step, h_flow or previous_chunk; INTERNAL
  // for a state another codec verified.
  absl::StatusOr<FlowHistory> Decode(const VerifiedState& state) const;
  // Parse, Verify and Decode of a blob read nowhere else: it must be one
  // Encode wrote for `episode_id`; the errors are theirs.
  absl::StatusOr<FlowHistory> Decode(absl::string_view blob,
                                     absl::string_view episode_id) const;

  // For tests that pin how often a request's state is read: while set (a
  // process-wide pointer; null, the default, stops), every Parse() and
  // every tag check Verify() runs count into it. Off, each costs one
  // relaxed load.
  struct ReadCounts {
    std::atomic<int64_t> parses{0};
    std::atomic<int64_t> tag_checks{0};
  };
  static void SetReadCountsForTest(ReadCounts* counts);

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
  // OK when `state`'s tag is one this server would have written.
  absl::Status VerifyTag(const ParsedEpisodeState& state,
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
