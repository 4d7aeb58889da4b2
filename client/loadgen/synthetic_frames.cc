#include "client/loadgen/synthetic_frames.h"

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <utility>

#include "absl/strings/str_cat.h"
#include "client/observation_builder.h"

namespace gcvla::loadgen {
namespace {

constexpr v1::CameraSlot kSlots[] = {v1::CAMERA_SLOT_HEAD,
                                     v1::CAMERA_SLOT_WRIST_LEFT,
                                     v1::CAMERA_SLOT_WRIST_RIGHT};

absl::Status Validate(const SyntheticFrames::Options& o) {
  if (o.image_size < 8 || o.image_size > 4096) {
    return absl::InvalidArgumentError(
        absl::StrCat("image_size must be in [8, 4096], got ", o.image_size));
  }
  if (o.num_frames < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("num_frames must be >= 1, got ", o.num_frames));
  }
  if (o.state_dim < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("state_dim must be >= 0, got ", o.state_dim));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<std::unique_ptr<SyntheticFrames>> SyntheticFrames::Create(
    const Options& options) {
  if (absl::Status s = Validate(options); !s.ok()) return s;
  std::vector<v1::Observation> frames;
  for (int f = 0; f < options.num_frames; ++f) {
    v1::Observation observation;
    observation.set_instruction(options.instruction);
    for (int view = 0; view < 3; ++view) {
      absl::StatusOr<v1::CameraImage> image = client::MakeCameraImage(
          client::SyntheticSceneImage(options.image_size, f, view),
          kSlots[view], options.encoding, options.jpeg_quality);
      if (!image.ok()) return image.status();
      *observation.add_images() = *std::move(image);
    }
    for (int i = 0; i < options.state_dim; ++i) {
      observation.add_state(0.05f * static_cast<float>((f + i) % 7) - 0.15f);
    }
    frames.push_back(std::move(observation));
  }
  return std::unique_ptr<SyntheticFrames>(
      new SyntheticFrames(std::move(frames)));
}

const v1::Observation& SyntheticFrames::Frame(int64_t episode,
                                              int64_t step) const {
  const int64_t n = static_cast<int64_t>(frames_.size());
  return frames_[static_cast<size_t>(((episode + step) % n + n) % n)];
}

int64_t SyntheticFrames::mean_image_bytes() const {
  int64_t total = 0;
  for (const v1::Observation& frame : frames_) {
    for (const v1::CameraImage& image : frame.images()) {
      total += static_cast<int64_t>(image.data().size());
    }
  }
  return total / static_cast<int64_t>(frames_.size());
}

}  // namespace gcvla::loadgen
