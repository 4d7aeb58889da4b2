// gcvla_client: sends observations to a gcvla-serve server and prints a
// two-line summary of each ActResponse, or with --json one JSON object per
// line.
//
//   gcvla_client --info
//   gcvla_client --images=head=a.png,wrist_left=b.jpg --instruction="stack"
//   gcvla_client --steps=20 --stream --overlay_dir=/tmp/gc
//   gcvla_client --steps=5 --json
//   gcvla_client --steps=3 --rtc_mode=guided --rtc_executed_steps=5
//       --rtc_delay_steps=2

#include <cstdint>
#include <filesystem>
#include <iostream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <string>
#include <system_error>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/time.h"
#include "client/episode.h"
#include "client/gc_overlay.h"
#include "client/json_text.h"
#include "client/observation_builder.h"
#include "client/policy_client.h"
#include "client/response_json.h"
#include "client/rtc_flags.h"
#include "client/step_summary.h"
#include "gcvla/v1/policy.pb.h"
#include "proto/enum_names.h"

ABSL_FLAG(std::string, address, "127.0.0.1:50051",
          "server host:port; or replicas, balanced round robin: "
          "ip:port,ip:port,... or dns:///name:port (docs/DEPLOY.md)");
ABSL_FLAG(int64_t, timeout_ms, 5000,
          "deadline of each unary call, retries included");
ABSL_FLAG(int, max_attempts, 5,
          "tries per call of UNAVAILABLE / RESOURCE_EXHAUSTED (another "
          "replica, same episode state), within --timeout_ms; 1 = none");
ABSL_FLAG(int64_t, wait_for_serving_ms, 0,
          "first wait this long for the health service to say SERVING");
// Security (docs/SECURITY.md); the token is read from a file so that it
// does not show in `ps` or the shell history.
ABSL_FLAG(std::string, tls_ca_file, "",
          "PEM CA bundle that signed the server's certificate; set = TLS");
ABSL_FLAG(std::string, tls_cert_file, "",
          "PEM client certificate chain, for a server that requires mTLS "
          "(with --tls_key_file and --tls_ca_file)");
ABSL_FLAG(std::string, tls_key_file, "", "PEM key of --tls_cert_file");
ABSL_FLAG(std::string, auth_token_file, "",
          "file holding only the bearer token, sent as `authorization: "
          "Bearer <token>`; without --tls_ca_file only to a loopback address");
ABSL_FLAG(std::string, images, "",
          "slot=path,... (slots head, wrist_left, wrist_right; paths without "
          "commas). Empty: a synthetic image per camera slot of the model");
ABSL_FLAG(std::string, image_encoding, "jpeg", "jpeg | png | rgb8");
ABSL_FLAG(int, jpeg_quality, 90, "1..100, for --image_encoding=jpeg");
ABSL_FLAG(std::string, instruction, "", "the language instruction");
ABSL_FLAG(std::string, state, "",
          "comma-separated robot state; empty: zeros of ModelInfo.state_dim");
ABSL_FLAG(std::string, episode_id, "gcvla-client", "names the episode");
ABSL_FLAG(std::string, model, "",
          "which served model: name or name:version (a --model_repository "
          "server serves several); empty = the server's default");
ABSL_FLAG(int, steps, 1, "replans in the episode, same observation each");
ABSL_FLAG(bool, stream, false, "use StreamActions instead of unary Act");
ABSL_FLAG(std::string, report_outcome, "",
          "success | failure: after the steps, label --episode_id in the "
          "server's rollout log (ReportOutcome; Stage 4)");
ABSL_FLAG(std::optional<uint64_t>, seed, std::nullopt,
          "x_0 seed; unset: the server derives it from (episode_id, step)");
// The ActOptions fields, by their proto names, taking the enum value names
// (proto/enum_names.h) that the Python client takes too.
ABSL_FLAG(std::string, gcrf_mode, "router", "router | off | forced_on");
ABSL_FLAG(std::string, placement, "all_steps",
          "all_steps | terminal_impulse | first_step_impulse");
ABSL_FLAG(std::string, reader_mode, "full",
          "full | removed | head_slots_only | wrist_slots_only");
