// SPDX-License-Identifier: GPL-3.0-or-later
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>

#include <gtest/gtest.h>

#include "core/vision/Probe.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace umanip::vision {
namespace {

using testing::SynthCanvas;

// Flat-ended strip (a tipless cantilever) at several angles and sub-pixel tips; noise 2 gray.
TEST(ProbeTipTop, SubPixelTipOfFlatEndedProbe) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> frac(0.0, 1.0);
  double se = 0.0;
  double emax = 0.0;
  int n = 0;
  for (double deg : {0.0, 20.0, -35.0, 60.0, 160.0}) {
    const double ang = deg * std::numbers::pi / 180.0;
    SynthCanvas c(320, 240);
    const double tu = 160.0 + frac(rng);
    const double tv = 120.0 + frac(rng);
    c.probe(tu, tv, ang, 16.0, 400.0, 0.0);
    c.sphere(tu + 40 * std::cos(ang) + 3, tv + 40 * std::sin(ang) - 25, 8.0);  // clutter nearby
    const cv::Mat img = c.finish(0.8, 2.0, 7 + static_cast<std::uint64_t>(n));
    ProbeTopParams p;
    p.axis_angle_rad = ang + 0.02;  // the home-position slope is known only approximately
    p.min_width_px = 10;
    p.max_width_px = 24;
    auto tip = detectProbeTipTop(img, p);
    ASSERT_TRUE(tip) << deg << ": " << tip.error().toString();
    const double e = std::hypot(tip->u_px - tu, tip->v_px - tv);
    se += e * e;
    emax = std::max(emax, e);
    ++n;
    EXPECT_NEAR(tip->width_px, 16.0, 0.3) << deg;
    EXPECT_NEAR(tip->axis_angle_rad, ang, 0.01) << deg;
  }
  const double rmse = std::sqrt(se / n);
  std::printf("probe tip (flat end): rmse %.3f px, max %.3f px\n", rmse, emax);
  EXPECT_LE(rmse, 0.2);
}

TEST(ProbeTipTop, TaperedTipInRoi) {
  SynthCanvas c(320, 240);
  c.probe(200.4, 100.7, 0.3, 14.0, 400.0, 10.0);
  const cv::Mat img = c.finish(0.8, 2.0, 3);
  ProbeTopParams p;
  p.axis_angle_rad = 0.3;
  p.min_width_px = 8;
  p.max_width_px = 20;
  auto tip = detectProbeTipTop(img, p, cv::Rect(140, 50, 100, 100));
  ASSERT_TRUE(tip) << tip.error().toString();
  // Known limitation: the half-level crossing on a blurred wedge's apex lies inside it (here
  // ~1.5 px for a 35 deg half-angle and 0.8 px blur); a flat end has no such bias.
  EXPECT_NEAR(tip->u_px, 200.4, 2.0);
  EXPECT_NEAR(tip->v_px, 100.7, 2.0);
}

TEST(ProbeTipTop, NoProbeIsAnError) {
  SynthCanvas c(200, 200);
  c.sphere(100, 100, 10);
  auto tip = detectProbeTipTop(c.finish(0.8, 2.0, 1), ProbeTopParams{});
  ASSERT_FALSE(tip);
  EXPECT_EQ(tip.error().code(), ErrorCode::NotSupported);
}

TEST(ProbeSideTemplate, SubPixelMatchOfShiftedProbe) {
  // Home image: the probe pointing down-right; then the same probe moved by sub-pixel offsets.
  const double hu = 150.0;
  const double hv = 90.0;
  SynthCanvas home(400, 300);
  home.probe(hu, hv, 0.6, 12.0, 300.0, 8.0);
  const cv::Mat home_img = home.finish(0.8, 2.0, 1);
  auto tmpl = makeProbeTemplate(home_img, cv::Rect(100, 50, 60, 50), hu, hv);
  ASSERT_TRUE(tmpl) << tmpl.error().toString();
  double se = 0.0;
  int n = 0;
  for (auto [du, dv] : {std::pair{12.3, 7.6}, std::pair{-20.45, 31.2}, std::pair{55.8, -10.1}}) {
    SynthCanvas c(400, 300);
    c.probe(hu + du, hv + dv, 0.6, 12.0, 300.0, 8.0);
    const cv::Mat img = c.finish(0.8, 2.0, 2 + static_cast<std::uint64_t>(n));
    auto m = matchProbeTemplate(img, *tmpl);
    ASSERT_TRUE(m) << m.error().toString();
    EXPECT_GT(m->score, 0.9);
    se += std::pow(m->tip_u_px - (hu + du), 2) + std::pow(m->tip_v_px - (hv + dv), 2);
    ++n;
  }
  const double rmse = std::sqrt(se / n);
  std::printf("side template: rmse %.3f px\n", rmse);
  EXPECT_LE(rmse, 0.25);
}

TEST(ProbeSideTemplate, BadInputs) {
  SynthCanvas home(100, 80);
  home.probe(50, 40, 0.0, 10.0, 100.0, 0.0);
  const cv::Mat img = home.finish(0.8, 1.0, 1);
  auto tmpl = makeProbeTemplate(img, cv::Rect(20, 20, 40, 40), 50, 40);
  ASSERT_TRUE(tmpl);
  // Template larger than the search region.
  auto m = matchProbeTemplate(img, *tmpl, cv::Rect(0, 0, 30, 30));
  ASSERT_FALSE(m);
  EXPECT_EQ(m.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(m.error().message().find("larger"), std::string::npos);
  // Search region outside the frame.
  m = matchProbeTemplate(img, *tmpl, cv::Rect(80, 60, 50, 50));
  ASSERT_FALSE(m);
  EXPECT_EQ(m.error().code(), ErrorCode::OutOfRange);
  // Patch outside, flat patch.
  EXPECT_FALSE(makeProbeTemplate(img, cv::Rect(90, 0, 20, 20), 0, 0));
  EXPECT_FALSE(
      makeProbeTemplate(cv::Mat(80, 100, CV_8U, cv::Scalar(200)), cv::Rect(0, 0, 20, 20), 5, 5));
  // The probe is not there: a low score is "not found", not a fake match.
  SynthCanvas empty(100, 80);
  empty.sphere(50, 40, 10);
  m = matchProbeTemplate(empty.finish(0.8, 1.0, 2), *tmpl);
  ASSERT_FALSE(m);
  EXPECT_EQ(m.error().code(), ErrorCode::NotSupported);
}

}  // namespace
}  // namespace umanip::vision
