// Writes the seed corpora of tests/fuzz/corpus/<target>/: valid inputs made
// by the code under test's own writers (ModelConfig::ToJson, ManifestJson,
// SerializeSafetensors, EpisodeStateCodec::Encode, cv::imencode), plus
// near-valid ones (truncated, a field wrong, a limit crossed), so fuzzing
// starts at the checks rather than at the first byte.
//   make_fuzz_seeds <corpus_dir>
// Deterministic: rerunning it rewrites the same files.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include "gcvla/v1/policy.pb.h"
#include "models/model_config.h"
#include "models/package/manifest.h"
#include "models/package/safetensors.h"
#include "models/synthetic_observation.h"
#include "opencv2/core.hpp"
#include "opencv2/imgcodecs.hpp"
#include "server/episode_state_codec.h"
#include "server/episode_state_keys.h"
#include "tests/fuzz/fuzz_util.h"
#include "tests/server/openpi/msgpack_builder.h"

namespace gcvla {
namespace {

const std::string kFingerprint = "sha256:" + std::string(64, 'a');
constexpr char kEpisodeId[] = "fuzz-episode";  // as episode_state_fuzz.cc
constexpr char kKeyFile[] =
    "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff\n";

std::filesystem::path corpus_root;

void Write(const std::string& target, const std::string& name,
           const std::string& bytes) {
  const std::filesystem::path dir = corpus_root / target;
  std::filesystem::create_directories(dir);
  std::ofstream out(dir / name, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  FUZZ_CHECK(out.good(), "cannot write %s/%s", target.c_str(), name.c_str());
}

std::string Replace(std::string text, const std::string& from,
                    const std::string& to) {
  const size_t at = text.find(from);
  FUZZ_CHECK(at != std::string::npos, "'%s' not found", from.c_str());
  return text.replace(at, from.size(), to);
}

std::string Encode(const std::vector<uint8_t>& rgb, int width, int height,
                   const std::string& ext, std::vector<int> params = {}) {
  cv::Mat rgb_mat(height, width, CV_8UC3, const_cast<uint8_t*>(rgb.data()));
  std::vector<uchar> out;
  FUZZ_CHECK(cv::imencode(ext, rgb_mat, out, params), "imencode %s",
             ext.c_str());
  return std::string(out.begin(), out.end());
}

void ConfigSeeds() {
  for (const char* name : {"tiny", "small", "base"}) {
    Write(
        "config", std::string(name) + ".json",
        fuzz::ReadSourceFile(std::string("models/configs/") + name + ".json"));
  }
  const std::string tiny = fuzz::TinyConfig().ToJson();
  Write("config", "tiny_canonical.json", tiny);
  Write("config", "near_truncated.json", tiny.substr(0, tiny.size() / 2));
  Write("config", "near_wrong_type.json",
        Replace(tiny, "\"horizon\": 10", "\"horizon\": \"10\""));
  Write("config", "near_negative.json",
        Replace(tiny, "\"horizon\": 10", "\"horizon\": -10"));
}

std::vector<TensorToWrite> SmallTensors() {
  return {{"a.weight", {2, 3}, {1, 2, 3, 4, 5, 6}},
          {"b.bias", {3}, {0.5f, -0.5f, 0.25f}},
          {"c.scalar", {}, {7}}};
}

void SafetensorsSeeds() {
  const std::string file =
      SerializeSafetensors(SmallTensors(), {{"format", "gcvla"}});
  Write("safetensors", "valid.safetensors", file);
  Write("safetensors", "valid_no_metadata.safetensors",
        SerializeSafetensors(SmallTensors(), {}));
  Write("safetensors", "near_truncated.safetensors",
        file.substr(0, file.size() - 5));
  std::string huge_header = file;
  huge_header[7] = '\x7f';  // header length beyond the file
  Write("safetensors", "near_header_length.safetensors", huge_header);
  Write("safetensors", "near_overlap.safetensors",
        Replace(file, "[0,24]", "[0,28]"));
}

void ManifestSeeds() {
  const std::string config = fuzz::TinyConfig().ToJson();
  const std::string weights = SerializeSafetensors(SmallTensors(), {});
  const std::string manifest = ManifestJson(config, weights);
  Write("manifest", "valid.json", manifest);
  Write("manifest", "near_version.json",
        Replace(manifest, "\"version\": 1", "\"version\": 2"));
  Write("manifest", "near_extra_file.json",
        Replace(manifest, "\"files\": {",
                "\"files\": {\"x.bin\": {\"bytes\": 1, \"sha256\": \"00\"},"));
  Write("manifest", "near_bytes.json",
        Replace(manifest, "\"bytes\": ", "\"bytes\": -"));
}

FlowHistory SampleHistory(int64_t step) {
  FlowHistory history;
  history.step = step;
  for (int i = 0; i < fuzz::TinyConfig().gcrf_context_part_dim; ++i) {
    history.h_flow.push_back(0.01f * i - 0.1f);
  }
  for (int i = 0; i < fuzz::PreviousChunkFloats(); ++i) {
    history.previous_chunk.push_back(0.02f * i - 0.5f);
  }
  return history;
}

// episode_state_fuzz: byte 0 bit 0 = the harness appends the tag, bit 1 =
// the codec with the HMAC key.
void EpisodeStateSeeds() {
  const int dim = fuzz::TinyConfig().gcrf_context_part_dim;
  const int chunk = fuzz::PreviousChunkFloats();
  const EpisodeStateCodec plain(kFingerprint, dim, EpisodeStateKeys(), chunk);
  const EpisodeStateCodec keyed(
      kFingerprint, dim, *EpisodeStateKeys::Parse(kKeyFile, "seeds"), chunk);
  for (const auto& [codec, mode_bits, label] :
       {std::make_tuple(&plain, 0, "sha256"),
        std::make_tuple(&keyed, 2, "hmac")}) {
    for (int64_t step : {1, 41}) {
      const std::string blob = codec->Encode(SampleHistory(step), kEpisodeId);
      const std::string stem =
          std::string(label) + "_step" + std::to_string(step);
      Write("episode_state", stem + "_whole",
            std::string(1, static_cast<char>(mode_bits)) + blob);
      Write("episode_state", stem + "_to_seal",
            std::string(1, static_cast<char>(mode_bits | 1)) +
                blob.substr(0, blob.size() - 32));
    }
    const std::string blob = codec->Encode(SampleHistory(3), "other-episode");
    Write("episode_state", std::string(label) + "_near_other_episode",
          std::string(1, static_cast<char>(mode_bits)) + blob);
  }
  Write("episode_state", "empty", std::string(1, '\0'));
}

std::string ImageInput(int mode, int width, int height,
                       const std::string& data) {
  std::string input(1, static_cast<char>(mode));
  for (int v : {width, height}) {
    input.push_back(static_cast<char>(v & 0xff));
    input.push_back(static_cast<char>(v >> 8));
  }
  return input + data;
}

// image_fuzz: mode % 4 = RGB8, JPEG, PNG, unspecified; bit 2 = letterbox.
void ImageSeeds() {
  const int size = fuzz::TinyConfig().image_size;
  const std::vector<uint8_t> square = SyntheticImage(size, size, 1, 0);
  const std::vector<uint8_t> wide = SyntheticImage(96, 40, 2, 1);
  const std::string square_rgb(square.begin(), square.end());
  Write("image", "rgb8_exact", ImageInput(0, size, size, square_rgb));
  Write("image", "rgb8_wide_letterbox",
        ImageInput(4, 96, 40, std::string(wide.begin(), wide.end())));
  Write("image", "near_rgb8_short",
        ImageInput(0, size, size, square_rgb.substr(1)));
  const std::string jpeg = Encode(wide, 96, 40, ".jpg");
  Write("image", "jpeg_wide", ImageInput(1, 0, 0, jpeg));
  Write("image", "jpeg_progressive",
        ImageInput(5, 0, 0,
                   Encode(square, size, size, ".jpg",
                          {cv::IMWRITE_JPEG_PROGRESSIVE, 1})));
  Write("image", "near_jpeg_truncated",
        ImageInput(1, 0, 0, jpeg.substr(0, jpeg.size() / 2)));
  const std::string png = Encode(wide, 96, 40, ".png");
  Write("image", "png_wide", ImageInput(2, 0, 0, png));
  Write("image", "near_png_truncated",
        ImageInput(2, 0, 0, png.substr(0, png.size() - 12)));
}

v1::ActRequest SyntheticRequest(v1::ImageEncoding encoding) {
  const ModelConfig& config = fuzz::TinyConfig();
  v1::ActRequest request;
  request.set_episode_id(kEpisodeId);
  v1::Observation* obs = request.mutable_observation();
  obs->set_instruction("push the red block to the left");
  for (int v = 0; v < kNumViews; ++v) {
    v1::CameraImage* image = obs->add_images();
    image->set_slot(v1::CameraSlot(v + 1));
    image->set_encoding(encoding);
    const std::vector<uint8_t> pixels =
        SyntheticImage(config.image_size, config.image_size, 3, v);
    if (encoding == v1::IMAGE_ENCODING_RGB8) {
      image->set_width(config.image_size);
      image->set_height(config.image_size);
      image->set_data(pixels.data(), pixels.size());
    } else {
      image->set_data(
          Encode(pixels, config.image_size, config.image_size,
                 encoding == v1::IMAGE_ENCODING_JPEG ? ".jpg" : ".png"));
    }
  }
  for (int i = 0; i < config.state_dim; ++i) obs->add_state(0.1f * i - 0.2f);
  return request;
}

void ActRequestSeeds() {
  const EpisodeStateCodec codec(
      kFingerprint, fuzz::TinyConfig().gcrf_context_part_dim,
      EpisodeStateKeys(), fuzz::PreviousChunkFloats());
  v1::ActRequest start = SyntheticRequest(v1::IMAGE_ENCODING_RGB8);
  Write("act_request", "rgb8_start", start.SerializeAsString());
  v1::ActRequest later = start;
  later.mutable_state()->set_blob(codec.Encode(SampleHistory(5), kEpisodeId));
  later.mutable_options()->set_seed(7);
  later.mutable_options()->set_gcrf_mode(v1::GCRF_MODE_FORCED_ON);
  later.mutable_options()->set_diagnostics(v1::DIAGNOSTICS_LEVEL_FULL);
  later.set_priority(v1::PRIORITY_HIGH);
  Write("act_request", "rgb8_step5_options", later.SerializeAsString());
  v1::ActRequest rtc = later;
  rtc.mutable_options()->mutable_rtc()->set_mode(v1::RTC_MODE_GUIDED);
  rtc.mutable_options()->mutable_rtc()->set_executed_steps(4);
  rtc.mutable_options()->mutable_rtc()->set_delay_steps(2);
  rtc.mutable_options()->mutable_rtc()->set_max_guidance_weight(5.f);
  Write("act_request", "rgb8_step5_rtc_guided", rtc.SerializeAsString());
  rtc.mutable_options()->mutable_rtc()->set_delay_steps(7);
  Write("act_request", "near_rtc_delay", rtc.SerializeAsString());
  v1::ActRequest head_only = start;
  head_only.mutable_observation()->mutable_images()->DeleteSubrange(1, 2);
  Write("act_request", "rgb8_head_only", head_only.SerializeAsString());
  Write("act_request", "jpeg_start",
        SyntheticRequest(v1::IMAGE_ENCODING_JPEG).SerializeAsString());
  Write("act_request", "png_start",
        SyntheticRequest(v1::IMAGE_ENCODING_PNG).SerializeAsString());
  v1::ActRequest nan_state = start;
  nan_state.mutable_observation()->set_state(0, std::nanf(""));
  Write("act_request", "near_nan_state", nan_state.SerializeAsString());
  v1::ActRequest wrong_size = start;
  wrong_size.mutable_observation()->mutable_images(0)->set_width(31);
  Write("act_request", "near_wrong_width", wrong_size.SerializeAsString());
  v1::ActRequest foreign = start;
  foreign.mutable_state()->set_blob(
      EpisodeStateCodec("sha256:" + std::string(64, 'b'),
                        fuzz::TinyConfig().gcrf_context_part_dim)
          .Encode(SampleHistory(2), kEpisodeId));
  Write("act_request", "near_foreign_state", foreign.SerializeAsString());
}

// The first byte picks the parser (settings_files_fuzz.cc): 0 the token
// file, 1 the key file, 2 a version_policy.
void SettingsFilesSeeds() {
  const std::string tokens =
      std::string(1, '\0') +
      "# tokens\n"
      "0123456789abcdef0123456789abcdef client\n"
      "fedcba9876543210fedcba9876543210 client,priority\n"
      "admin-token-0123456789 admin\n";
  Write("settings_files", "tokens_valid", tokens);
  Write("settings_files", "tokens_near_short",
        std::string(1, '\0') + "short client\n");
  Write("settings_files", "tokens_near_role",
        std::string(1, '\0') + "0123456789abcdef0123456789abcdef root\n");
  Write("settings_files", "tokens_near_repeated",
        std::string(1, '\0') + "0123456789abcdef0123456789abcdef client\n" +
            "0123456789abcdef0123456789abcdef admin\n");
  Write("settings_files", "tokens_tenants",
        std::string(1, '\0') +
            "0123456789abcdef0123456789abcdef client tenant=lab weight=2\n"
            "fedcba9876543210fedcba9876543210 client,priority tenant=lab\n"
            "robot-token-0123456789 client,priority weight=0.5\n"
            "admin-token-0123456789 admin tenant=ops.team_1\n");
  for (const auto& [name, options] :
       std::vector<std::pair<std::string, std::string>>{
           {"tokens_near_key", "tenant=lab wieght=2"},
           {"tokens_near_no_equals", "tenant"},
           {"tokens_near_repeated_key", "weight=1 weight=1"},
           {"tokens_near_weight_zero", "weight=0"},
           {"tokens_near_weight_nan", "weight=nan"},
           {"tokens_near_weight_big", "weight=1000.01"},
           {"tokens_near_tenant_name", "tenant=lab/1"}}) {
    Write("settings_files", name,
          std::string(1, '\0') + "0123456789abcdef0123456789abcdef client " +
              options + "\n");
  }
  Write("settings_files", "tokens_near_conflicting_weight",
        std::string(1, '\0') +
            "0123456789abcdef0123456789abcdef client tenant=lab weight=2\n"
            "fedcba9876543210fedcba9876543210 client tenant=lab weight=3\n");
  const std::string key(kKeyFile);
  Write("settings_files", "keys_valid",
        std::string(1, '\1') + "# keys\n" + key + std::string(64, 'f') + "\n");
  Write("settings_files", "keys_near_odd",
        std::string(1, '\1') + key.substr(0, 63) + "\n");
  Write("settings_files", "keys_near_not_hex",
        std::string(1, '\1') + Replace(key, "00", "0g"));
  for (const auto& [name, text] :
       std::vector<std::pair<std::string, std::string>>{
           {"policy_latest", "latest:2"},
           {"policy_all", "all"},
           {"policy_specific", "specific:7,1,3"},
           {"policy_near_zero", "specific:0"},
           {"policy_near_count", "latest:"}}) {
    Write("settings_files", name, std::string(1, '\2') + text);
  }
}

// openpi websocket messages under the LIBERO mapping (as
// openpi_observation_fuzz.cc decodes them).
void OpenpiObservationSeeds() {
  using openpi::testing::MsgpackValue;
  const MsgpackValue libero = openpi::testing::LiberoObservation(16, 16);
  const std::string whole = openpi::testing::Pack(libero);
  Write("openpi_observation", "libero", whole);
  MsgpackValue first = libero;
  first.Set("reset", MsgpackValue::Bool(true));
  first.Set("episode_id", MsgpackValue::Str("fuzz-episode"));
  Write("openpi_observation", "libero_reset_episode_id",
        openpi::testing::Pack(first));
  MsgpackValue list_state = libero;
  std::vector<MsgpackValue> state;
  for (int i = 0; i < 8; ++i) state.push_back(MsgpackValue::Float(0.5 * i));
  list_state.Set("observation/state", MsgpackValue::List(state));
  list_state.Erase("observation/wrist_image").Erase("prompt");
  Write("openpi_observation", "libero_list_state_head_only",
        openpi::testing::Pack(list_state));
  MsgpackValue dtype = libero;
  dtype.Set("observation/state",
            openpi::testing::NdArray("<i2", {8}, std::string(16, '\0')));
  Write("openpi_observation", "near_state_dtype", openpi::testing::Pack(dtype));
  MsgpackValue bytes = libero;
  bytes.Set(
      "observation/image",
      openpi::testing::NdArray("|u1", {16, 16, 3}, std::string(767, 'x')));
  Write("openpi_observation", "near_image_bytes", openpi::testing::Pack(bytes));
  Write("openpi_observation", "near_truncated",
        whole.substr(0, whole.size() - 9));
}

}  // namespace
}  // namespace gcvla

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s <corpus_dir>\n", argv[0]);
    return 2;
  }
  gcvla::corpus_root = argv[1];
  gcvla::ConfigSeeds();
  gcvla::SafetensorsSeeds();
  gcvla::ManifestSeeds();
  gcvla::EpisodeStateSeeds();
  gcvla::ImageSeeds();
  gcvla::ActRequestSeeds();
  gcvla::SettingsFilesSeeds();
  gcvla::OpenpiObservationSeeds();
  return 0;
}
