// RequestDecoder: validates one wire ActRequest and turns it into the
// model's ActInput (decoded, resized images; tokens; raw state; the
// episode's FlowHistory; per-row options). Owns a copy of the ModelConfig,
// the EpisodeStateCodec and the RequestLimits; immutable after Create(), so
// any number of gRPC handler threads may call Decode() at once.
#ifndef GCVLA_SERVER_REQUEST_DECODER_H_
#define GCVLA_SERVER_REQUEST_DECODER_H_

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "gcvla/v1/policy.pb.h"
#include "models/act_types.h"
#include "models/model_config.h"
#include "server/episode_state_codec.h"
#include "server/image_preprocessor.h"
#include "server/parsed_episode_state.h"

namespace gcvla {

struct RequestLimits {
  // Longest accepted observation.instruction, in UTF-8 bytes. Reported in
  // ModelInfo. (The model itself reads the first max_text_tokens - 2.)
  int max_instruction_bytes = 1024;
  // Longest accepted episode_id, in bytes; it must also be non-empty.
  int max_episode_id_bytes = 128;
  // Most |normalized state| accepted, in the package's state standard
  // deviations ((q - state_mean) / state_std): beyond it the model's output
  // is no longer finite or meaningful.
  double max_abs_normalized_state = 1e4;
  ImageLimits image;
  // Most pixels the compressed images of one request may decode to
  // (DecodedPixels, all views together), checked from their headers before
  // any is decoded. 0: DefaultDecodedPixelBudget(image_size).
  int64_t max_decoded_pixels_per_request = 0;
};

// kNumViews x max(1920 x 1200, (8 image_size)^2): three full-HD cameras, or
// three views at 8x the model's resolution, whichever is larger.
int64_t DefaultDecodedPixelBudget(int image_size);

// A request ready for the scheduler, plus what the response needs.
struct DecodedRequest {
  std::string episode_id;
  // Who sent it (the caller's tenant, server/auth_tokens.h): set by the
  // service after decoding, recorded in the rollout log.
  std::string tenant;
  ActInput input;  // input.options.seed == seed
  // Never UNSPECIFIED: resolved to DIAGNOSTICS_LEVEL_SUMMARY.
  v1::DiagnosticsLevel diagnostics = v1::DIAGNOSTICS_LEVEL_SUMMARY;
  int priority = 1;   // scheduler level: 0 = high, 1 = normal
  uint64_t seed = 0;  // options.seed, else DefaultSeed(episode_id, step)
  int64_t step = 0;   // the step this request answers, from its state
};

class RequestDecoder {
 public:
  // INVALID_ARGUMENT, quoting the value, if a limit is not positive.
  // `state_keys` sign and verify EpisodeStates; none: sha256 checksums.
  static absl::StatusOr<RequestDecoder> Create(
      ModelConfig config, std::string model_fingerprint,
      const RequestLimits& limits,
      EpisodeStateKeys state_keys = EpisodeStateKeys());

  // INVALID_ARGUMENT naming the first bad field ("episode_id: ...",
  // "observation.images[1] (wrist_left): ...", "observation.state[3]: ...",
  // "options.gcrf_mode: ..."); FAILED_PRECONDITION for an EpisodeState
  // written by another model. Cheap checks run before any image is decoded.
  // `state` is EpisodeStateCodec::Parse of request.state().blob(), read
  // once where the request entered; the decoder verifies its tag (in field
  // order, where the state's errors come) and decodes it, never reading
  // the blob again.
  absl::StatusOr<DecodedRequest> Decode(const v1::ActRequest& request,
                                        const ParsedEpisodeState& state) const;
  // The same, parsing request.state().blob() itself: for a request whose
  // state was read nowhere else (tests, fuzzing).
  absl::StatusOr<DecodedRequest> Decode(const v1::ActRequest& request) const;

  const ModelConfig& config() const { return config_; }
  const EpisodeStateCodec& codec() const { return codec_; }
  const RequestLimits& limits() const { return limits_; }

 private:
  RequestDecoder(ModelConfig config, std::string model_fingerprint,
                 const RequestLimits& limits, EpisodeStateKeys state_keys);

  absl::Status DecodeOptions(const v1::ActRequest& request,
                             DecodedRequest* out) const;
  absl::Status DecodeObservationText(const v1::Observation& observation,
                                     DecodedRequest* out) const;
  absl::Status DecodeImages(const v1::Observation& observation,
                            DecodedRequest* out) const;

  ModelConfig config_;
  EpisodeStateCodec codec_;
  RequestLimits limits_;
};

}  // namespace gcvla

#endif  // GCVLA_SERVER_REQUEST_DECODER_H_
