// SPDX-License-Identifier: GPL-3.0-or-later
#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>

#include "core/vision/Spheres.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace umanip::vision {
namespace {

using testing::SynthCanvas;
using testing::SynthSphere;

struct Score {
  double center_rmse = 0.0;
  double center_max = 0.0;
  double radius_rmse = 0.0;
  int matched = 0;
  int truth = 0;
  int detected = 0;
};

Score score(const std::vector<SynthSphere>& truth, const SphereDetections& det) {
  Score s;
  s.truth = static_cast<int>(truth.size());
  s.detected = static_cast<int>(det.spheres.size());
  double se = 0.0;
  double re = 0.0;
  for (const auto& t : truth) {
    const Sphere* best = nullptr;
    double bd = 1e9;
    for (const auto& d : det.spheres) {
      const double e = std::hypot(d.u_px - t.u_px, d.v_px - t.v_px);
      if (e < bd) {
        bd = e;
        best = &d;
      }
    }
    if (best && bd < 0.5 * t.radius_px) {
      ++s.matched;
      se += bd * bd;
      re += (best->radius_px - t.radius_px) * (best->radius_px - t.radius_px);
      s.center_max = std::max(s.center_max, bd);
    }
  }
  if (s.matched > 0) {
    s.center_rmse = std::sqrt(se / s.matched);
    s.radius_rmse = std::sqrt(re / s.matched);
  }
  return s;
}

// Noise sigma 2 gray levels, optical blur sigma 0.8 px: the edge-fit centre error scales like
// sigma_noise / (edge slope * sqrt(edge points)); 0.1 px is the goal and holds with margin.
class SphereAccuracy : public ::testing::TestWithParam<double> {};

TEST_P(SphereAccuracy, SubPixelCentreAndRadiusInClutter) {
  const double r = GetParam();
  SynthCanvas c(1024, 768);
  const auto truth = testing::clutteredScene(c, 20, r, 17 + static_cast<std::uint64_t>(r));
  const cv::Mat img = c.finish(0.8, 2.0, 5);
  SphereDetectorParams p;
  p.expected_radius_px = r;
  auto det = detectSpheres(img, p);
  ASSERT_TRUE(det) << det.error().toString();
  const Score s = score(truth, *det);
  std::printf(
      "r=%.1f: truth %d detected %d matched %d centre rmse %.3f max %.3f radius rmse %.3f "
      "(rejected small %d large %d shape %d border %d) bg %.1f\n",
      r, s.truth, s.detected, s.matched, s.center_rmse, s.center_max, s.radius_rmse,
      det->rejected_small, det->rejected_large, det->rejected_shape, det->rejected_border,
      det->background_level);
  EXPECT_EQ(s.matched, s.truth);   // recall 1
  EXPECT_EQ(s.detected, s.truth);  // precision 1: no pair, no dust
  EXPECT_LE(s.center_rmse, 0.1);
  EXPECT_LE(s.center_max, 0.3);
  EXPECT_LE(s.radius_rmse, 0.25);
  EXPECT_NEAR(det->background_level, 235.0, 1.0);
}

INSTANTIATE_TEST_SUITE_P(Radii, SphereAccuracy, ::testing::Values(3.0, 5.0, 10.0, 20.0, 36.0));

TEST(SphereDetection, RoiOnlySeesItsOwnSphere) {
  SynthCanvas c(200, 100);
  c.sphere(50.3, 50.7, 10.0);
  c.sphere(150.6, 49.2, 10.0);
  const cv::Mat img = c.finish(0.8, 1.0, 3);
  SphereDetectorParams p;
  p.expected_radius_px = 10.0;
  auto det = detectSpheres(img, p, cv::Rect(120, 20, 60, 60));
  ASSERT_TRUE(det) << det.error().toString();
  ASSERT_EQ(det->spheres.size(), 1U);
  EXPECT_NEAR(det->spheres[0].u_px, 150.6, 0.1);
  EXPECT_NEAR(det->spheres[0].v_px, 49.2, 0.1);
}

// The detector keeps per-thread scratch buffers between calls: full frames and ROIs of other
// sizes in any order must give the same answers as a first call. The spheres near the frame's
// edges are sampled by rays that leave the image (the checked sampling path).
TEST(SphereDetection, RepeatedCallsAndRoisGiveTheSameResult) {
  SynthCanvas c(640, 480);
  c.sphere(200.3, 200.7, 10.0);
  c.sphere(400.6, 249.2, 10.0);
  c.sphere(12.4, 240.1, 10.0);   // its rays reach past the left edge
  c.sphere(320.2, 465.0, 10.0);  // its rays reach past the bottom edge
  const cv::Mat img = c.finish(0.8, 2.0, 11);
  SphereDetectorParams p;
  p.expected_radius_px = 10.0;
  auto first = detectSpheres(img, p);
  ASSERT_TRUE(first) << first.error().toString();
  ASSERT_EQ(first->spheres.size(), 4U);
  auto roi = detectSpheres(img, p, cv::Rect(370, 220, 60, 60));
  ASSERT_TRUE(roi) << roi.error().toString();
  ASSERT_EQ(roi->spheres.size(), 1U);
  EXPECT_NEAR(roi->spheres[0].u_px, 400.6, 0.1);
  EXPECT_NEAR(roi->spheres[0].v_px, 249.2, 0.1);
  cv::Mat larger(800, 1000, CV_8UC1, cv::Scalar(235));  // the buffers grow
  img.copyTo(larger(cv::Rect(0, 0, img.cols, img.rows)));
  auto big = detectSpheres(larger, p);
  ASSERT_TRUE(big) << big.error().toString();
  ASSERT_EQ(big->spheres.size(), first->spheres.size());
  for (std::size_t i = 0; i < first->spheres.size(); ++i) {
    EXPECT_NEAR(big->spheres[i].u_px, first->spheres[i].u_px, 0.05);
    EXPECT_NEAR(big->spheres[i].v_px, first->spheres[i].v_px, 0.05);
  }
  auto again = detectSpheres(img, p);
  ASSERT_TRUE(again) << again.error().toString();
  ASSERT_EQ(again->spheres.size(), first->spheres.size());
  for (std::size_t i = 0; i < first->spheres.size(); ++i) {
    EXPECT_EQ(again->spheres[i].u_px, first->spheres[i].u_px);
    EXPECT_EQ(again->spheres[i].v_px, first->spheres[i].v_px);
    EXPECT_EQ(again->spheres[i].radius_px, first->spheres[i].radius_px);
  }
  EXPECT_EQ(again->background_level, first->background_level);
}

TEST(SphereDetection, WithoutExpectedRadiusUsesRange) {
  SynthCanvas c(200, 100);
  c.sphere(50.3, 50.7, 8.0);
  c.sphere(150.6, 49.2, 20.0);
  const cv::Mat img = c.finish(0.8, 1.0, 3);
  SphereDetectorParams p;
  p.min_radius_px = 5.0;
  p.max_radius_px = 12.0;
  auto det = detectSpheres(img, p);
  ASSERT_TRUE(det) << det.error().toString();
  ASSERT_EQ(det->spheres.size(), 1U);
  EXPECT_NEAR(det->spheres[0].radius_px, 8.0, 0.3);
}

TEST(SphereDetection, EmptySceneIsNotAnError) {
  SynthCanvas c(100, 100);
  c.dust(50, 50, 2, 1, 0);  // something to give contrast
  auto det = detectSpheres(c.finish(0.8, 2.0, 1), SphereDetectorParams{});
  ASSERT_TRUE(det) << det.error().toString();
  EXPECT_TRUE(det->spheres.empty());
}

TEST(SphereDetection, BackgroundLevelFromHistogram) {
  SynthCanvas c(300, 200, 200.0);
  c.sphere(100, 100, 30);
  auto bg = backgroundLevel(c.finish(0.8, 2.0, 1));
  ASSERT_TRUE(bg);
  EXPECT_NEAR(*bg, 200.0, 0.5);
}

}  // namespace
}  // namespace umanip::vision
