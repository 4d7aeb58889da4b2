// One openpi websocket message -> ObservationDecoder::Decode under the
// shipped LIBERO mapping (deploy/openpi/libero.json) on the tiny model: the
// strict msgpack reader (limits, no ext, no trailing bytes), NumPy arrays
// (dtype, dims, byte count), the mapping, the reserved keys. An accepted
// observation is one a gRPC client could have sent: one or two RGB8 views,
// each exactly width * height * 3 bytes in the slot its key maps to,
// state_dim finite values, a prompt. A refusal is INVALID_ARGUMENT naming
// an observation key.
#include <cmath>
#include <cstddef>
#include <cstdint>

#include "server/model_info.h"
#include "server/openpi/observation_decoder.h"
#include "tests/fuzz/fuzz_util.h"

namespace {

const gcvla::openpi::ObservationDecoder& Decoder() {
  static const gcvla::openpi::ObservationDecoder* decoder = [] {
    absl::StatusOr<gcvla::openpi::OpenpiMapping> mapping =
        gcvla::openpi::OpenpiMapping::Parse(
            gcvla::fuzz::ReadSourceFile("deploy/openpi/libero.json"),
            "libero.json");
    FUZZ_CHECK(mapping.ok(), "%s", mapping.status().ToString().c_str());
    const gcvla::v1::ModelInfo info = gcvla::MakeModelInfo(
        gcvla::fuzz::TinyConfig(), "sha256:" + std::string(64, 'a'), "{}",
        gcvla::RequestLimits());
    gcvla::openpi::ObservationDecoder::Options options;
    options.limits.max_bin_bytes = 1 << 20;
    absl::StatusOr<gcvla::openpi::ObservationDecoder> d =
        gcvla::openpi::ObservationDecoder::Create(*mapping, info, options);
    FUZZ_CHECK(d.ok(), "%s", d.status().ToString().c_str());
    return new gcvla::openpi::ObservationDecoder(*std::move(d));
  }();
  return *decoder;
}

bool NamesAKey(absl::string_view message) {
  for (const char* key :
       {"observation/image:", "observation/wrist_image:", "observation/state",
        "prompt:", "reset:", "episode_id:", "observation:"}) {
    if (absl::StartsWith(message, key)) return true;
  }
  return false;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const absl::StatusOr<gcvla::openpi::OpenpiObservation> decoded =
      Decoder().Decode(
          absl::string_view(reinterpret_cast<const char*>(data), size));
  if (!decoded.ok()) {
    FUZZ_CHECK(decoded.status().code() == absl::StatusCode::kInvalidArgument,
               "unexpected code: %s", decoded.status().ToString().c_str());
    FUZZ_CHECK(NamesAKey(decoded.status().message()), "names no key: %s",
               decoded.status().ToString().c_str());
    return 0;
  }
  const gcvla::v1::Observation& o = decoded->observation;
  FUZZ_CHECK(o.images_size() >= 1 && o.images_size() <= 2, "%d views",
             o.images_size());
  for (int i = 0; i < o.images_size(); ++i) {
    const gcvla::v1::CameraImage& image = o.images(i);
    FUZZ_CHECK(image.encoding() == gcvla::v1::IMAGE_ENCODING_RGB8, "encoding");
    // The head camera is required, the wrist one optional: in that order.
    FUZZ_CHECK(image.slot() == (i == 0 ? gcvla::v1::CAMERA_SLOT_HEAD
                                       : gcvla::v1::CAMERA_SLOT_WRIST_LEFT),
               "view %d in slot %d", i, int(image.slot()));
    FUZZ_CHECK(image.width() >= 1 && image.height() >= 1, "empty view");
    FUZZ_CHECK(
        image.data().size() == uint64_t(image.width()) * image.height() * 3,
        "view %d: %zu bytes for %u x %u", i, image.data().size(), image.width(),
        image.height());
  }
  FUZZ_CHECK(o.state_size() == gcvla::fuzz::TinyConfig().state_dim,
             "%d state values", o.state_size());
  for (float v : o.state()) FUZZ_CHECK(std::isfinite(v), "state not finite");
  if (decoded->episode_id.has_value()) {
    FUZZ_CHECK(
        !decoded->episode_id->empty() && decoded->episode_id->size() <= 128,
        "episode_id of %zu bytes", decoded->episode_id->size());
  }
  return 0;
}
