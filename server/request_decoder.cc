#include "server/request_decoder.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "models/rtc.h"
#include "server/proto_enums.h"

namespace gcvla {
namespace {

absl::Status FieldError(absl::string_view field, absl::string_view message) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": ", message));
}

// Offset of the first byte that does not start a well-formed UTF-8 sequence
// (overlong forms, surrogates and code points above U+10FFFF are refused),
// or -1 if `text` is valid.
int64_t FirstInvalidUtf8Byte(absl::string_view text) {
  size_t i = 0;
  while (i < text.size()) {
    const unsigned char lead = text[i];
    int continuation = 0;
    uint32_t code_point = lead, smallest = 0;
    if (lead < 0x80) {
      ++i;
      continue;
    } else if ((lead & 0xE0) == 0xC0) {
      continuation = 1, code_point = lead & 0x1F, smallest = 0x80;
    } else if ((lead & 0xF0) == 0xE0) {
      continuation = 2, code_point = lead & 0x0F, smallest = 0x800;
    } else if ((lead & 0xF8) == 0xF0) {
      continuation = 3, code_point = lead & 0x07, smallest = 0x10000;
    } else {
      return static_cast<int64_t>(i);
    }
    if (i + continuation >= text.size()) return static_cast<int64_t>(i);
    for (int k = 1; k <= continuation; ++k) {
      const unsigned char next = text[i + k];
      if ((next & 0xC0) != 0x80) return static_cast<int64_t>(i);
      code_point = (code_point << 6) | (next & 0x3F);
    }
    if (code_point < smallest || code_point > 0x10FFFF ||
        (code_point >= 0xD800 && code_point <= 0xDFFF)) {
      return static_cast<int64_t>(i);
    }
    i += continuation + 1;
  }
  return -1;
}

std::string ImageField(int index, int view) {
  return absl::StrCat("observation.images[", index, "] (", kViewNames[view],
                      ")");
}

template <typename T>
absl::Status Assign(absl::StatusOr<T> value, T* out) {
  if (!value.ok()) return value.status();
  *out = *value;
  return absl::OkStatus();
}

// The view index of image `index`'s slot, refusing unknown and repeated
// slots. `first_index` maps each view to the image that claimed it, or -1.
absl::StatusOr<int> ClaimView(const v1::CameraImage& image, int index,
                              std::array<int, kNumViews>* first_index) {
  const absl::StatusOr<int> found =
      FromProto(kCameraSlotRows, image.slot(), "slot");
  if (!found.ok()) {
    return FieldError(
        absl::StrCat("observation.images[", index, "]"),
        absl::StrCat("unknown camera slot ", image.slot(),
                     "; use CAMERA_SLOT_HEAD, _WRIST_LEFT or _WRIST_RIGHT"));
  }
  const int view = *found;
  if ((*first_index)[view] >= 0) {
    return FieldError(ImageField(index, view),
                      absl::StrCat("slot already given by observation.images[",
                                   (*first_index)[view], "]"));
  }
  (*first_index)[view] = index;
  return view;
}

}  // namespace

absl::StatusOr<RequestDecoder> RequestDecoder::Create(
    ModelConfig config, std::string model_fingerprint,
    const RequestLimits& limits, EpisodeStateKeys state_keys) {
  const std::array<std::pair<const char*, int64_t>, 6> positive = {{
      {"max_instruction_bytes", limits.max_instruction_bytes},
      {"max_episode_id_bytes", limits.max_episode_id_bytes},
      {"image.max_width", limits.image.max_width},
      {"image.max_height", limits.image.max_height},
      {"image.max_encoded_bytes", limits.image.max_encoded_bytes},
      {"image.max_jpeg_scans", limits.image.max_jpeg_scans},
  }};
  for (const auto& [name, value] : positive) {
    if (value <= 0) {
      return absl::InvalidArgumentError(absl::StrCat(
          "RequestLimits.", name, "=", value, " must be positive"));
    }
  }
  if (!(limits.max_abs_normalized_state > 0) ||
      !std::isfinite(limits.max_abs_normalized_state)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "RequestLimits.max_abs_normalized_state=",
        limits.max_abs_normalized_state, " must be positive and finite"));
  }
  if (limits.max_decoded_pixels_per_request < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("RequestLimits.max_decoded_pixels_per_request=",
                     limits.max_decoded_pixels_per_request,
                     " must be >= 0 (0: the default budget)"));
  }
  RequestLimits resolved = limits;
  if (resolved.max_decoded_pixels_per_request == 0) {
    resolved.max_decoded_pixels_per_request =
        DefaultDecodedPixelBudget(config.image_size);
  }
  return RequestDecoder(std::move(config), std::move(model_fingerprint),
                        resolved, std::move(state_keys));
}

