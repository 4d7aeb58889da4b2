#include "server/image_preprocessor.h"

#include <algorithm>
#include <cstring>
#include <exception>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "opencv2/core.hpp"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace gcvla {
namespace {

struct PixelSize {
  int64_t width = 0;
  int64_t height = 0;
};

absl::Status ImageError(absl::string_view field, absl::string_view message) {
  return absl::InvalidArgumentError(absl::StrCat(field, ": ", message));
}

uint32_t BigEndian(absl::string_view data, size_t offset, int bytes) {
  uint32_t value = 0;
  for (int i = 0; i < bytes; ++i) {
    value = (value << 8) | static_cast<unsigned char>(data[offset + i]);
  }
  return value;
}

// Width and height from the PNG IHDR chunk, which must come first.
bool ReadPngSize(absl::string_view data, PixelSize* size) {
  static constexpr char kSignature[] = "\x89PNG\r\n\x1a\n";
  if (data.size() < 24 ||
      data.substr(0, 8) != absl::string_view(kSignature, 8) ||
      data.substr(12, 4) != "IHDR") {
    return false;
  }
  size->width = BigEndian(data, 16, 4);
  size->height = BigEndian(data, 20, 4);
  return true;
}

bool IsStartOfFrame(unsigned char marker) {
  // SOF0..SOF15 except DHT (C4), JPG (C8) and DAC (CC).
  return marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 && marker != 0xC8 &&
         marker != 0xCC;
}

// Walks the JPEG marker segments up to the first start-of-frame.
bool ReadJpegSize(absl::string_view data, PixelSize* size) {
  if (data.size() < 4 || BigEndian(data, 0, 2) != 0xFFD8) return false;
  size_t pos = 2;
  while (pos + 4 <= data.size()) {
    if (static_cast<unsigned char>(data[pos]) != 0xFF) return false;
    const unsigned char marker = data[pos + 1];
    if (marker == 0xFF) {  // fill byte
      ++pos;
      continue;
    }
    if (marker == 0x01 || (marker >= 0xD0 && marker <= 0xD8)) {  // no length
      pos += 2;
      continue;
    }
    if (marker == 0xD9 || marker == 0xDA) return false;  // EOI/SOS, no frame
    const size_t length = BigEndian(data, pos + 2, 2);
    if (length < 2) return false;
    if (IsStartOfFrame(marker)) {
      if (pos + 9 > data.size()) return false;
      size->height = BigEndian(data, pos + 5, 2);
      size->width = BigEndian(data, pos + 7, 2);
      return true;
    }
    pos += 2 + length;
  }
  return false;
}

absl::Status CheckSize(const PixelSize& size, const ImageLimits& limits,
                       absl::string_view field) {
  if (size.width <= 0 || size.height <= 0) {
    return ImageError(field, absl::StrCat("image has zero size ", size.width,
                                          "x", size.height));
  }
  if (size.width > limits.max_width || size.height > limits.max_height) {
    return ImageError(
        field, absl::StrCat("image is ", size.width, "x", size.height,
                            ", larger than the limit of ", limits.max_width,
                            "x", limits.max_height));
  }
  return absl::OkStatus();
}

// A read-only cv::Mat over the RGB8 bytes (no copy).
absl::StatusOr<cv::Mat> WrapRgb8(const v1::CameraImage& image,
                                 const ImageLimits& limits,
                                 absl::string_view field) {
  const PixelSize size{image.width(), image.height()};
  if (size.width == 0 || size.height == 0) {
    return ImageError(field, absl::StrCat("RGB8 needs width and height, got ",
                                          size.width, "x", size.height));
  }
  if (absl::Status s = CheckSize(size, limits, field); !s.ok()) return s;
  const int64_t expected = size.width * size.height * 3;
  if (static_cast<int64_t>(image.data().size()) != expected) {
    return ImageError(
        field,
        absl::StrCat("RGB8 data has ", image.data().size(), " bytes, expected ",
                     expected, " for ", size.width, "x", size.height));
  }
  return cv::Mat(static_cast<int>(size.height), static_cast<int>(size.width),
                 CV_8UC3, const_cast<char*>(image.data().data()));
}

// The largest JPEG DCT-domain reduction (1, 2, 4 or 8) that still leaves
// both sides at least `image_size`: decoding a 224x224 frame for a 32x32
// model at 1/4 scale skips most of the decode, and the resize that follows
// still only shrinks.
int JpegReduction(const PixelSize& size, int image_size) {
  for (int reduction : {8, 4, 2}) {
    if ((size.width + reduction - 1) / reduction >= image_size &&
        (size.height + reduction - 1) / reduction >= image_size) {
      return reduction;
    }
  }
  return 1;
}

int ImreadFlags(int reduction) {
  const int color = reduction == 8   ? cv::IMREAD_REDUCED_COLOR_8
                    : reduction == 4 ? cv::IMREAD_REDUCED_COLOR_4
                    : reduction == 2 ? cv::IMREAD_REDUCED_COLOR_2
                                     : cv::IMREAD_COLOR;
  return color | cv::IMREAD_IGNORE_ORIENTATION;
}

// Checks the header against the limits and the declared size, then decodes
// (a JPEG at the coarsest scale that still covers image_size).
absl::StatusOr<cv::Mat> DecodeCompressed(const v1::CameraImage& image,
                                         int image_size,
                                         const ImageLimits& limits,
                                         absl::string_view field) {
  const bool png = image.encoding() == v1::IMAGE_ENCODING_PNG;
  const char* format = png ? "PNG" : "JPEG";
  const absl::string_view data = image.data();
  if (data.empty())
    return ImageError(field, absl::StrCat(format, " data is empty"));
  if (static_cast<int64_t>(data.size()) > limits.max_encoded_bytes) {
    return ImageError(field, absl::StrCat(format, " data has ", data.size(),
                                          " bytes, more than the limit of ",
                                          limits.max_encoded_bytes));
  }
  PixelSize size;
  if (!(png ? ReadPngSize(data, &size) : ReadJpegSize(data, &size))) {
    return ImageError(field, absl::StrCat(format,
                                          " data could not be decoded: "
                                          "no ",
                                          format, " header found"));
  }
  if (absl::Status s = CheckSize(size, limits, field); !s.ok()) return s;
  if ((image.width() != 0 && image.width() != size.width) ||
      (image.height() != 0 && image.height() != size.height)) {
    return ImageError(
        field, absl::StrCat(format, " image is ", size.width, "x", size.height,
                            ", but width/height say ", image.width(), "x",
                            image.height()));
  }
  const int reduction = png ? 1 : JpegReduction(size, image_size);
  cv::Mat rgb;
  try {
    const cv::Mat raw(1, static_cast<int>(data.size()), CV_8UC1,
                      const_cast<char*>(data.data()));
    const cv::Mat bgr = cv::imdecode(raw, ImreadFlags(reduction));
    if (bgr.empty() || bgr.cols != (size.width + reduction - 1) / reduction ||
        bgr.rows != (size.height + reduction - 1) / reduction) {
      return ImageError(field,
                        absl::StrCat(format, " data could not be decoded"));
    }
    cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  } catch (const std::exception& e) {
    return ImageError(
        field, absl::StrCat(format, " data could not be decoded: ", e.what()));
  }
  return rgb;
}

cv::Mat ResizeTo(const cv::Mat& src, int width, int height) {
  const bool shrinking = width <= src.cols && height <= src.rows;
  cv::Mat dst;
  cv::resize(src, dst, cv::Size(width, height), 0, 0,
             shrinking ? cv::INTER_AREA : cv::INTER_LINEAR);
  return dst;
}

// Fits `src` inside size x size keeping its aspect ratio, centred on black.
cv::Mat Letterbox(const cv::Mat& src, int size) {
  int64_t width = size, height = size;
  if (src.cols >= src.rows) {
    height = std::max<int64_t>(
        1, (int64_t{src.rows} * size + src.cols / 2) / src.cols);
  } else {
    width = std::max<int64_t>(
        1, (int64_t{src.cols} * size + src.rows / 2) / src.rows);
  }
  cv::Mat canvas(size, size, CV_8UC3, cv::Scalar(0, 0, 0));
  const cv::Rect inside(static_cast<int>((size - width) / 2),
                        static_cast<int>((size - height) / 2),
                        static_cast<int>(width), static_cast<int>(height));
  ResizeTo(src, inside.width, inside.height).copyTo(canvas(inside));
  return canvas;
}

std::vector<uint8_t> ToBytes(const cv::Mat& rgb) {
  const cv::Mat packed = rgb.isContinuous() ? rgb : rgb.clone();
  return std::vector<uint8_t>(packed.data,
                              packed.data + packed.total() * packed.elemSize());
}

}  // namespace

