// ParsedEpisodeState: one request's EpisodeState blob with its header read
// once, where the request enters (EpisodeStateCodec::Parse: length, magic,
// version, auth kind, exact size), NOT verified: routing reads the model
// fingerprint it names, and EpisodeStateCodec::Verify checks its tag (under
// an admission reservation) without reading the header again. A view: the
// blob's bytes must outlive it. Immutable; copy freely.
#ifndef GCVLA_SERVER_PARSED_EPISODE_STATE_H_
#define GCVLA_SERVER_PARSED_EPISODE_STATE_H_

#include <cstdint>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace gcvla {

class ParsedEpisodeState {
 public:
  // An empty blob: an episode start.
  ParsedEpisodeState() = default;

  // An empty blob (an episode start) is well formed and carries nothing.
  bool empty() const { return blob_.empty(); }
  // OK for an empty or well-formed blob; else the INVALID_ARGUMENT or
  // FAILED_PRECONDITION "state.blob: ..." that refuses it, which the
  // request's decoder reports in its turn among the request's fields.
  const absl::Status& status() const { return status_; }
  // Read from the header; meaningful when status() is OK and !empty().
  uint16_t version() const { return version_; }
  uint16_t auth() const { return auth_; }
  uint32_t key_id() const { return key_id_; }
  // The model fingerprint the blob names, NOT verified.
  absl::string_view fingerprint() const { return fingerprint_; }
  // Every byte the tag covers (with the episode id), and the tag.
  absl::string_view signed_bytes() const { return signed_bytes_; }
  absl::string_view tag() const { return tag_; }
  // The step, and the h_flow and previous-chunk floats (little-endian
  // float32 each), not range-checked: EpisodeStateCodec::Decode checks them.
  int64_t step() const { return step_; }
  absl::string_view h_flow_bytes() const { return h_flow_bytes_; }
  absl::string_view previous_chunk_bytes() const {
    return previous_chunk_bytes_;
  }

 private:
  friend class EpisodeStateCodec;  // its Parse() fills every field

  absl::string_view blob_;
  absl::Status status_;
  uint16_t version_ = 0;
  uint16_t auth_ = 0;
  uint32_t key_id_ = 0;
  absl::string_view fingerprint_;
  absl::string_view signed_bytes_;
  absl::string_view tag_;
  int64_t step_ = 0;
  absl::string_view h_flow_bytes_;
  absl::string_view previous_chunk_bytes_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_PARSED_EPISODE_STATE_H_