int64_t DefaultDecodedPixelBudget(int image_size) {
  const int64_t side = 8 * int64_t{image_size};
  return kNumViews * std::max<int64_t>(1920 * 1200, side * side);
}

RequestDecoder::RequestDecoder(ModelConfig config,
                               std::string model_fingerprint,
                               const RequestLimits& limits,
                               EpisodeStateKeys state_keys)
    : config_(std::move(config)),
      codec_(std::move(model_fingerprint), config_.gcrf_context_part_dim,
             std::move(state_keys),
             config_.action_horizon * int(config_.physical_dims.size())),
      limits_(limits) {}

absl::StatusOr<DecodedRequest> RequestDecoder::Decode(
    const v1::ActRequest& request) const {
  return Decode(request, EpisodeStateCodec::Parse(request.state().blob()));
}

absl::StatusOr<DecodedRequest> RequestDecoder::Decode(
    const v1::ActRequest& request, const ParsedEpisodeState& state) const {
  const std::string& episode_id = request.episode_id();
  if (episode_id.empty() ||
      episode_id.size() > static_cast<size_t>(limits_.max_episode_id_bytes)) {
    return FieldError("episode_id",
                      absl::StrCat("must be 1..", limits_.max_episode_id_bytes,
                                   " bytes, got ", episode_id.size()));
  }
  DecodedRequest out;
  out.episode_id = episode_id;
  if (absl::Status s = DecodeOptions(request, &out); !s.ok()) return s;
  if (absl::Status s = DecodeObservationText(request.observation(), &out);
      !s.ok()) {
    return s;
  }
  absl::StatusOr<EpisodeStateCodec::VerifiedState> verified =
      codec_.Verify(state, episode_id);
  if (!verified.ok()) return verified.status();
  absl::StatusOr<FlowHistory> history = codec_.Decode(*verified);
  if (!history.ok()) return history.status();
  out.step = history->step;
  out.input.history = *std::move(history);
  out.seed = request.options().has_seed() ? request.options().seed()
                                          : DefaultSeed(episode_id, out.step);
  out.input.options.seed = out.seed;
  if (absl::Status s = DecodeImages(request.observation(), &out); !s.ok()) {
    return s;
  }
  return out;
}

absl::Status RequestDecoder::DecodeOptions(const v1::ActRequest& request,
                                           DecodedRequest* out) const {
  const v1::ActOptions& options = request.options();
  ActOptions& act = out->input.options;
  // All are decoded; the first refusal, in field order, is the answer.
  for (const absl::Status& status : {
           Assign(FromProto(kGcrfModeRows, options.gcrf_mode(),
                            "options.gcrf_mode"),
                  &act.gcrf_mode),
           Assign(FromProto(kPlacementRows, options.placement(),
                            "options.placement"),
                  &act.placement),
           Assign(FromProto(kReaderModeRows, options.reader_mode(),
                            "options.reader_mode"),
                  &act.reader_mode),
           Assign(FromProto(kRtcModeRows, options.rtc().mode(),
                            "options.rtc.mode"),
                  &act.rtc.mode),
           Assign(FromProto(kDiagnosticsLevelRows, options.diagnostics(),
                            "options.diagnostics"),
                  &out->diagnostics),
           Assign(FromProto(kPriorityRows, request.priority(), "priority"),
                  &out->priority),
       }) {
    if (!status.ok()) return status;
  }
  // A package whose GCRF was never trained (config gcrf.trained = false)
  // applies its router only when asked for by name.
  if (options.gcrf_mode() == v1::GCRF_MODE_UNSPECIFIED &&
      !config_.gcrf_trained) {
    act.gcrf_mode = GcrfMode::kOff;
  }
  act.rtc.executed_steps = options.rtc().executed_steps();
  act.rtc.delay_steps = options.rtc().delay_steps();
  act.rtc.max_guidance_weight = options.rtc().max_guidance_weight();
  return CheckRtcOptions(
      config_,
      absl::StrCat("\"", config_.name, "\" (", codec_.model_fingerprint(), ")"),
      act.rtc);
}

