// Tests for PrepareImage: RGB8/JPEG/PNG decoding, the two resize policies,
// and every refusal with its message.
#include "server/image_preprocessor.h"

#include <array>
#include <cstdlib>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/server/server_test_util.h"

namespace gcvla {
namespace {

using ::gcvla::testing_util::Encode;
using ::gcvla::testing_util::EncodedImage;
using ::gcvla::testing_util::PatternRgb;
using ::gcvla::testing_util::Rgb8Image;
using ::testing::ElementsAre;
using ::testing::HasSubstr;

constexpr int kSize = 32;  // tiny's image_size
constexpr char kField[] = "observation.images[1] (wrist_left)";
using Rgb = std::array<int, 3>;

Rgb PixelAt(const std::vector<uint8_t>& image, int x, int y) {
  const size_t i = (size_t(y) * kSize + x) * 3;
  return {image[i], image[i + 1], image[i + 2]};
}

// 64x32, quadrants: top-left red, top-right blue, bottom-left green,
// bottom-right white.
std::vector<uint8_t> Quadrants64x32() {
  std::vector<uint8_t> rgb;
  for (int y = 0; y < 32; ++y) {
    for (int x = 0; x < 64; ++x) {
      const bool right = x >= 32, bottom = y >= 16;
      Rgb c = !bottom ? (right ? Rgb{0, 0, 255} : Rgb{255, 0, 0})
                      : (right ? Rgb{255, 255, 255} : Rgb{0, 255, 0});
      for (int v : c) rgb.push_back(uint8_t(v));
    }
  }
  return rgb;
}

absl::StatusOr<std::vector<uint8_t>> Prepare(
    const v1::CameraImage& image,
    ResizePolicy policy = ResizePolicy::kLetterbox,
    const ImageLimits& limits = ImageLimits()) {
  return PrepareImage(image, kSize, policy, limits, kField);
}

void ExpectRefused(const absl::StatusOr<std::vector<uint8_t>>& prepared,
                   const std::string& message) {
  ASSERT_FALSE(prepared.ok());
  EXPECT_EQ(prepared.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(prepared.status().message(), message);
}

TEST(PrepareImageTest, Rgb8AtModelSizePassesThroughExactly) {
  const std::vector<uint8_t> rgb = PatternRgb(kSize, kSize);
  absl::StatusOr<std::vector<uint8_t>> out =
      Prepare(Rgb8Image(v1::CAMERA_SLOT_HEAD, kSize, kSize, rgb));
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(*out, rgb);
}

TEST(PrepareImageTest, PngDecodesPixelExactAtModelSize) {
  const std::vector<uint8_t> rgb = PatternRgb(kSize, kSize);
  absl::StatusOr<std::vector<uint8_t>> out =
      Prepare(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG,
                           Encode(rgb, 32, 32, ".png")));
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(*out, rgb);
}

TEST(PrepareImageTest, GrayscalePngBecomesRgb) {
  cv::Mat gray(kSize, kSize, CV_8UC1, cv::Scalar(77));
  std::vector<uint8_t> png;
  ASSERT_TRUE(cv::imencode(".png", gray, png));
  absl::StatusOr<std::vector<uint8_t>> out =
      Prepare(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG,
                           std::string(png.begin(), png.end())));
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->size(), 3072u);
  EXPECT_EQ(PixelAt(*out, 5, 9), (Rgb{77, 77, 77}));
}

TEST(PrepareImageTest, JpegDecodesAsRgbNotBgr) {
  // A flat colour survives JPEG within a few levels; BGR order would swap
  // 200 and 50.
  const std::vector<uint8_t> rgb = [] {
    std::vector<uint8_t> v;
    for (int i = 0; i < kSize * kSize; ++i) v.insert(v.end(), {200, 100, 50});
    return v;
  }();
  v1::CameraImage image =
      EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_JPEG,
                   Encode(rgb, 32, 32, ".jpg"));
  image.set_width(32);  // declared and matching
  image.set_height(32);
  absl::StatusOr<std::vector<uint8_t>> out = Prepare(image);
  ASSERT_TRUE(out.ok()) << out.status();
  ASSERT_EQ(out->size(), 3072u);
  for (int i = 0; i < kSize * kSize; ++i) {
    EXPECT_LE(std::abs((*out)[3 * i] - 200), 3) << i;
    EXPECT_LE(std::abs((*out)[3 * i + 1] - 100), 3) << i;
    EXPECT_LE(std::abs((*out)[3 * i + 2] - 50), 3) << i;
  }
}

