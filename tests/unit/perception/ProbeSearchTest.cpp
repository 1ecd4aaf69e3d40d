// SPDX-License-Identifier: GPL-3.0-or-later
// vision::ProbeSearch on synthetic top views (SyntheticScene draws the probe, not core/vision):
// the probe and the direction it points in are found with nothing told, the scan is spread over
// steps, and an image without a probe (or with its tip out of view) is refused.
#include <cmath>
#include <numbers>

#include <gtest/gtest.h>

#include "core/vision/ProbeSearch.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace umanip::vision {
namespace {

using testing::SynthCanvas;

constexpr double kDeg = std::numbers::pi / 180.0;

Expected<ProbeFound> runSearch(const cv::Mat& img, ProbeSearchOptions o, int* steps = nullptr) {
  auto s = ProbeSearch::create(img, o);
  if (!s) {
    return s.error();
  }
  int n = 0;
  double last_fraction = -1.0;
  while (!s->step()) {
    ++n;
    EXPECT_GT(s->fractionDone(), last_fraction);  // progress every step
    last_fraction = s->fractionDone();
    if (n > 1000) {
      ADD_FAILURE() << "the search never ends";
      break;
    }
  }
  if (steps) {
    *steps = n + 1;
  }
  EXPECT_TRUE(s->done());
  EXPECT_DOUBLE_EQ(s->fractionDone(), 1.0);
  return s->result();
}

// Directions all round the turn, a flat-ended probe (its tip is exactly where it is drawn: the
// tapered wedge's half-level apex lies inside it, Probe.h), sub-pixel tips, spheres about, noise.
TEST(ProbeSearch, FindsTheProbeAndItsDirectionWithoutBeingTold) {
  const double angles_deg[] = {0.0, 37.0, 100.0, 171.0, -65.0, -140.0};
  for (const double deg : angles_deg) {
    const double ang = deg * kDeg;
    SynthCanvas c(480, 360);
    const double tu = 240.3;
    const double tv = 180.6;
    c.probe(tu, tv, ang, 16.0, 600.0, 0.0);
    c.sphere(tu + 60 * std::cos(ang + 0.8), tv + 60 * std::sin(ang + 0.8), 9.0);
    c.sphere(90.0, 300.0, 9.0);
    const cv::Mat img = c.finish(0.8, 2.0, 5 + static_cast<std::uint64_t>(deg + 200));
    ProbeSearchOptions o;
    o.detector.min_width_px = 8;
    o.detector.max_width_px = 30;
    int steps = 0;
    auto found = runSearch(img, o, &steps);
    ASSERT_TRUE(found) << deg << " deg: " << found.error().toString();
    // The direction towards the tip, not just the axis: a wrong sense is off by pi.
    EXPECT_NEAR(std::remainder(found->params.axis_angle_rad - ang, 2 * std::numbers::pi), 0.0, 0.01)
        << deg;
    // The synthetic tip detector's accuracy on a flat end (ProbeTest: rmse 0.2 px).
    EXPECT_NEAR(found->tip.u_px, tu, 0.4) << deg;
    EXPECT_NEAR(found->tip.v_px, tv, 0.4) << deg;
    EXPECT_NEAR(found->tip.width_px, 16.0, 0.3) << deg;
    // Spread over ticks: 36 directions, 9 per step, then the refinement in the last one.
    EXPECT_EQ(steps, 4) << deg;
    // The found parameters are what the tracker uses: they detect the same tip again.
    auto again = detectProbeTipTop(img, found->params);
    ASSERT_TRUE(again);
    EXPECT_NEAR(again->u_px, found->tip.u_px, 1e-9);
  }
}

TEST(ProbeSearch, RefusesAnImageWithoutAProbe) {
  SynthCanvas c(480, 360);
  c.sphere(100.0, 100.0, 12.0);
  c.sphere(300.0, 200.0, 12.0);
  c.dust(200.0, 300.0, 6.0, 3.0, 30.0);
  auto found = runSearch(c.finish(0.8, 2.0, 3), {});
  ASSERT_FALSE(found);
  EXPECT_EQ(found.error().code(), ErrorCode::NotSupported);
  EXPECT_NE(found.error().message().find("no probe"), std::string::npos) << found.error().message();
}

// Two long parallel edges but no end with the probe behind it: the probe crosses the whole view
// (its tip is outside), so there is no tip to track.
TEST(ProbeSearch, RefusesAProbeWhoseTipIsOutOfView) {
  SynthCanvas c(480, 360);
  c.probe(700.0, 180.0, 0.0, 16.0, 1400.0, 0.0);
  auto found = runSearch(c.finish(0.8, 2.0, 4), {});
  ASSERT_FALSE(found);
  EXPECT_EQ(found.error().code(), ErrorCode::NotSupported);
}

TEST(ProbeSearch, BadInputIsAnError) {
  EXPECT_EQ(ProbeSearch::create(cv::Mat(), {}).error().code(), ErrorCode::InvalidArgument);
  const cv::Mat img(100, 100, CV_8UC1, cv::Scalar(200));
  ProbeSearchOptions o;
  o.directions = 2;
  EXPECT_EQ(ProbeSearch::create(img, o).error().code(), ErrorCode::InvalidArgument);
  o = {};
  o.directions_per_step = 0;
  EXPECT_EQ(ProbeSearch::create(img, o).error().code(), ErrorCode::InvalidArgument);
  o = {};
  o.scale = 9;
  EXPECT_EQ(ProbeSearch::create(img, o).error().code(), ErrorCode::InvalidArgument);
}

}  // namespace
}  // namespace umanip::vision