absl::Status RequestDecoder::DecodeObservationText(
    const v1::Observation& observation, DecodedRequest* out) const {
  const std::string& instruction = observation.instruction();
  if (instruction.size() > static_cast<size_t>(limits_.max_instruction_bytes)) {
    return FieldError("observation.instruction",
                      absl::StrCat("has ", instruction.size(),
                                   " bytes, more than the limit of ",
                                   limits_.max_instruction_bytes));
  }
  if (const int64_t bad = FirstInvalidUtf8Byte(instruction); bad >= 0) {
    return FieldError("observation.instruction",
                      absl::StrCat("not valid UTF-8 at byte ", bad));
  }
  out->input.text_tokens =
      TokenizeInstruction(instruction, config_.max_text_tokens);
  if (observation.state_size() != config_.state_dim) {
    return FieldError(
        "observation.state",
        absl::StrCat("has ", observation.state_size(),
                     " values, expected state_dim=", config_.state_dim));
  }
  for (int i = 0; i < observation.state_size(); ++i) {
    const float value = observation.state(i);
    if (!std::isfinite(value)) {
      return FieldError(absl::StrCat("observation.state[", i, "]"),
                        absl::StrCat("is ", value, "; state must be finite"));
    }
    const double z =
        (double{value} - config_.state_mean[i]) / config_.state_std[i];
    if (std::abs(z) > limits_.max_abs_normalized_state) {
      return FieldError(
          absl::StrCat("observation.state[", i, "]"),
          absl::StrCat("is ", value, ", ", std::abs(z),
                       " standard deviations from the package's state_mean ",
                       config_.state_mean[i], "; at most ",
                       limits_.max_abs_normalized_state, " are accepted"));
    }
  }
  out->input.state.assign(observation.state().begin(),
                          observation.state().end());
  return absl::OkStatus();
}

absl::Status RequestDecoder::DecodeImages(const v1::Observation& observation,
                                          DecodedRequest* out) const {
  if (observation.images_size() == 0) {
    return FieldError("observation.images",
                      "at least one camera view is required");
  }
  // All slots are checked before any image is decoded.
  std::array<int, kNumViews> first_index;
  first_index.fill(-1);
  std::vector<int> views;
  for (int i = 0; i < observation.images_size(); ++i) {
    absl::StatusOr<int> view =
        ClaimView(observation.images(i), i, &first_index);
    if (!view.ok()) return view.status();
    views.push_back(*view);
  }
  // Then every header, against the request's decode budget.
  int64_t decoded_pixels = 0;
  for (int i = 0; i < observation.images_size(); ++i) {
    absl::StatusOr<int64_t> pixels =
        DecodedPixels(observation.images(i), config_.image_size, limits_.image,
                      ImageField(i, views[i]));
    if (!pixels.ok()) return pixels.status();
    decoded_pixels += *pixels;
  }
  if (decoded_pixels > limits_.max_decoded_pixels_per_request) {
    return FieldError(
        "observation.images",
        absl::StrCat("decoding them takes ", decoded_pixels,
                     " pixels, more than the per-request budget of ",
                     limits_.max_decoded_pixels_per_request,
                     " (--max_decoded_pixels_per_request); send smaller "
                     "images, ideally at ModelInfo.image_size"));
  }
  for (int i = 0; i < observation.images_size(); ++i) {
    absl::StatusOr<std::vector<uint8_t>> pixels = PrepareImage(
        observation.images(i), config_.image_size, config_.resize_policy,
        limits_.image, ImageField(i, views[i]));
    if (!pixels.ok()) return pixels.status();
    out->input.images[views[i]] = *std::move(pixels);
    out->input.view_present[views[i]] = true;
  }
  return absl::OkStatus();
}

}  // namespace gcvla
