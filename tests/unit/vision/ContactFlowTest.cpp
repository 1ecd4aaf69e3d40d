// SPDX-License-Identifier: GPL-3.0-or-later
// ContactFlow on synthetic frames whose content moves by known sub-pixel amounts: a textured body
// (the embryo's yolk) and a tapered indenter pressing into it from the left.
#include <cmath>
#include <random>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>

#include "core/vision/ContactFlow.h"

namespace umanip::vision {
namespace {

constexpr double kR = 150;  // body radius, px
const cv::Point2d kCentre(240, 160);

double smoothstep(double d, double w) {
  return 1.0 / (1.0 + std::exp(-d / w));
}

/// The body shifted by `body` px, the indenter's tip at `tip` (it points along +x).
cv::Mat render(cv::Point2d body, cv::Point2d tip, int type = CV_8UC1, double noise = 0.0,
               unsigned seed = 1) {
  cv::Mat img(320, 480, CV_64F);
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int y = 0; y < img.rows; ++y) {
    for (int x = 0; x < img.cols; ++x) {
      const double bx = x - kCentre.x - body.x, by = y - kCentre.y - body.y;
      const double r = std::hypot(bx, by);
      const double ex = bx / kR, ey = by / kR;
      const double mott =
          0.25 * std::sin(23.0 * ex + 7.0 * ey + 1.3) * std::sin(5.0 * ex - 19.0 * ey) +
          0.2 * std::sin(41.0 * ex - 29.0 * ey + 0.4);
      double t = 1.0 - smoothstep(0.68 * kR - r, 1.5) * (0.45 + mott);
      // Indenter: a wedge of half-angle 12 degrees behind the tip, rounded over 2 px.
      const double dx = x - tip.x, dy = y - tip.y;
      const double across = std::abs(dy) * std::cos(0.21) + dx * std::sin(0.21);
      const double in = smoothstep(-across, 1.0) * smoothstep(-dx, 1.0);
      t *= 1.0 - 0.7 * in;
      img.at<double>(y, x) = 200.0 * t + noise * n(rng);
    }
  }
  cv::Mat out;
  img.convertTo(out, type, type == CV_16UC1 ? 16.0 : 1.0);
  return out;
}

TEST(ContactFlow, DeformationIsTheIndentersMotionLessTheBodys) {
  const cv::Point2d tip0(kCentre.x - 0.68 * kR - 30, kCentre.y);
  ContactFlow flow;
  {
    Status st = flow.start(render({0, 0}, tip0), tip0, kCentre, {1, 0});
    ASSERT_TRUE(st.ok()) << st.message();
  }
  // The indenter goes in by up to 12 px while the body gives way by up to 3 px along the push.
  for (int k = 1; k <= 24; ++k) {
    const double c = 0.5 * k, b = 0.125 * k;
    auto s = flow.track(render({b, 0.0}, tip0 + cv::Point2d(c, 0.0)));
    ASSERT_TRUE(s) << s.error().message();
    EXPECT_NEAR(s->contact_px.x, c, 0.05) << k;
    EXPECT_NEAR(s->body_px.x, b, 0.05) << k;
    EXPECT_NEAR(s->deformation_px, c - b, 0.07) << k;
    EXPECT_NEAR(s->body_px.y, 0.0, 0.05) << k;
  }
}

TEST(ContactFlow, HoldsUnderSensorNoiseAndMono16) {
  // 2 DN of noise on 200 DN: the median of the sets keeps the error within 0.1 px.
  const cv::Point2d tip0(kCentre.x - 0.68 * kR - 30, kCentre.y);
  ContactFlow flow;
  ASSERT_TRUE(flow.start(render({0, 0}, tip0, CV_16UC1, 2.0, 1), tip0, kCentre, {1, 0}).ok());
  for (int k = 1; k <= 10; ++k) {
    const double c = 1.1 * k, b = 0.3 * k;
    auto s = flow.track(render({b, 0.0}, tip0 + cv::Point2d(c, 0.0), CV_16UC1, 2.0, 1 + k));
    ASSERT_TRUE(s) << s.error().message();
    EXPECT_NEAR(s->deformation_px, c - b, 0.1) << k;
  }
}

TEST(ContactFlow, RefusesWhatItCannotTrack) {
  const cv::Point2d tip0(kCentre.x - 0.68 * kR - 30, kCentre.y);
  ContactFlow flow;
  EXPECT_EQ(flow.track(render({0, 0}, tip0)).error().code(), ErrorCode::InvalidState);
  EXPECT_EQ(flow.start(render({0, 0}, tip0), {-5, 10}, kCentre, {1, 0}).code(),
            ErrorCode::OutOfRange);
  EXPECT_EQ(flow.start(render({0, 0}, tip0), tip0, kCentre, {0, 0}).code(),
            ErrorCode::InvalidArgument);
  // A blank frame has no corners: named, not a zero deformation.
  cv::Mat blank(320, 480, CV_8UC1, cv::Scalar(120));
  Status s = flow.start(blank, tip0, kCentre, {1, 0});
  EXPECT_EQ(s.code(), ErrorCode::InvalidState);
  EXPECT_NE(s.message().find("too few corners"), std::string::npos) << s.message();
  // Lost: the frame after start shows something else entirely.
  {
    Status st = flow.start(render({0, 0}, tip0), tip0, kCentre, {1, 0});
    ASSERT_TRUE(st.ok()) << st.message();
  }
  EXPECT_FALSE(flow.track(blank));
}

}  // namespace
}  // namespace umanip::vision