ABSL_FLAG(std::string, diagnostics, "summary", "none | summary | full");
// Real-time chunking (docs/MODELS.md#real-time-chunking): the same s and d
// at every step of the episode; its first step runs unguided.
ABSL_FLAG(std::string, rtc_mode, "off", "off | guided | guided_hard | prefix");
ABSL_FLAG(int64_t, rtc_executed_steps, 0,
          "s: actions of the previous chunk executed when the observation "
          "was taken; 0..H");
ABSL_FLAG(int64_t, rtc_delay_steps, 0,
          "d: actions executed while the request is in flight; d <= s and "
          "d <= H - s");
ABSL_FLAG(double, rtc_max_guidance_weight, 0,
          "beta of the guided modes, finite and >= 0; 0: the package "
          "default");
ABSL_FLAG(std::string, overlay_dir, "",
          "write <dir>/<slot>_step<N>.png magnitude overlays (forces full)");
ABSL_FLAG(bool, info, false, "print ModelInfo as JSON and exit");
ABSL_FLAG(bool, json, false,
          "print each response as one JSON line instead of the summary: "
          "dim_names, actions (H_A rows of the physical dims), timing, gcrf, "
          "gc; floats in shortest round-trip form");
ABSL_FLAG(bool, transport_rows, false,
          "with --json: rows (the raw action_dim-wide rows) and physical_dims "
          "in place of actions");

