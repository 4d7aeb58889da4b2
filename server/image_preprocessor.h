// PrepareImage: one wire CameraImage (RGB8, JPEG or PNG) checked against
// ImageLimits, decoded, and resized to the model's image_size x image_size
// RGB8 (row-major HWC) under the package's resize policy. Stateless; safe
// from any thread. Every error is INVALID_ARGUMENT and starts with `field`.
#ifndef GCVLA_SERVER_IMAGE_PREPROCESSOR_H_
#define GCVLA_SERVER_IMAGE_PREPROCESSOR_H_

#include <cstdint>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "gcvla/v1/policy.pb.h"
#include "models/model_config.h"

namespace gcvla {

struct ImageLimits {
  // Largest accepted source image, in pixels per side, whatever the
  // encoding. JPEG/PNG sizes are read from the header before decoding, so a
  // small file that inflates to a huge image is refused without decoding.
  int max_width = 4096;
  int max_height = 4096;
  // Largest accepted JPEG/PNG payload (RGB8 is bounded by the sizes above).
  int64_t max_encoded_bytes = 16 << 20;
  // Most start-of-scan segments in one JPEG (a baseline JPEG has 1, a
  // progressive one about 10): each scan is a full pass of the decoder.
  int max_jpeg_scans = 64;
};

// The pixels decoding `image` takes, from its header alone, checked as
// PrepareImage checks it (INVALID_ARGUMENT naming `field`): a baseline JPEG
// at the DCT scale PrepareImage decodes it at, a progressive JPEG and a PNG
// at full size; 0 for RGB8, which is in the message already.
absl::StatusOr<int64_t> DecodedPixels(const v1::CameraImage& image,
                                      int image_size, const ImageLimits& limits,
                                      absl::string_view field);

// Returns image_size * image_size * 3 bytes. RGB8 of exactly image_size^2 is
// passed through unchanged. Otherwise the image is shrunk with INTER_AREA or
// grown with INTER_LINEAR: kStretch fills the square; kLetterbox keeps the
// aspect ratio, fits the image inside and centres it on black. JPEG EXIF
// orientation is ignored: pixels are used as stored.
// `field` names the image in errors, e.g. "observation.images[1]
// (wrist_left): RGB8 data has 100 bytes, expected 12288 for 64x64".
absl::StatusOr<std::vector<uint8_t>> PrepareImage(const v1::CameraImage& image,
                                                  int image_size,
                                                  ResizePolicy resize_policy,
                                                  const ImageLimits& limits,
                                                  absl::string_view field);

}  // namespace gcvla

#endif  // GCVLA_SERVER_IMAGE_PREPROCESSOR_H_
