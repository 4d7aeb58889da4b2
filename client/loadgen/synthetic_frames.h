// Synthetic camera frames for load generation: a pool of observations with
// all three views (head, wrist_left, wrist_right) at image_size^2, encoded
// once up front so no request pays for encoding. Each frame is a smooth
// gradient with a bright block placed by frame and view plus mild noise, so
// JPEG sizes resemble real camera images rather than flat colour. Immutable
// after Create(); Frame() is safe from any thread.
#ifndef GCVLA_CLIENT_LOADGEN_SYNTHETIC_FRAMES_H_
#define GCVLA_CLIENT_LOADGEN_SYNTHETIC_FRAMES_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "client/observation_builder.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::loadgen {

class SyntheticFrames {
 public:
  struct Options {
    int image_size = 224;  // pixels per side, 8..4096
    v1::ImageEncoding encoding = v1::IMAGE_ENCODING_JPEG;
    int jpeg_quality = 90;  // 1..100
    int num_frames = 8;     // distinct observations in the pool, >= 1
    int state_dim = 8;      // floats of robot state per observation, >= 0
    std::string instruction = "pick up the red block and place it in the bin";
  };

  static absl::StatusOr<std::unique_ptr<SyntheticFrames>> Create(
      const Options& options);

  // The observation for `step` of episode `episode`: consecutive steps walk
  // through the pool, different episodes start at different frames.
  const v1::Observation& Frame(int64_t episode, int64_t step) const;

  int num_frames() const { return static_cast<int>(frames_.size()); }
  // Bytes of image data in one observation (all views), averaged.
  int64_t mean_image_bytes() const;

 private:
  explicit SyntheticFrames(std::vector<v1::Observation> frames)
      : frames_(std::move(frames)) {}

  const std::vector<v1::Observation> frames_;
};

}  // namespace gcvla::loadgen

#endif  // GCVLA_CLIENT_LOADGEN_SYNTHETIC_FRAMES_H_
