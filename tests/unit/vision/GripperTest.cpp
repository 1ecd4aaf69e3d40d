// SPDX-License-Identifier: GPL-3.0-or-later
// Gripper-opening centre (Gripper.h) on synthetic top views: two flat-ended dark jaws drawn by
// SyntheticScene (not by core/vision), blur and noise, a sphere in the opening; and bad input.
#include <cmath>

#include <gtest/gtest.h>

#include "core/vision/Gripper.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace umanip::vision {
namespace {

using testing::SynthCanvas;

struct Jaws {
  double centre_u = 0.0, centre_v = 0.0, angle = 0.0, opening = 0.0, width = 0.0;
};

/// Two jaws whose inner tip corners lie at centre +- opening/2 along the normal of `angle`.
cv::Mat drawJaws(const Jaws& j, bool sphere_in_gap, double noise, std::uint64_t seed) {
  SynthCanvas c(480, 360);
  const double nu = -std::sin(j.angle);
  const double nv = std::cos(j.angle);
  for (double side : {-1.0, 1.0}) {
    const double off = side * (0.5 * j.opening + 0.5 * j.width);
    c.probe(j.centre_u + off * nu, j.centre_v + off * nv, j.angle, j.width, 600.0, 0.0, 45.0);
  }
  if (sphere_in_gap) {
    // Behind the tips, in the opening, not touching the jaws.
    c.sphere(j.centre_u - 30.0 * std::cos(j.angle), j.centre_v - 30.0 * std::sin(j.angle), 12.0);
  }
  return c.finish(1.0, noise, seed);
}

TEST(Gripper, CentreBetweenTheJawTipsToATenthOfAPixel) {
  for (double angle : {3.0, 3.3, 0.2, 1.7}) {
    const Jaws j{240.37, 180.62, angle, 60.0, 22.0};
    const cv::Mat img = drawJaws(j, true, 2.0, 11);
    GripperTopParams p;
    p.axis_angle_rad = angle;
    auto g = detectGripperCentreTop(img, p);
    ASSERT_TRUE(g) << g.error().toString();
    EXPECT_NEAR(g->u_px, j.centre_u, 0.1) << "angle " << angle;
    EXPECT_NEAR(g->v_px, j.centre_v, 0.1) << "angle " << angle;
    EXPECT_NEAR(g->opening_px, j.opening, 0.3);
    EXPECT_NEAR(std::hypot(g->tip1_u_px - g->tip2_u_px, g->tip1_v_px - g->tip2_v_px), j.opening,
                0.3);
  }
}

TEST(Gripper, WorksInATrackingRoi) {
  const Jaws j{240.37, 180.62, 3.0, 60.0, 22.0};
  const cv::Mat img = drawJaws(j, false, 2.0, 12);
  GripperTopParams p;
  p.axis_angle_rad = j.angle;
  auto g = detectGripperCentreTop(img, p, cv::Rect(150, 90, 180, 180));
  ASSERT_TRUE(g) << g.error().toString();
  EXPECT_NEAR(g->u_px, j.centre_u, 0.1);
  EXPECT_NEAR(g->v_px, j.centre_v, 0.1);
}

TEST(Gripper, BadInputIsAnErrorNotADetection) {
  GripperTopParams p;
  EXPECT_FALSE(detectGripperCentreTop(cv::Mat(), p));
  EXPECT_FALSE(detectGripperCentreTop(cv::Mat(100, 100, CV_8UC1, cv::Scalar(0)), p));
  EXPECT_FALSE(detectGripperCentreTop(cv::Mat(100, 100, CV_8UC1, cv::Scalar(255)), p));
  EXPECT_FALSE(detectGripperCentreTop(cv::Mat(100, 100, CV_16UC1, cv::Scalar(200)), p));
  SynthCanvas blank(200, 150);
  const cv::Mat empty_scene = blank.finish(1.0, 2.0, 3);
  EXPECT_FALSE(detectGripperCentreTop(empty_scene, p));  // no jaws: not found
  EXPECT_FALSE(detectGripperCentreTop(empty_scene, p, cv::Rect(150, 100, 100, 100)));  // outside
  GripperTopParams bad = p;
  bad.max_opening_px = 1.0;
  EXPECT_FALSE(detectGripperCentreTop(empty_scene, bad));
}

}  // namespace
}  // namespace umanip::vision
