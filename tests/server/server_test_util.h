// Shared fixtures for the server/ request-path tests: the shipped tiny
// config, fixed fingerprints, and synthetic images (raw RGB8, and JPEG/PNG
// made with cv::imencode). Header-only; each test binary includes it.
#ifndef GCVLA_TESTS_SERVER_SERVER_TEST_UTIL_H_
#define GCVLA_TESTS_SERVER_SERVER_TEST_UTIL_H_

#include <cstdint>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "gcvla/v1/policy.pb.h"
#include "gtest/gtest.h"
#include "models/model_config.h"
#include "opencv2/core.hpp"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace gcvla {
namespace testing_util {

inline const std::string kFingerprint = "sha256:" + std::string(64, 'a');
inline const std::string kOtherFingerprint = "sha256:" + std::string(64, 'b');

inline std::string TinyConfigJson() {
  std::ifstream in(std::string(GCVLA_SOURCE_DIR) + "/models/configs/tiny.json");
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

inline ModelConfig TinyConfig() {
  absl::StatusOr<ModelConfig> config = ModelConfig::FromJson(TinyConfigJson());
  EXPECT_TRUE(config.ok()) << config.status();
  return config.ok() ? *config : ModelConfig();
}

// Pixel (x, y) = (x * 7 + y, y * 5, (x + y) * 3) mod 256: every pixel
// differs from its neighbours, so a shift or transposition shows.
inline std::vector<uint8_t> PatternRgb(int width, int height) {
  std::vector<uint8_t> rgb;
  rgb.reserve(size_t(width) * height * 3);
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      rgb.push_back(uint8_t((x * 7 + y) & 0xff));
      rgb.push_back(uint8_t((y * 5) & 0xff));
      rgb.push_back(uint8_t(((x + y) * 3) & 0xff));
    }
  }
  return rgb;
}

inline v1::CameraImage Rgb8Image(v1::CameraSlot slot, int width, int height,
                                 const std::vector<uint8_t>& rgb) {
  v1::CameraImage image;
  image.set_slot(slot);
  image.set_encoding(v1::IMAGE_ENCODING_RGB8);
  image.set_width(width);
  image.set_height(height);
  image.set_data(rgb.data(), rgb.size());
  return image;
}

// Encodes RGB bytes as ".jpg" or ".png" (OpenCV wants BGR).
inline std::string Encode(const std::vector<uint8_t>& rgb, int width,
                          int height, const std::string& extension) {
  cv::Mat as_rgb(height, width, CV_8UC3, const_cast<uint8_t*>(rgb.data()));
  cv::Mat bgr;
  cv::cvtColor(as_rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<uint8_t> bytes;
  EXPECT_TRUE(cv::imencode(extension, bgr, bytes));
  return std::string(bytes.begin(), bytes.end());
}

inline v1::CameraImage EncodedImage(v1::CameraSlot slot,
                                    v1::ImageEncoding encoding,
                                    const std::string& data) {
  v1::CameraImage image;
  image.set_slot(slot);
  image.set_encoding(encoding);
  image.set_data(data);
  return image;
}

}  // namespace testing_util
}  // namespace gcvla

#endif  // GCVLA_TESTS_SERVER_SERVER_TEST_UTIL_H_
