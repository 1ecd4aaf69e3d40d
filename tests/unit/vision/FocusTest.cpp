// SPDX-License-Identifier: GPL-3.0-or-later
#include <gtest/gtest.h>

#include "core/vision/Focus.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace umanip::vision {
namespace {

using testing::SynthCanvas;

// Each measure decreases monotonically as the same scene is blurred more (defocus).
TEST(Focus, MeasuresDecreaseWithBlur) {
  SynthCanvas c(200, 200);
  c.sphere(60, 60, 15);
  c.sphere(140, 130, 20);
  c.probe(100, 100, 0.4, 10, 200, 6);
  for (FocusMeasure m : {FocusMeasure::Tenengrad, FocusMeasure::EnergyOfLaplacian,
                         FocusMeasure::NormalizedVariance}) {
    double prev = 1e300;
    for (double sigma : {0.5, 1.5, 3.0, 6.0}) {
      auto v = focusMeasure(c.finish(sigma, 0.0, 1), m, cv::Rect(20, 20, 160, 160));
      ASSERT_TRUE(v) << v.error().toString();
      EXPECT_LT(*v, prev) << static_cast<int>(m) << " sigma " << sigma;
      prev = *v;
    }
  }
}

TEST(Focus, FlatRegionIsZeroNotAnError) {
  const cv::Mat flat(50, 50, CV_8U, cv::Scalar(200));
  auto t = tenengrad(flat);
  ASSERT_TRUE(t);
  EXPECT_DOUBLE_EQ(*t, 0.0);
  auto nv = normalizedVariance(flat);
  ASSERT_TRUE(nv);
  EXPECT_DOUBLE_EQ(*nv, 0.0);
}

TEST(Focus, BadInputIsAnError) {
  EXPECT_FALSE(tenengrad(cv::Mat()));
  EXPECT_FALSE(tenengrad(cv::Mat(50, 50, CV_16U, cv::Scalar(100))));
  EXPECT_FALSE(normalizedVariance(cv::Mat(50, 50, CV_8U, cv::Scalar(0))));   // all black
  EXPECT_FALSE(energyOfLaplacian(cv::Mat(50, 50, CV_8U, cv::Scalar(255))));  // saturated
  const cv::Mat ok(50, 50, CV_8U, cv::Scalar(100));
  auto r = tenengrad(ok, cv::Rect(40, 40, 20, 20));
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code(), ErrorCode::OutOfRange);
  EXPECT_FALSE(tenengrad(ok, cv::Rect(10, 10, 2, 2)));
}

}  // namespace
}  // namespace umanip::vision
