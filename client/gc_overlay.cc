#include "client/gc_overlay.h"

#include <algorithm>
#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "absl/strings/str_cat.h"

namespace gcvla::client {
namespace {

constexpr int kGridSide = 10;

// The map clamped to [0, max] and divided by max; empty when max is 0.
cv::Mat NormalizedGrid(const std::vector<float>& map10x10) {
  cv::Mat grid(kGridSide, kGridSide, CV_32F);
  float max_value = 0;
  for (int i = 0; i < kGridSide * kGridSide; ++i) {
    const float v = std::isfinite(map10x10[i]) ? std::max(map10x10[i], 0.f) : 0;
    grid.at<float>(i / kGridSide, i % kGridSide) = v;
    max_value = std::max(max_value, v);
  }
  if (max_value <= 0) return cv::Mat();
  return grid / max_value;
}

}  // namespace

absl::StatusOr<cv::Mat> OverlayMagnitudeMap(const cv::Mat& rgb,
                                            const std::vector<float>& map10x10,
                                            float alpha) {
  if (rgb.empty() || rgb.type() != CV_8UC3) {
    return absl::InvalidArgumentError(
        "OverlayMagnitudeMap needs a non-empty 8-bit 3-channel RGB image");
  }
  if (map10x10.size() != kGridSide * kGridSide) {
    return absl::InvalidArgumentError(absl::StrCat(
        "magnitude map must have 100 values, has ", map10x10.size()));
  }
  if (!(alpha >= 0 && alpha <= 1)) {
    return absl::InvalidArgumentError(
        absl::StrCat("alpha must be in [0, 1], got ", alpha));
  }
  const cv::Mat grid = NormalizedGrid(map10x10);
  if (grid.empty()) return rgb.clone();

  cv::Mat magnitude;  // m in [0, 1] per pixel, CV_32F
  cv::resize(grid, magnitude, rgb.size(), 0, 0, cv::INTER_NEAREST);

  cv::Mat magnitude_u8, color_bgr, color_rgb;
  magnitude.convertTo(magnitude_u8, CV_8U, 255.0);
  cv::applyColorMap(magnitude_u8, color_bgr, cv::COLORMAP_JET);
  cv::cvtColor(color_bgr, color_rgb, cv::COLOR_BGR2RGB);

  cv::Mat image_f, color_f, weight3;
  rgb.convertTo(image_f, CV_32FC3);
  color_rgb.convertTo(color_f, CV_32FC3);
  const cv::Mat weight = magnitude * alpha;
  cv::merge(std::vector<cv::Mat>(3, weight), weight3);
  const cv::Mat blended =
      image_f.mul(cv::Scalar::all(1.0) - weight3) + color_f.mul(weight3);
  cv::Mat out;
  blended.convertTo(out, CV_8UC3);
  return out;
}

cv::Mat LetterboxToSquare(const cv::Mat& rgb) {
  if (rgb.cols == rgb.rows) return rgb;
  const int side = std::max(rgb.cols, rgb.rows);
  cv::Mat canvas(side, side, rgb.type(), cv::Scalar::all(0));
  rgb.copyTo(canvas(cv::Rect((side - rgb.cols) / 2, (side - rgb.rows) / 2,
                             rgb.cols, rgb.rows)));
  return canvas;
}

}  // namespace gcvla::client
