#ifndef GCVLA_CLIENT_OBSERVATION_BUILDER_H_
#define GCVLA_CLIENT_OBSERVATION_BUILDER_H_

// Helpers that turn files, images and command-line text into the pieces of a
// v1::Observation. Stateless free functions; safe from any thread.

#include <opencv2/core/mat.hpp>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::client {

// Encodes an 8-bit, 3-channel RGB image as `encoding` (JPEG is the lean
// choice, see DESIGN.md: payload size dominates loopback latency; PNG and
// RGB8 are lossless). width/height are always set (the server checks them
// against the decoded size). `jpeg_quality` is 1..100 and only used for
// JPEG.
absl::StatusOr<v1::CameraImage> MakeCameraImage(const cv::Mat& rgb,
                                                v1::CameraSlot slot,
                                                v1::ImageEncoding encoding,
                                                int jpeg_quality = 90);

// Reads any image OpenCV reads (as 8-bit colour) and re-encodes it as
// `send_as`. NOT_FOUND when the file is missing; INVALID_ARGUMENT when it is
// not an image.
absl::StatusOr<v1::CameraImage> LoadCameraImage(const std::string& path,
                                                v1::CameraSlot slot,
                                                v1::ImageEncoding send_as,
                                                int jpeg_quality = 90);

// Decodes `image` (any encoding) back to 8-bit RGB.
absl::StatusOr<cv::Mat> DecodeCameraImage(const v1::CameraImage& image);

// A synthetic size x size RGB frame for tests, demos and load generation: a
// gradient with a red block whose place depends on (scene, view), plus mild
// deterministic noise so that JPEG sizes are realistic.
cv::Mat SyntheticSceneImage(int size, int scene, int view);

// "0.1, -2,3e-1" -> {0.1, -2, 0.3}; "" -> {}. Every element must be a
// finite float; the error names the first bad one by index and text.
absl::StatusOr<std::vector<float>> ParseFloatList(absl::string_view text);

}  // namespace gcvla::client

#endif  // GCVLA_CLIENT_OBSERVATION_BUILDER_H_
