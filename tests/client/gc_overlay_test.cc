#include "client/gc_overlay.h"

#include <opencv2/core.hpp>
#include <vector>

#include "absl/status/status.h"
#include "gtest/gtest.h"

namespace gcvla::client {
namespace {

// A mid-grey 40x40 image: every 4x4 block is one cell of the 10x10 map.
cv::Mat GreyImage() {
  return cv::Mat(40, 40, CV_8UC3, cv::Scalar(128, 128, 128));
}

// Sum over channels of |out - in| per 4x4 cell.
cv::Mat ChangePerCell(const cv::Mat& in, const cv::Mat& out) {
  cv::Mat diff;
  cv::absdiff(in, out, diff);
  cv::Mat cells(10, 10, CV_64F);
  for (int r = 0; r < 10; ++r) {
    for (int c = 0; c < 10; ++c) {
      const cv::Scalar sum = cv::sum(diff(cv::Rect(4 * c, 4 * r, 4, 4)));
      cells.at<double>(r, c) = sum[0] + sum[1] + sum[2];
    }
  }
  return cells;
}

TEST(OverlayMagnitudeMapTest, AllZeroMapLeavesTheImageUnchanged) {
  const cv::Mat rgb = GreyImage();

  absl::StatusOr<cv::Mat> out =
      OverlayMagnitudeMap(rgb, std::vector<float>(100, 0.f));

  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->size(), rgb.size());
  EXPECT_EQ(out->type(), CV_8UC3);
  EXPECT_EQ(cv::norm(*out, rgb, cv::NORM_INF), 0);
}

TEST(OverlayMagnitudeMapTest, OneHotCellChangesOnlyItsRegion) {
  const cv::Mat rgb = GreyImage();
  std::vector<float> map(100, 0.f);
  map[3 * 10 + 7] = 2.5f;  // row 3, column 7

  absl::StatusOr<cv::Mat> out = OverlayMagnitudeMap(rgb, map, 0.5f);

  ASSERT_TRUE(out.ok()) << out.status();
  const cv::Mat change = ChangePerCell(rgb, *out);
  cv::Point hottest;
  double max_change = 0;
  cv::minMaxLoc(change, nullptr, &max_change, nullptr, &hottest);
  EXPECT_EQ(hottest, cv::Point(7, 3));
  EXPECT_GT(max_change, 0);
  EXPECT_EQ(cv::sum(change)[0], max_change);
  // JET at 1 is dark red (RGB 128, 0, 0): half of it over grey 128.
  EXPECT_EQ(out->at<cv::Vec3b>(13, 29), cv::Vec3b(128, 64, 64));
}

TEST(OverlayMagnitudeMapTest, RejectsAMapThatIsNotTenByTen) {
  EXPECT_EQ(
      OverlayMagnitudeMap(GreyImage(), std::vector<float>(99)).status(),
      absl::InvalidArgumentError("magnitude map must have 100 values, has 99"));
}

TEST(LetterboxToSquareTest, CentresOnBlackAtTheLongSide) {
  const cv::Mat wide(2, 6, CV_8UC3, cv::Scalar(9, 9, 9));

  const cv::Mat square = LetterboxToSquare(wide);

  ASSERT_EQ(square.size(), cv::Size(6, 6));
  EXPECT_EQ(square.at<cv::Vec3b>(1, 0), cv::Vec3b(0, 0, 0));
  EXPECT_EQ(square.at<cv::Vec3b>(2, 0), cv::Vec3b(9, 9, 9));
  EXPECT_EQ(square.at<cv::Vec3b>(3, 5), cv::Vec3b(9, 9, 9));
  EXPECT_EQ(square.at<cv::Vec3b>(4, 5), cv::Vec3b(0, 0, 0));
}

}  // namespace
}  // namespace gcvla::client
