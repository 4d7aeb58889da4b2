#include "client/observation_builder.h"

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <system_error>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "proto/enum_names.h"

namespace gcvla::client {
namespace {

// Packs rows tightly: the wire format has no stride.
std::string RawRgbBytes(const cv::Mat& rgb) {
  const size_t row_bytes = static_cast<size_t>(rgb.cols) * 3;
  std::string bytes;
  bytes.reserve(row_bytes * rgb.rows);
  for (int y = 0; y < rgb.rows; ++y) {
    bytes.append(reinterpret_cast<const char*>(rgb.ptr<uint8_t>(y)), row_bytes);
  }
  return bytes;
}

absl::StatusOr<std::string> EncodeCompressed(const cv::Mat& rgb,
                                             v1::ImageEncoding encoding,
                                             int jpeg_quality) {
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<uchar> buffer;
  std::vector<int> params;
  if (encoding == v1::IMAGE_ENCODING_JPEG) {
    params = {cv::IMWRITE_JPEG_QUALITY, jpeg_quality};
  }
  const char* ext = encoding == v1::IMAGE_ENCODING_JPEG ? ".jpg" : ".png";
  if (!cv::imencode(ext, bgr, buffer, params)) {
    return absl::InternalError(absl::StrCat("OpenCV could not encode ", ext));
  }
  return std::string(buffer.begin(), buffer.end());
}

}  // namespace

absl::StatusOr<v1::CameraImage> MakeCameraImage(const cv::Mat& rgb,
                                                v1::CameraSlot slot,
                                                v1::ImageEncoding encoding,
                                                int jpeg_quality) {
  if (rgb.empty() || rgb.type() != CV_8UC3) {
    return absl::InvalidArgumentError(
        absl::StrCat("expected a non-empty 8-bit 3-channel RGB image, got ",
                     rgb.cols, "x", rgb.rows, " of OpenCV type ", rgb.type()));
  }
  if (jpeg_quality < 1 || jpeg_quality > 100) {
    return absl::InvalidArgumentError(
        absl::StrCat("jpeg_quality must be in 1..100, got ", jpeg_quality));
  }
  if (encoding != v1::IMAGE_ENCODING_RGB8 &&
      encoding != v1::IMAGE_ENCODING_JPEG &&
      encoding != v1::IMAGE_ENCODING_PNG) {
    return absl::InvalidArgumentError(absl::StrCat(
        "image encoding must be rgb8, jpeg or png, got ", WireName(encoding)));
  }
  v1::CameraImage image;
  image.set_slot(slot);
  image.set_width(rgb.cols);
  image.set_height(rgb.rows);
  image.set_encoding(encoding);
  if (encoding == v1::IMAGE_ENCODING_RGB8) {
    image.set_data(RawRgbBytes(rgb));
    return image;
  }
  try {
    absl::StatusOr<std::string> data =
        EncodeCompressed(rgb, encoding, jpeg_quality);
    if (!data.ok()) return data.status();
    image.set_data(*std::move(data));
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrCat("OpenCV: ", e.what()));
  }
  return image;
}

absl::StatusOr<v1::CameraImage> LoadCameraImage(const std::string& path,
                                                v1::CameraSlot slot,
                                                v1::ImageEncoding send_as,
                                                int jpeg_quality) {
  std::error_code error;
  if (!std::filesystem::is_regular_file(path, error)) {
    return absl::NotFoundError(absl::StrCat("no image file at ", path));
  }
  cv::Mat bgr;
  try {
    bgr = cv::imread(path, cv::IMREAD_COLOR);
  } catch (const cv::Exception& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("OpenCV could not read ", path, ": ", e.what()));
  }
  if (bgr.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("not an image OpenCV can read: ", path));
  }
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  return MakeCameraImage(rgb, slot, send_as, jpeg_quality);
}

absl::StatusOr<cv::Mat> DecodeCameraImage(const v1::CameraImage& image) {
  const std::string& data = image.data();
  if (image.encoding() == v1::IMAGE_ENCODING_RGB8) {
    const size_t expected = size_t{image.width()} * image.height() * 3;
    if (image.width() == 0 || image.height() == 0 || data.size() != expected) {
      return absl::InvalidArgumentError(
          absl::StrCat("RGB8 image ", image.width(), "x", image.height(),
                       " needs ", expected, " bytes, has ", data.size()));
    }
    cv::Mat wrapped(static_cast<int>(image.height()),
                    static_cast<int>(image.width()), CV_8UC3,
                    const_cast<char*>(data.data()));
    return wrapped.clone();
  }
  cv::Mat bgr;
  try {
    const cv::Mat buffer(1, static_cast<int>(data.size()), CV_8UC1,
                         const_cast<char*>(data.data()));
    bgr = cv::imdecode(buffer, cv::IMREAD_COLOR);
  } catch (const cv::Exception& e) {
    bgr.release();
  }
  if (bgr.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("could not decode the ", WireName(image.encoding()),
                     " image of slot ", WireName(image.slot())));
  }
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  return rgb;
}

absl::StatusOr<std::vector<float>> ParseFloatList(absl::string_view text) {
  std::vector<float> values;
  if (absl::StripAsciiWhitespace(text).empty()) return values;
  int index = 0;
  for (absl::string_view element : absl::StrSplit(text, ',')) {
    const absl::string_view stripped = absl::StripAsciiWhitespace(element);
    float value = 0;
    if (!absl::SimpleAtof(stripped, &value) || !std::isfinite(value)) {
      return absl::InvalidArgumentError(
          absl::StrCat("element ", index, " (\"", stripped, "\") of \"", text,
                       "\" is not a finite float"));
    }
    values.push_back(value);
    ++index;
  }
  return values;
}

cv::Mat SyntheticSceneImage(int size, int scene, int view) {
  cv::Mat image(size, size, CV_8UC3);
  for (int y = 0; y < size; ++y) {
    for (int x = 0; x < size; ++x) {
      image.at<cv::Vec3b>(y, x) =
          cv::Vec3b(static_cast<uint8_t>(40 + 120 * x / size),
                    static_cast<uint8_t>(60 + 100 * y / size),
                    static_cast<uint8_t>(80 + 40 * view));
    }
  }
  const int block = std::max(2, size / 5);
  const int span = std::max(1, size - block);
  const int bx = (scene * 37 + view * 71) % span;
  const int by = (scene * 53 + view * 29) % span;
  cv::rectangle(image, cv::Rect(bx, by, block, block), cv::Scalar(230, 40, 40),
                cv::FILLED);
  cv::Mat noise(size, size, CV_8UC3);
  cv::RNG rng(static_cast<uint64_t>(scene * 3 + view + 1));
  rng.fill(noise, cv::RNG::NORMAL, cv::Scalar::all(0), cv::Scalar::all(6));
  cv::Mat noisy;
  cv::add(image, noise, noisy);
  return noisy;
}

}  // namespace gcvla::client