TEST(PrepareImageTest, LargeJpegDecodedAtReducedScaleMatchesFullDecode) {
  // 256x128 -> a 32x32 letterbox: the JPEG is decoded at 1/4 scale (64x32,
  // still covering the model size). Compare with the same pixels sent as
  // lossless PNG, decoded at full size: they differ only by JPEG loss.
  constexpr int kWidth = 256, kHeight = 128;
  std::vector<uint8_t> rgb;
  for (int y = 0; y < kHeight; ++y) {
    for (int x = 0; x < kWidth; ++x) {
      rgb.insert(rgb.end(), {uint8_t(x), uint8_t(2 * y), uint8_t(128)});
    }
  }
  absl::StatusOr<std::vector<uint8_t>> jpeg =
      Prepare(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_JPEG,
                           Encode(rgb, kWidth, kHeight, ".jpg")));
  absl::StatusOr<std::vector<uint8_t>> png =
      Prepare(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG,
                           Encode(rgb, kWidth, kHeight, ".png")));
  ASSERT_TRUE(jpeg.ok()) << jpeg.status();
  ASSERT_TRUE(png.ok()) << png.status();
  ASSERT_EQ(jpeg->size(), png->size());
  int worst = 0;
  for (size_t i = 0; i < jpeg->size(); ++i) {
    worst = std::max(worst, std::abs(int((*jpeg)[i]) - int((*png)[i])));
  }
  EXPECT_LE(worst, 6);
  EXPECT_EQ(PixelAt(*png, 0, 0), (Rgb{0, 0, 0}));  // the letterbox bar
  EXPECT_EQ(PixelAt(*jpeg, 0, 0), (Rgb{0, 0, 0}));
}

TEST(PrepareImageTest, StretchFillsTheSquare) {
  absl::StatusOr<std::vector<uint8_t>> out =
      Prepare(Rgb8Image(v1::CAMERA_SLOT_HEAD, 64, 32, Quadrants64x32()),
              ResizePolicy::kStretch);
  ASSERT_TRUE(out.ok()) << out.status();
  ASSERT_EQ(out->size(), 3072u);
  EXPECT_EQ(PixelAt(*out, 0, 0), (Rgb{255, 0, 0}));
  EXPECT_EQ(PixelAt(*out, 15, 15), (Rgb{255, 0, 0}));
  EXPECT_EQ(PixelAt(*out, 31, 0), (Rgb{0, 0, 255}));
  EXPECT_EQ(PixelAt(*out, 0, 31), (Rgb{0, 255, 0}));
  EXPECT_EQ(PixelAt(*out, 16, 16), (Rgb{255, 255, 255}));
  EXPECT_EQ(PixelAt(*out, 31, 31), (Rgb{255, 255, 255}));
}

TEST(PrepareImageTest, LetterboxCentresContentBetweenBlackBars) {
  absl::StatusOr<std::vector<uint8_t>> out =
      Prepare(Rgb8Image(v1::CAMERA_SLOT_HEAD, 64, 32, Quadrants64x32()),
              ResizePolicy::kLetterbox);
  ASSERT_TRUE(out.ok()) << out.status();
  ASSERT_EQ(out->size(), 3072u);
  // 64x32 -> 32x16 content in rows 8..23; rows 0..7 and 24..31 black.
  for (int x : {0, 16, 31}) {
    EXPECT_EQ(PixelAt(*out, x, 0), (Rgb{0, 0, 0})) << x;
    EXPECT_EQ(PixelAt(*out, x, 7), (Rgb{0, 0, 0})) << x;
    EXPECT_EQ(PixelAt(*out, x, 24), (Rgb{0, 0, 0})) << x;
    EXPECT_EQ(PixelAt(*out, x, 31), (Rgb{0, 0, 0})) << x;
  }
  EXPECT_EQ(PixelAt(*out, 0, 8), (Rgb{255, 0, 0}));
  EXPECT_EQ(PixelAt(*out, 15, 15), (Rgb{255, 0, 0}));
  EXPECT_EQ(PixelAt(*out, 31, 8), (Rgb{0, 0, 255}));
  EXPECT_EQ(PixelAt(*out, 0, 23), (Rgb{0, 255, 0}));
  EXPECT_EQ(PixelAt(*out, 16, 16), (Rgb{255, 255, 255}));
  EXPECT_EQ(PixelAt(*out, 31, 23), (Rgb{255, 255, 255}));
}

