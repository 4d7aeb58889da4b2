// ObservationDecoder: one openpi observation message (msgpack bytes) ->
// the v1::Observation a gRPC client would send for it, per an
// OpenpiMapping checked against the served model: uint8 images (HWC as
// is, CHW transposed) as RGB8 CameraImages, the state gathered by the
// index map and padded, the prompt; plus the reserved keys "reset" and
// "episode_id". Every refusal is INVALID_ARGUMENT "<key>: ..." naming the
// observation key at fault. Immutable after Create(); any thread.
#ifndef GCVLA_SERVER_OPENPI_OBSERVATION_DECODER_H_
#define GCVLA_SERVER_OPENPI_OBSERVATION_DECODER_H_

#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "gcvla/v1/policy.pb.h"
#include "server/openpi/msgpack_reader.h"
#include "server/openpi/openpi_mapping.h"

namespace gcvla::openpi {

struct OpenpiObservation {
  v1::Observation observation;
  bool reset = false;                     // "reset": true
  std::optional<std::string> episode_id;  // "episode_id", as sent
};

class ObservationDecoder {
 public:
  struct Options {
    MsgpackLimits limits;
    int max_episode_id_bytes = 128;
  };
  // FAILED_PRECONDITION (from OpenpiMapping::Check) when `mapping` does not
  // fit `info`.
  static absl::StatusOr<ObservationDecoder> Create(OpenpiMapping mapping,
                                                   const v1::ModelInfo& info,
                                                   const Options& options);

  absl::StatusOr<OpenpiObservation> Decode(absl::string_view message) const;
  // A RequestDecoder error about an observation field ("observation.state[3]:
  // ...") restated with the observation key it came from first.
  std::string NameKeyIn(absl::string_view decoder_message) const;

  const OpenpiMapping& mapping() const { return mapping_; }

 private:
  ObservationDecoder(OpenpiMapping mapping, int state_dim,
                     const Options& options)
      : mapping_(std::move(mapping)),
        state_dim_(state_dim),
        options_(options) {}

  absl::Status DecodeImages(const msgpack::object& root,
                            v1::Observation* out) const;
  absl::Status DecodePrompt(const msgpack::object& root,
                            v1::Observation* out) const;
  absl::Status DecodeState(const msgpack::object& root,
                           v1::Observation* out) const;
  absl::Status DecodeReserved(const msgpack::object& root,
                              OpenpiObservation* out) const;

  OpenpiMapping mapping_;
  int state_dim_ = 0;
  Options options_;
};

// The value at `key` (a path into nested maps); null when a step is absent.
const msgpack::object* FindPath(const msgpack::object& root,
                                const KeyPath& key);

}  // namespace gcvla::openpi

#endif  // GCVLA_SERVER_OPENPI_OBSERVATION_DECODER_H_
