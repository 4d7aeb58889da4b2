#include "client/observation_builder.h"

#include <cstdio>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace gcvla::client {
namespace {

using ::testing::ElementsAre;

// 5x3 with every pixel distinct, so a swapped channel or a transposed row
// shows up.
cv::Mat DistinctRgb() {
  cv::Mat rgb(3, 5, CV_8UC3);
  for (int y = 0; y < rgb.rows; ++y) {
    for (int x = 0; x < rgb.cols; ++x) {
      rgb.at<cv::Vec3b>(y, x) = cv::Vec3b(10 * x + y, 100 + y, 200 + x);
    }
  }
  return rgb;
}

// Writes `rgb` as a PNG in the test's temp dir and returns the path.
std::string WritePng(const cv::Mat& rgb, const std::string& name) {
  const std::string path = ::testing::TempDir() + "/" + name;
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  EXPECT_TRUE(cv::imwrite(path, bgr));
  return path;
}

bool SamePixels(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() &&
         cv::norm(a, b, cv::NORM_INF) == 0;
}

TEST(ParseFloatListTest, ParsesCommaSeparatedFloats) {
  absl::StatusOr<std::vector<float>> values = ParseFloatList("0.5, -2,3e-1");
  ASSERT_TRUE(values.ok()) << values.status();
  EXPECT_THAT(*values, ElementsAre(0.5f, -2.f, 0.3f));
  EXPECT_THAT(*ParseFloatList(""), ElementsAre());
}

TEST(ParseFloatListTest, ErrorNamesTheBadElement) {
  EXPECT_EQ(ParseFloatList("0.1,abc,3").status(),
            absl::InvalidArgumentError(
                "element 1 (\"abc\") of \"0.1,abc,3\" is not a finite float"));
  EXPECT_EQ(ParseFloatList("1,,2").status(),
            absl::InvalidArgumentError(
                "element 1 (\"\") of \"1,,2\" is not a finite float"));
  EXPECT_EQ(ParseFloatList("nan").status(),
            absl::InvalidArgumentError(
                "element 0 (\"nan\") of \"nan\" is not a finite float"));
}

TEST(LoadCameraImageTest, RawIsPixelExactRgb) {
  const cv::Mat rgb = DistinctRgb();
  const std::string path = WritePng(rgb, "raw_source.png");

  absl::StatusOr<v1::CameraImage> image = LoadCameraImage(
      path, v1::CAMERA_SLOT_WRIST_LEFT, v1::IMAGE_ENCODING_RGB8);

  ASSERT_TRUE(image.ok()) << image.status();
  EXPECT_EQ(image->slot(), v1::CAMERA_SLOT_WRIST_LEFT);
  EXPECT_EQ(image->encoding(), v1::IMAGE_ENCODING_RGB8);
  EXPECT_EQ(image->width(), 5u);
  EXPECT_EQ(image->height(), 3u);
  ASSERT_EQ(image->data().size(), 5u * 3u * 3u);
  // Row 1, column 2: R = 10 * 2 + 1, G = 100 + 1, B = 200 + 2.
  const size_t offset = (1 * 5 + 2) * 3;
  EXPECT_EQ(static_cast<uint8_t>(image->data()[offset]), 21);
  EXPECT_EQ(static_cast<uint8_t>(image->data()[offset + 1]), 101);
  EXPECT_EQ(static_cast<uint8_t>(image->data()[offset + 2]), 202);
  EXPECT_TRUE(SamePixels(*DecodeCameraImage(*image), rgb));
}

TEST(LoadCameraImageTest, PngIsPixelExactAfterDecoding) {
  const cv::Mat rgb = DistinctRgb();
  const std::string path = WritePng(rgb, "png_source.png");

  absl::StatusOr<v1::CameraImage> image =
      LoadCameraImage(path, v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG);

  ASSERT_TRUE(image.ok()) << image.status();
  EXPECT_EQ(image->encoding(), v1::IMAGE_ENCODING_PNG);
  EXPECT_EQ(image->width(), 5u);
  EXPECT_EQ(image->height(), 3u);
  EXPECT_EQ(image->data().substr(1, 3), "PNG");
  absl::StatusOr<cv::Mat> decoded = DecodeCameraImage(*image);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_TRUE(SamePixels(*decoded, rgb));
}

TEST(LoadCameraImageTest, JpegKeepsTheSize) {
  const std::string path = WritePng(
      cv::Mat(16, 24, CV_8UC3, cv::Scalar(90, 90, 90)), "jpeg_source.png");

  absl::StatusOr<v1::CameraImage> image =
      LoadCameraImage(path, v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_JPEG, 95);

  ASSERT_TRUE(image.ok()) << image.status();
  EXPECT_EQ(image->encoding(), v1::IMAGE_ENCODING_JPEG);
  EXPECT_EQ(static_cast<uint8_t>(image->data()[0]), 0xFF);
  EXPECT_EQ(static_cast<uint8_t>(image->data()[1]), 0xD8);
  absl::StatusOr<cv::Mat> decoded = DecodeCameraImage(*image);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->cols, 24);
  EXPECT_EQ(decoded->rows, 16);
}