TEST(PrepareImageTest, LetterboxGrowsATallImageWithSideBars) {
  // 8x16 grey -> 16x32 content in columns 8..23.
  std::vector<uint8_t> rgb(8 * 16 * 3, 90);
  absl::StatusOr<std::vector<uint8_t>> out =
      Prepare(Rgb8Image(v1::CAMERA_SLOT_HEAD, 8, 16, rgb));
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(PixelAt(*out, 7, 0), (Rgb{0, 0, 0}));
  EXPECT_EQ(PixelAt(*out, 8, 0), (Rgb{90, 90, 90}));
  EXPECT_EQ(PixelAt(*out, 23, 31), (Rgb{90, 90, 90}));
  EXPECT_EQ(PixelAt(*out, 24, 31), (Rgb{0, 0, 0}));
}

TEST(PrepareImageTest, RefusesWrongRgb8ByteCount) {
  ExpectRefused(Prepare(Rgb8Image(v1::CAMERA_SLOT_WRIST_LEFT, 64, 64,
                                  std::vector<uint8_t>(100))),
                "observation.images[1] (wrist_left): RGB8 data has 100 "
                "bytes, expected 12288 for 64x64");
}

TEST(PrepareImageTest, RefusesRgb8WithZeroWidth) {
  ExpectRefused(
      Prepare(Rgb8Image(v1::CAMERA_SLOT_HEAD, 0, 32, {})),
      std::string(kField) + ": RGB8 needs width and height, got 0x32");
}

TEST(PrepareImageTest, RefusesOversizedRgb8Width) {
  ExpectRefused(Prepare(Rgb8Image(v1::CAMERA_SLOT_HEAD, 4097, 1,
                                  std::vector<uint8_t>(4097 * 3))),
                std::string(kField) +
                    ": image is 4097x1, larger than the limit of 4096x4096");
}

TEST(PrepareImageTest, RefusesOversizedPngFromItsHeaderAlone) {
  ImageLimits limits;
  limits.max_height = 16;
  const std::string png = Encode(PatternRgb(8, 17), 8, 17, ".png");
  ExpectRefused(
      Prepare(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG, png),
              ResizePolicy::kLetterbox, limits),
      std::string(kField) +
          ": image is 8x17, larger than the limit of 4096x16");
}

TEST(PrepareImageTest, RefusesUndecodableJpegBytes) {
  ExpectRefused(
      Prepare(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_JPEG,
                           "definitely not a jpeg")),
      std::string(kField) +
          ": JPEG data could not be decoded: no JPEG header found");
}

TEST(PrepareImageTest, RefusesPngLabelledAsJpeg) {
  const std::string png = Encode(PatternRgb(32, 32), 32, 32, ".png");
  ExpectRefused(
      Prepare(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_JPEG, png)),
      std::string(kField) +
          ": JPEG data could not be decoded: no JPEG header found");
}

TEST(PrepareImageTest, RefusesPngWithCorruptPixelData) {
  std::string png = Encode(PatternRgb(32, 32), 32, 32, ".png");
  const size_t idat = png.find("IDAT");
  ASSERT_NE(idat, std::string::npos);
  for (size_t i = idat + 4; i < idat + 40; ++i) png[i] ^= 0x5a;
  ExpectRefused(
      Prepare(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG, png)),
      std::string(kField) + ": PNG data could not be decoded");
}

TEST(PrepareImageTest, RefusesJpegWithZeroHeightInItsHeader) {
  std::string jpeg = Encode(PatternRgb(32, 32), 32, 32, ".jpg");
  const size_t sof = jpeg.find("\xff\xc0");
  ASSERT_NE(sof, std::string::npos);
  jpeg[sof + 5] = 0;  // height, big-endian
  jpeg[sof + 6] = 0;
  ExpectRefused(Prepare(EncodedImage(v1::CAMERA_SLOT_HEAD,
                                     v1::IMAGE_ENCODING_JPEG, jpeg)),
                std::string(kField) + ": image has zero size 32x0");
}

TEST(PrepareImageTest, RefusesJpegWhoseDeclaredSizeDiffers) {
  v1::CameraImage image =
      EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_JPEG,
                   Encode(Quadrants64x32(), 64, 32, ".jpg"));
  image.set_width(32);
  image.set_height(32);
  ExpectRefused(Prepare(image),
                std::string(kField) +
                    ": JPEG image is 64x32, but width/height say 32x32");
}