absl::StatusOr<std::vector<uint8_t>> PrepareImage(const v1::CameraImage& image,
                                                  int image_size,
                                                  ResizePolicy resize_policy,
                                                  const ImageLimits& limits,
                                                  absl::string_view field) {
  absl::StatusOr<cv::Mat> rgb;
  switch (image.encoding()) {
    case v1::IMAGE_ENCODING_RGB8:
      rgb = WrapRgb8(image, limits, field);
      break;
    case v1::IMAGE_ENCODING_JPEG:
    case v1::IMAGE_ENCODING_PNG:
      rgb = DecodeCompressed(image, image_size, limits, field);
      break;
    default:
      return ImageError(field, absl::StrCat("unknown image encoding ",
                                            static_cast<int>(image.encoding()),
                                            "; use RGB8, JPEG or PNG"));
  }
  if (!rgb.ok()) return rgb.status();
  if (rgb->cols == image_size && rgb->rows == image_size) return ToBytes(*rgb);
  try {
    return ToBytes(resize_policy == ResizePolicy::kStretch
                       ? ResizeTo(*rgb, image_size, image_size)
                       : Letterbox(*rgb, image_size));
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat(field, ": resizing to ", image_size,
                                            "x", image_size,
                                            " failed: ", e.what()));
  }
}

}  // namespace gcvla
