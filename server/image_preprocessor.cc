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

// What the header of a JPEG or PNG says, read without decoding.
struct CompressedHeader {
  PixelSize size;
  // JPEG: progressive (SOF2/6/10/14): the decoder keeps every coefficient of
  // the whole image, whatever the DCT scale, and decodes each scan.
  bool progressive = false;
  int scans = 0;  // JPEG start-of-scan segments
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

bool IsProgressiveFrame(unsigned char marker) {
  return marker == 0xC2 || marker == 0xC6 || marker == 0xCA || marker == 0xCE;
}

// After an SOS header at `pos`, the entropy-coded data runs to the next
// marker that is neither a stuffed 0xFF00 nor a restart marker.
size_t SkipEntropyCodedData(absl::string_view data, size_t pos) {
  while (pos + 1 < data.size()) {
    if (static_cast<unsigned char>(data[pos]) != 0xFF) {
      ++pos;
      continue;
    }
    const unsigned char next = data[pos + 1];
    if (next == 0x00 || (next >= 0xD0 && next <= 0xD7) || next == 0xFF) {
      pos += next == 0xFF ? 1 : 2;
      continue;
    }
    return pos;
  }
  return data.size();
}

// Walks every JPEG marker segment: the first start-of-frame gives the size
// and kind, and each start-of-scan is counted, so a file with thousands of
// tiny progressive scans is known before it is decoded.
bool ReadJpegHeader(absl::string_view data, CompressedHeader* header) {
  if (data.size() < 4 || BigEndian(data, 0, 2) != 0xFFD8) return false;
  bool have_frame = false;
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
    if (marker == 0xD9) break;  // EOI
    const size_t length = BigEndian(data, pos + 2, 2);
    if (length < 2) return false;
    if (IsStartOfFrame(marker) && !have_frame) {
      if (pos + 9 > data.size()) return false;
      header->size.height = BigEndian(data, pos + 5, 2);
      header->size.width = BigEndian(data, pos + 7, 2);
      header->progressive = IsProgressiveFrame(marker);
      have_frame = true;
    }
    pos += 2 + length;
    if (marker == 0xDA) {  // SOS: a scan, then its entropy-coded data
      if (!have_frame) return false;
      ++header->scans;
      pos = SkipEntropyCodedData(data, pos);
    }
  }
  return have_frame;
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

// Checks a JPEG/PNG payload and its header against the limits and the
// declared width/height, without decoding.
absl::StatusOr<CompressedHeader> CheckCompressedHeader(
    const v1::CameraImage& image, const ImageLimits& limits,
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
  CompressedHeader header;
  if (!(png ? ReadPngSize(data, &header.size)
            : ReadJpegHeader(data, &header))) {
    return ImageError(field, absl::StrCat(format,
                                          " data could not be decoded: "
                                          "no ",
                                          format, " header found"));
  }
  const PixelSize& size = header.size;
  if (absl::Status s = CheckSize(size, limits, field); !s.ok()) return s;
  if ((image.width() != 0 && image.width() != size.width) ||
      (image.height() != 0 && image.height() != size.height)) {
    return ImageError(
        field, absl::StrCat(format, " image is ", size.width, "x", size.height,
                            ", but width/height say ", image.width(), "x",
                            image.height()));
  }
  if (header.scans > limits.max_jpeg_scans) {
    return ImageError(field, absl::StrCat("JPEG has ", header.scans,
                                          " scans, more than the limit of ",
                                          limits.max_jpeg_scans));
  }
  return header;
}

// The DCT reduction a JPEG is decoded at (PNGs: 1).
int DecodeReduction(const v1::CameraImage& image,
                    const CompressedHeader& header, int image_size) {
  if (image.encoding() == v1::IMAGE_ENCODING_PNG) return 1;
  return JpegReduction(header.size, image_size);
}

// Checks the header (CheckCompressedHeader), then decodes at Reduction().
absl::StatusOr<cv::Mat> DecodeCompressed(const v1::CameraImage& image,
                                         int image_size,
                                         const ImageLimits& limits,
                                         absl::string_view field) {
  const absl::StatusOr<CompressedHeader> header =
      CheckCompressedHeader(image, limits, field);
  if (!header.ok()) return header.status();
  const bool png = image.encoding() == v1::IMAGE_ENCODING_PNG;
  const char* format = png ? "PNG" : "JPEG";
  const absl::string_view data = image.data();
  const PixelSize& size = header->size;
  const int reduction = DecodeReduction(image, *header, image_size);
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

absl::StatusOr<int64_t> DecodedPixels(const v1::CameraImage& image,
                                      int image_size, const ImageLimits& limits,
                                      absl::string_view field) {
  if (image.encoding() != v1::IMAGE_ENCODING_JPEG &&
      image.encoding() != v1::IMAGE_ENCODING_PNG) {
    return 0;  // RGB8 is in the message already; PrepareImage checks it
  }
  const absl::StatusOr<CompressedHeader> header =
      CheckCompressedHeader(image, limits, field);
  if (!header.ok()) return header.status();
  // A progressive JPEG keeps every coefficient of the full image whatever
  // the scale it is decoded at.
  const int64_t reduction =
      header->progressive ? 1 : DecodeReduction(image, *header, image_size);
  return ((header->size.width + reduction - 1) / reduction) *
         ((header->size.height + reduction - 1) / reduction);
}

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