TEST(PrepareImageTest, RefusesEncodedDataOverTheByteLimit) {
  ImageLimits limits;
  limits.max_encoded_bytes = 100;
  const std::string png = Encode(PatternRgb(32, 32), 32, 32, ".png");
  ExpectRefused(
      Prepare(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG, png),
              ResizePolicy::kLetterbox, limits),
      std::string(kField) + ": PNG data has " + std::to_string(png.size()) +
          " bytes, more than the limit of 100");
}

TEST(PrepareImageTest, RefusesUnknownEncoding) {
  v1::CameraImage image =
      Rgb8Image(v1::CAMERA_SLOT_HEAD, 32, 32, PatternRgb(32, 32));
  image.set_encoding(v1::IMAGE_ENCODING_UNSPECIFIED);
  ExpectRefused(Prepare(image),
                std::string(kField) +
                    ": unknown image encoding 0; use RGB8, JPEG or PNG");
}

std::string EncodeJpeg(const std::vector<uint8_t>& rgb, int width, int height,
                       bool progressive) {
  cv::Mat as_rgb(height, width, CV_8UC3, const_cast<uint8_t*>(rgb.data()));
  cv::Mat bgr;
  cv::cvtColor(as_rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<uint8_t> bytes;
  EXPECT_TRUE(
      cv::imencode(".jpg", bgr, bytes,
                   {cv::IMWRITE_JPEG_QUALITY, 90, cv::IMWRITE_JPEG_PROGRESSIVE,
                    progressive ? 1 : 0}));
  return std::string(bytes.begin(), bytes.end());
}

TEST(DecodedPixelsTest, CountsWhatTheDecodeAllocates) {
  const std::vector<uint8_t> rgb = PatternRgb(256, 256);
  // Baseline 256x256 for a 32x32 model: decoded at 1/8 scale.
  EXPECT_EQ(
      *DecodedPixels(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_JPEG,
                                  EncodeJpeg(rgb, 256, 256, false)),
                     kSize, ImageLimits(), kField),
      32 * 32);
  // Progressive: every coefficient of the full image is kept.
  EXPECT_EQ(
      *DecodedPixels(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_JPEG,
                                  EncodeJpeg(rgb, 256, 256, true)),
                     kSize, ImageLimits(), kField),
      256 * 256);
  EXPECT_EQ(
      *DecodedPixels(EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG,
                                  Encode(rgb, 256, 256, ".png")),
                     kSize, ImageLimits(), kField),
      256 * 256);
  EXPECT_EQ(*DecodedPixels(Rgb8Image(v1::CAMERA_SLOT_HEAD, 256, 256, rgb),
                           kSize, ImageLimits(), kField),
            0);
}

TEST(DecodedPixelsTest, RefusesFromTheHeaderAsPrepareImageDoes) {
  const absl::StatusOr<int64_t> pixels = DecodedPixels(
      EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_PNG, "not a png"),
      kSize, ImageLimits(), kField);
  ASSERT_FALSE(pixels.ok());
  EXPECT_EQ(pixels.status().message(),
            std::string(kField) +
                ": PNG data could not be decoded: no PNG header found");
}

TEST(PrepareImageTest, RefusesJpegWithMoreScansThanTheLimit) {
  const std::vector<uint8_t> rgb = PatternRgb(64, 64);
  const v1::CameraImage progressive =
      EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_JPEG,
                   EncodeJpeg(rgb, 64, 64, true));
  const v1::CameraImage baseline =
      EncodedImage(v1::CAMERA_SLOT_HEAD, v1::IMAGE_ENCODING_JPEG,
                   EncodeJpeg(rgb, 64, 64, false));
  ImageLimits limits;
  limits.max_jpeg_scans = 1;
  EXPECT_TRUE(Prepare(baseline, ResizePolicy::kLetterbox, limits).ok());
  const absl::StatusOr<std::vector<uint8_t>> refused =
      Prepare(progressive, ResizePolicy::kLetterbox, limits);
  ASSERT_FALSE(refused.ok());
  EXPECT_THAT(refused.status().message(),
              HasSubstr(std::string(kField) + ": JPEG has "));
  EXPECT_THAT(refused.status().message(),
              HasSubstr(" scans, more than the limit of 1"));
  // The default limit takes an ordinary progressive JPEG.
  EXPECT_TRUE(Prepare(progressive).ok());
}

}  // namespace
}  // namespace gcvla
