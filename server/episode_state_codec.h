// EpisodeStateCodec: turns the FlowHistory one replan hands to the next into
// the opaque EpisodeState blob a client sends back, and checks it on return.
// Owns only the model fingerprint it binds into every blob and the h_flow
// width it expects. Immutable after construction; safe from any thread.
#ifndef GCVLA_SERVER_EPISODE_STATE_CODEC_H_
#define GCVLA_SERVER_EPISODE_STATE_CODEC_H_

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "models/act_types.h"

namespace gcvla {

// Blob layout (little-endian), version 1:
//   "GCES" | u16 version | u16 n + n fingerprint bytes | i64 step |
//   u32 count + count float32 h_flow | 32-byte sha256 of all the above.
// The checksum catches corruption and truncation; it is not a signature.
class EpisodeStateCodec {
 public:
  static constexpr uint16_t kVersion = 1;

  // `model_fingerprint` ("sha256:<hex>") is written into and required of
  // every blob; `h_flow_dim` is the model's gcrf_context_part_dim.
  EpisodeStateCodec(std::string model_fingerprint, int h_flow_dim);

  std::string Encode(const FlowHistory& history) const;

  // An empty blob is an episode start: step 0, empty h_flow. Anything else
  // must be a blob Encode wrote: INVALID_ARGUMENT "state.blob: ..." when it
  // is malformed, FAILED_PRECONDITION when it is intact but was written for
  // another model.
  absl::StatusOr<FlowHistory> Decode(absl::string_view blob) const;

  const std::string& model_fingerprint() const { return model_fingerprint_; }

 private:
  std::string model_fingerprint_;
  int h_flow_dim_;
};

// The x_0 seed of a request without an explicit one: the first 8 bytes
// (little-endian) of sha256(episode_id + '\0' + decimal step). Any replica
// computes the same seed for the same episode step.
uint64_t DefaultSeed(absl::string_view episode_id, int64_t step);

}  // namespace gcvla

#endif  // GCVLA_SERVER_EPISODE_STATE_CODEC_H_