TEST(LoadCameraImageTest, MissingAndNonImageFilesAreErrors) {
  const std::string missing = ::testing::TempDir() + "/no_such_image.png";
  EXPECT_EQ(
      LoadCameraImage(missing, v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG)
          .status(),
      absl::NotFoundError("no image file at " + missing));

  const std::string text = ::testing::TempDir() + "/not_an_image.png";
  std::FILE* file = std::fopen(text.c_str(), "w");
  ASSERT_NE(file, nullptr);
  std::fputs("hello", file);
  std::fclose(file);
  EXPECT_EQ(
      LoadCameraImage(text, v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG)
          .status(),
      absl::InvalidArgumentError("not an image OpenCV can read: " + text));
}

TEST(MakeCameraImageTest, RejectsNonRgbAndBadQuality) {
  EXPECT_EQ(MakeCameraImage(cv::Mat(2, 2, CV_8UC1), v1::CAMERA_SLOT_HEAD,
                            v1::IMAGE_ENCODING_PNG)
                .status(),
            absl::InvalidArgumentError("expected a non-empty 8-bit 3-channel "
                                       "RGB image, got 2x2 of OpenCV type 0"));
  EXPECT_EQ(
      MakeCameraImage(DistinctRgb(), v1::CAMERA_SLOT_HEAD,
                      v1::IMAGE_ENCODING_JPEG, 0)
          .status(),
      absl::InvalidArgumentError("jpeg_quality must be in 1..100, got 0"));
  EXPECT_EQ(MakeCameraImage(DistinctRgb(), v1::CAMERA_SLOT_HEAD,
                            v1::IMAGE_ENCODING_UNSPECIFIED)
                .status(),
            absl::InvalidArgumentError(
                "image encoding must be rgb8, jpeg or png, got unspecified"));
}

}  // namespace
}  // namespace gcvla::client

namespace gcvla::client {
namespace {

TEST(SyntheticSceneImageTest, IsDeterministicAndDiffersByViewAndScene) {
  const cv::Mat a = SyntheticSceneImage(64, /*scene=*/3, /*view=*/1);
  ASSERT_EQ(a.rows, 64);
  ASSERT_EQ(a.cols, 64);
  ASSERT_EQ(a.type(), CV_8UC3);
  EXPECT_EQ(cv::norm(a, SyntheticSceneImage(64, 3, 1), cv::NORM_INF), 0.0);
  EXPECT_GT(cv::norm(a, SyntheticSceneImage(64, 3, 2), cv::NORM_L1), 1000.0);
  EXPECT_GT(cv::norm(a, SyntheticSceneImage(64, 4, 1), cv::NORM_L1), 1000.0);
}

}  // namespace
}  // namespace gcvla::client