namespace gcvla::client {
namespace {

absl::StatusOr<v1::ActOptions> OptionsFromFlags() {
  auto gcrf_mode = ParseWireName<v1::GcrfMode>(absl::GetFlag(FLAGS_gcrf_mode),
                                               "--gcrf_mode");
  auto placement = ParseWireName<v1::ResidualPlacement>(
      absl::GetFlag(FLAGS_placement), "--placement");
  auto reader_mode = ParseWireName<v1::ReaderMode>(
      absl::GetFlag(FLAGS_reader_mode), "--reader_mode");
  auto diagnostics = ParseWireName<v1::DiagnosticsLevel>(
      absl::GetFlag(FLAGS_diagnostics), "--diagnostics");
  RtcFlagValues rtc_flags;
  rtc_flags.mode = absl::GetFlag(FLAGS_rtc_mode);
  rtc_flags.executed_steps = absl::GetFlag(FLAGS_rtc_executed_steps);
  rtc_flags.delay_steps = absl::GetFlag(FLAGS_rtc_delay_steps);
  rtc_flags.max_guidance_weight = absl::GetFlag(FLAGS_rtc_max_guidance_weight);
  absl::StatusOr<v1::RtcOptions> rtc = RtcOptionsFromFlags(rtc_flags);
  for (const absl::Status& s :
       {gcrf_mode.status(), placement.status(), reader_mode.status(),
        diagnostics.status(), rtc.status()}) {
    if (!s.ok()) return s;
  }
  v1::ActOptions options;
  options.set_gcrf_mode(*gcrf_mode);
  options.set_placement(*placement);
  options.set_reader_mode(*reader_mode);
  options.set_diagnostics(absl::GetFlag(FLAGS_overlay_dir).empty()
                              ? *diagnostics
                              : v1::DIAGNOSTICS_LEVEL_FULL);
  if (const std::optional<uint64_t> seed = absl::GetFlag(FLAGS_seed)) {
    options.set_seed(*seed);
  }
  // Left unset when every RTC flag is at its default, so a request without
  // RTC is the bytes it was before the flags existed.
  if (rtc->mode() != v1::RTC_MODE_OFF || rtc->executed_steps() != 0 ||
      rtc->delay_steps() != 0 || rtc->max_guidance_weight() != 0.f) {
    *options.mutable_rtc() = *std::move(rtc);
  }
  return options;
}

absl::Status AddImages(const v1::ModelInfo& info, v1::ImageEncoding encoding,
                       v1::Observation& observation) {
  const int quality = absl::GetFlag(FLAGS_jpeg_quality);
  const std::string images = absl::GetFlag(FLAGS_images);
  if (images.empty()) {
    std::vector<v1::CameraSlot> slots;
    for (int slot : info.camera_slots()) {
      slots.push_back(static_cast<v1::CameraSlot>(slot));
    }
    if (slots.empty()) {
      slots = {v1::CAMERA_SLOT_HEAD, v1::CAMERA_SLOT_WRIST_LEFT,
               v1::CAMERA_SLOT_WRIST_RIGHT};
    }
    const int size = info.image_size() > 0 ? info.image_size() : 224;
    for (v1::CameraSlot slot : slots) {
      auto image =
          MakeCameraImage(SyntheticSceneImage(size, /*scene=*/0, int(slot) - 1),
                          slot, encoding, quality);
      if (!image.ok()) return image.status();
      *observation.add_images() = *std::move(image);
    }
    return absl::OkStatus();
  }
  for (absl::string_view entry : absl::StrSplit(images, ',')) {
    const std::vector<std::string> parts =
        absl::StrSplit(entry, absl::MaxSplits('=', 1));
    if (parts.size() != 2 || parts[1].empty()) {
      return absl::InvalidArgumentError(
          absl::StrCat("--images entry \"", entry, "\": expected slot=path"));
    }
    absl::StatusOr<v1::CameraSlot> slot =
        ParseWireName<v1::CameraSlot>(parts[0], "--images slot");
    if (!slot.ok()) return slot.status();
    auto image = LoadCameraImage(parts[1], *slot, encoding, quality);
    if (!image.ok()) return image.status();
    *observation.add_images() = *std::move(image);
  }
  return absl::OkStatus();
}

absl::StatusOr<v1::Observation> ObservationFromFlags(
    const v1::ModelInfo& info, v1::ImageEncoding encoding) {
  v1::Observation observation;
  observation.set_instruction(absl::GetFlag(FLAGS_instruction));
  absl::Status images = AddImages(info, encoding, observation);
  if (!images.ok()) return images;
  absl::StatusOr<std::vector<float>> state =
      ParseFloatList(absl::GetFlag(FLAGS_state));
  if (!state.ok()) return state.status();
  if (absl::GetFlag(FLAGS_state).empty()) state->assign(info.state_dim(), 0.f);
  observation.mutable_state()->Add(state->begin(), state->end());
  return observation;
}

// The map covers the image as the server resized it: letterboxed to a
// square unless the package stretches.
absl::Status WriteOverlays(const v1::ModelInfo& info,
                           const v1::Observation& observation,
                           const v1::ActResponse& response) {
  const std::filesystem::path dir = absl::GetFlag(FLAGS_overlay_dir);
  std::error_code error;
  std::filesystem::create_directories(dir, error);
  if (error) {
    return absl::InternalError(absl::StrCat(
        "cannot create --overlay_dir ", dir.string(), ": ", error.message()));
  }
  for (const v1::ViewMagnitudeMap& map : response.gc().magnitude_maps()) {
    if (map.values_size() == 0) continue;  // the view was missing
    for (const v1::CameraImage& image : observation.images()) {
      if (image.slot() != map.slot()) continue;
      absl::StatusOr<cv::Mat> rgb = DecodeCameraImage(image);
      if (!rgb.ok()) return rgb.status();
      const cv::Mat view =
          info.resize_policy() == "stretch" ? *rgb : LetterboxToSquare(*rgb);
      absl::StatusOr<cv::Mat> overlay = OverlayMagnitudeMap(
          view, std::vector<float>(map.values().begin(), map.values().end()));
      if (!overlay.ok()) return overlay.status();
      cv::Mat bgr;
      cv::cvtColor(*overlay, bgr, cv::COLOR_RGB2BGR);
      const std::string path =
          (dir /
           absl::StrCat(WireName(map.slot()), "_step", response.step(), ".png"))
              .string();
      if (!cv::imwrite(path, bgr)) {
        return absl::InternalError(absl::StrCat("could not write ", path));
      }
    }
  }
  return absl::OkStatus();
}

std::string ResponseText(const v1::ActResponse& response,
                         const v1::ActOptions& asked) {
  if (!absl::GetFlag(FLAGS_json)) return StepSummary(response, asked);
  ActResponseJsonOptions options;
  options.transport_rows = absl::GetFlag(FLAGS_transport_rows);
  return JsonText(ActResponseToJson(response, options));
}

absl::Status RunEpisode(PolicyClient& client, const v1::ModelInfo& info,
                        const v1::Observation& observation,
                        const v1::ActOptions& options) {
  Episode episode(&client, absl::GetFlag(FLAGS_episode_id),
                  absl::GetFlag(FLAGS_stream) ? Episode::Transport::kStream
                                              : Episode::Transport::kUnary,
                  options);
  const bool overlays = !absl::GetFlag(FLAGS_overlay_dir).empty();
  for (int i = 0; i < absl::GetFlag(FLAGS_steps); ++i) {
    absl::StatusOr<v1::ActResponse> response = episode.Step(observation);
    if (!response.ok()) return response.status();
    std::cout << ResponseText(*response, options) << std::endl;
    if (overlays) {
      absl::Status written = WriteOverlays(info, observation, *response);
      if (!written.ok()) return written;
    }
  }
  return episode.Finish();
}

absl::Status RunClient() {
  if (absl::GetFlag(FLAGS_steps) < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("--steps must be >= 1, got ", absl::GetFlag(FLAGS_steps)));
  }
  if (absl::GetFlag(FLAGS_transport_rows) && !absl::GetFlag(FLAGS_json)) {
    return absl::InvalidArgumentError("--transport_rows needs --json");
  }
  const std::string outcome = absl::GetFlag(FLAGS_report_outcome);
  if (!outcome.empty() && outcome != "success" && outcome != "failure") {
    return absl::InvalidArgumentError(absl::StrCat(
        "--report_outcome: \"", outcome, "\"; use success or failure"));
  }
  // Bad flags are refused before any connection is tried.
  absl::StatusOr<v1::ActOptions> options = OptionsFromFlags();
  if (!options.ok()) return options.status();
  absl::StatusOr<v1::ImageEncoding> encoding = ParseWireName<v1::ImageEncoding>(
      absl::GetFlag(FLAGS_image_encoding), "--image_encoding");
  if (!encoding.ok()) return encoding.status();
  PolicyClient::Options client_options;
  client_options.address = absl::GetFlag(FLAGS_address);
  client_options.timeout_ms = absl::GetFlag(FLAGS_timeout_ms);
  client_options.retry.max_attempts = absl::GetFlag(FLAGS_max_attempts);
  client_options.tls_ca_file = absl::GetFlag(FLAGS_tls_ca_file);
  client_options.tls_cert_file = absl::GetFlag(FLAGS_tls_cert_file);
  client_options.tls_key_file = absl::GetFlag(FLAGS_tls_key_file);
  client_options.auth_token_file = absl::GetFlag(FLAGS_auth_token_file);
  if (const std::string model = absl::GetFlag(FLAGS_model); !model.empty()) {
    absl::StatusOr<v1::ModelSpec> spec = PolicyClient::ParseModelSpec(model);
    if (!spec.ok()) return spec.status();
    client_options.model = *std::move(spec);
  }
  absl::StatusOr<std::unique_ptr<PolicyClient>> client =
      PolicyClient::Create(client_options);
  if (!client.ok()) return client.status();
  if (const int64_t wait_ms = absl::GetFlag(FLAGS_wait_for_serving_ms)) {
    absl::Status serving =
        (*client)->WaitForServing(absl::Milliseconds(wait_ms));
    if (!serving.ok()) return serving;
  }
  absl::StatusOr<v1::ModelInfo> info = (*client)->GetModelInfo();
  if (!info.ok()) return info.status();
  if (absl::GetFlag(FLAGS_info)) {
    std::cout << JsonText(ModelInfoToJson(*info)) << std::endl;
    return absl::OkStatus();
  }
  absl::StatusOr<v1::Observation> observation =
      ObservationFromFlags(*info, *encoding);
  if (!observation.ok()) return observation.status();
  absl::Status episode = RunEpisode(**client, *info, *observation, *options);
  if (!episode.ok() || outcome.empty()) return episode;
  return (*client)->ReportOutcome(absl::GetFlag(FLAGS_episode_id),
                                  outcome == "success");
}

}  // namespace
}  // namespace gcvla::client

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "Sends observations to a gcvla-serve server; prints per step a "
      "summary (step, batch, queue/compute ms, router p, intervened, what "
      "real-time chunking did when --rtc_mode asks for it, first action row "
      "by dim name), or with --json one JSON response per line.");
  absl::ParseCommandLine(argc, argv);
  const absl::Status status = gcvla::client::RunClient();
  if (!status.ok()) {
    std::cerr << "gcvla_client: " << status << std::endl;
    return 1;
  }
  return 0;
}
