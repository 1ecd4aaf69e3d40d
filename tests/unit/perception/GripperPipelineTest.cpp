// SPDX-License-Identifier: GPL-3.0-or-later
// GripperPipeline on synthetic top views: two flat-ended jaws drawn (SyntheticScene) running out of
// the image from an opening whose centre a known Jacobian places for the gripper stage's encoders.
// The pipeline is told neither where the gripper is nor which way its jaws point.
#include <cmath>
#include <vector>

#include <Eigen/Core>
#include <gtest/gtest.h>

#include "core/perception/GripperPipeline.h"
#include "tests/unit/perception/PerceptionRig.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace umanip {
namespace {

using testing::PerceptionRig;
using vision::testing::SynthCanvas;

constexpr double kOpeningPx = 60.0;
constexpr double kJawPx = 22.0;
// The opening detector's accuracy on these jaws, noise 2 gray (GripperTest: 0.1 px).
constexpr double kCentreTolPx = 0.1;

struct World {
  double angle_rad = 3.0;  ///< the jaws' direction, holder -> tips
  ImageJacobian J = (ImageJacobian(2, 3) << 0.6, -0.03, 0.0, 0.02, 0.6, 0.0).finished();
  Eigen::Vector2d c0{100.0, 60.0};
  Eigen::Vector2d centre(const std::vector<double>& p) const {
    return c0 + J * Eigen::Vector3d(p[0], p[1], p[2]);
  }
  cv::Mat frame(const Eigen::Vector2d& c, std::uint64_t seed, bool jaws = true) const {
    SynthCanvas canvas(480, 360);
    const double nu = -std::sin(angle_rad);
    const double nv = std::cos(angle_rad);
    if (jaws) {
      for (double side : {-1.0, 1.0}) {
        const double off = side * (0.5 * kOpeningPx + 0.5 * kJawPx);
        canvas.probe(c.x() + off * nu, c.y() + off * nv, angle_rad, kJawPx, 700.0, 0.0, 45.0);
      }
    }
    canvas.sphere(80.0, 300.0, 10.0);
    canvas.sphere(110.0, 300.0, 10.0);  // two spheres with a gap: not a gripper
    return canvas.finish(1.0, 2.0, seed);
  }
};

double dist(const PointPx& a, const Eigen::Vector2d& b) {
  return std::hypot(a.u_px - b.x(), a.v_px - b.y());
}

TEST(GripperPipeline, FindsItsDirectionAndTracksItWithTheEncoders) {
  for (double angle : {3.0, 0.4, -1.9}) {
    World w;
    w.angle_rad = angle;
    PerceptionRig rig;
    rig.jacobians[{"fine", "gripper"}] = w.J;
    GripperPipeline pipe(GripperPipelineConfig{});
    std::vector<double> p = {220.0, 200.0, 0.0};
    double t = 0.0;
    bool found_event = false;
    int frames = 0;
    for (; frames < 60; ++frames, t += rig.frame_period_s) {
      rig.stages.record("gripper", fromSeconds(t), p);
      auto out = rig.tick(pipe, "fine", w.frame(w.centre(p), 10 + frames), t);
      found_event = found_event || testing::hasEvent(out, "gripper_centre_found");
      if (out.features.count("gripper_centre") && out.features.at("gripper_centre").valid) {
        EXPECT_LE(dist(out.features.at("gripper_centre").position, w.centre(p)), kCentreTolPx);
        break;
      }
    }
    ASSERT_LT(frames, 60) << angle << ": never found";
    EXPECT_TRUE(found_event);
    ASSERT_TRUE(pipe.params());
    // The sense too (holder -> tips), from the image alone.
    EXPECT_NEAR(std::remainder(pipe.params()->axis_angle_rad - angle, 2 * M_PI), 0.0, 0.01);
    // The window follows the opening: roi_openings of it.
    EXPECT_EQ(pipe.roiHalfPx(), std::max(pipe.config().min_roi_half_px,
                                         static_cast<int>(std::lround(0.75 * kOpeningPx))))
        << angle;
    // Commanded motion: 150 um/s along x and y (3 px per frame); fused with the encoders.
    const std::vector<double> v = {150.0, -150.0, 0.0};
    rig.commanded_v_um_s["gripper"] = v;
    double worst = 0.0;
    for (int k = 0; k < 20; ++k) {
      t += rig.frame_period_s;
      for (int i = 0; i < 3; ++i) {
        p[static_cast<std::size_t>(i)] += v[static_cast<std::size_t>(i)] * rig.frame_period_s;
      }
      rig.stages.record("gripper", fromSeconds(t), p);
      auto out = rig.tick(pipe, "fine", w.frame(w.centre(p), 200 + k), t);
      const FeatureState& f = out.features.at("gripper_centre");
      ASSERT_TRUE(f.valid && f.detected) << angle << ": lost at frame " << k;
      worst = std::max(worst, dist(f.position, w.centre(p)));
      EXPECT_LE(dist(f.measured, w.centre(p)), kCentreTolPx) << k;
    }
    EXPECT_LE(worst, kCentreTolPx) << angle;
    EXPECT_EQ(pipe.rejected(), 0);
  }
}

// No jaws in view (two spheres with a gap instead): no feature, a reason, and the search gives up
// at its cheap first test, so retrying costs next to nothing.
TEST(GripperPipeline, NoGripperNoFeatureButAReason) {
  World w;
  PerceptionRig rig;
  GripperPipeline pipe(GripperPipelineConfig{});
  int reasons = 0;
  double t = 0.0;
  for (int k = 0; k < 10; ++k, t += rig.frame_period_s) {
    auto out = rig.tick(pipe, "fine", w.frame({240.0, 180.0}, 1, false), t);
    EXPECT_FALSE(out.features.count("gripper_centre"));
    for (const auto& [type, msg] : out.events) {
      if (type == "gripper_centre_not_found") {
        ++reasons;
        EXPECT_NE(msg.find("border"), std::string::npos) << msg;
      }
    }
  }
  EXPECT_EQ(reasons, 1);  // once, not at every retry
  EXPECT_FALSE(pipe.params());
}

TEST(GripperPipeline, BadConfigNamesTheField) {
  GripperPipelineConfig c;
  c.roi_openings = 0.2;
  auto g = GripperPipeline::create(c);
  ASSERT_FALSE(g);
  EXPECT_NE(g.error().message().find("roi_openings=0.2"), std::string::npos) << g.error().message();
  c = {};
  c.search.detector.max_opening_px = 3.0;
  g = GripperPipeline::create(c);
  ASSERT_FALSE(g);
  EXPECT_NE(g.error().message().find("max_opening_px=3"), std::string::npos) << g.error().message();
  c = {};
  c.fusion.gate_px = 0.0;
  ASSERT_FALSE(GripperPipeline::create(c));
}

}  // namespace
}  // namespace umanip
