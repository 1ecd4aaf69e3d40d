// SPDX-License-Identifier: GPL-3.0-or-later
// SphereMap on synthetic top views: spheres on a sample stage that moves under a commanded
// velocity, drawn (SyntheticScene) where a known Jacobian puts them. The map must keep every
// sphere's identity across the frames, take its expected radius from the diameter and the
// Jacobian (or from the config without one), and stay cheap (full-frame scans only when needed).
#include <cmath>
#include <map>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>

#include "core/perception/SphereMap.h"
#include "tests/unit/perception/PerceptionRig.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace umanip {
namespace {

using testing::PerceptionRig;
using vision::testing::SynthCanvas;

// A camera seeing the sample at 0.5 px/um, turned by 3 degrees: spheres of 40 um are 10 px in
// radius. The sample stage's third axis (a rotation) does not move the image linearly: zero column.
const double kScale = 0.5;
const double kTurn = 3.0 * M_PI / 180.0;
ImageJacobian sampleJacobian() {
  ImageJacobian j(2, 3);
  j << kScale * std::cos(kTurn), -kScale * std::sin(kTurn), 0.0, kScale * std::sin(kTurn),
      kScale * std::cos(kTurn), 0.0;
  return j;
}
constexpr double kDiameterUm = 40.0;

struct Scene {
  ImageJacobian J = sampleJacobian();
  Eigen::Vector2d origin{60.0, 50.0};
  std::vector<Eigen::Vector2d> spheres_um;  ///< on the sample, in its frame
  Scene() {
    // A 4 x 3 grid, 110-150 um apart (55-75 px: isolated), irregular offsets.
    for (int i = 0; i < 4; ++i) {
      for (int k = 0; k < 3; ++k) {
        spheres_um.emplace_back(90.0 + 140.0 * i + 17.0 * k, 80.0 + 150.0 * k + 9.0 * i);
      }
    }
  }
  Eigen::Vector2d image(const Eigen::Vector2d& s_um, const std::vector<double>& stage_um) const {
    return origin + J.leftCols<2>() * (s_um + Eigen::Vector2d(stage_um[0], stage_um[1]));
  }
  cv::Mat frame(const std::vector<double>& stage_um, std::uint64_t seed) const {
    SynthCanvas c(480, 360);
    for (const auto& s : spheres_um) {
      const Eigen::Vector2d q = image(s, stage_um);
      c.sphere(q.x(), q.y(), 0.5 * kDiameterUm * kScale);
    }
    c.dust(420.0, 330.0, 4.0, 3.0, 20.0);  // a speck of sphere size: not a sphere
    return c.finish(0.8, 2.0, seed);
  }
};

SphereMapConfig config() {
  SphereMapConfig c;
  c.diameter_um = kDiameterUm;
  return c;
}

TEST(SphereMap, ExpectedRadiusFromTheDiameterAndTheJacobian) {
  PerceptionRig rig;
  Scene scene;
  SphereMapConfig cfg = config();
  cfg.radius_px = 7.0;
  SphereMap map(cfg);
  const std::vector<double> stage = {0.0, 0.0, 0.0};
  // No Jacobian yet: the config's radius in px.
  rig.tick(map, "fine", scene.frame(stage, 1), 0.0);
  EXPECT_DOUBLE_EQ(map.expectedRadiusPx(), 7.0);
  // With the Jacobian: diameter / 2 * sqrt |det| of its x-y block (0.5 px/um: 10 px).
  rig.jacobians[{"fine", "sample"}] = scene.J;
  rig.tick(map, "fine", scene.frame(stage, 2), 1.0 / 30);
  EXPECT_NEAR(map.expectedRadiusPx(), 0.5 * kDiameterUm * kScale, 1e-9);
  // Neither: the detector's accepted range (0).
  SphereMapConfig none = config();
  none.diameter_um = 0.0;
  SphereMap open(none);
  EXPECT_DOUBLE_EQ(open.expectedRadiusPx(), 0.0);
}

// The sample stage moves at 60 um/s (1 px per frame) for 2 s, then back faster: every sphere keeps
// its id, at its true place, and the full frame is scanned only at the start and every
// rescan_frames.
TEST(SphereMap, KeepsIdentitiesWhileTheSampleStageMoves) {
  PerceptionRig rig;
  Scene scene;
  rig.jacobians[{"fine", "sample"}] = scene.J;
  SphereMap map(config());
  std::vector<double> stage = {0.0, 0.0, 0.0};
  std::map<int, std::size_t> truth_of;  // map id -> scene sphere
  double t = 0.0;
  int frames = 0;
  double worst = 0.0;
  auto step = [&](const std::vector<double>& v) {
    rig.commanded_v_um_s["sample"] = v;
    for (int i = 0; i < 2; ++i) {
      stage[static_cast<std::size_t>(i)] += v[static_cast<std::size_t>(i)] * rig.frame_period_s;
    }
    rig.stages.record("sample", fromSeconds(t), stage);
    auto out =
        rig.tick(map, "fine", scene.frame(stage, 40 + static_cast<std::uint64_t>(frames)), t);
    t += rig.frame_period_s;
    ++frames;
    const SphereMapView view = map.map();
    int live = 0;
    for (const MappedSphere& s : view.spheres) {
      if (s.state == vision::TrackState::Lost) {
        continue;
      }
      ++live;
      // The nearest true sphere.
      std::size_t best = 0;
      double bd = 1e9;
      for (std::size_t i = 0; i < scene.spheres_um.size(); ++i) {
        const double d =
            (scene.image(scene.spheres_um[i], stage) - Eigen::Vector2d(s.u_px, s.v_px)).norm();
        if (d < bd) {
          bd = d;
          best = i;
        }
      }
      worst = std::max(worst, bd);
      auto [it, fresh] = truth_of.emplace(s.id, best);
      EXPECT_EQ(it->second, best) << "sphere " << s.id << " changed identity at frame " << frames;
      // Published as a feature with the same id and position.
      const std::string name = "sphere/" + std::to_string(s.id);
      ASSERT_TRUE(out.features.count(name)) << name;
      EXPECT_DOUBLE_EQ(out.features.at(name).position.u_px, s.u_px);
      EXPECT_TRUE(out.features.at(name).valid);
    }
    EXPECT_EQ(live, static_cast<int>(scene.spheres_um.size())) << "frame " << frames;
  };
  for (int k = 0; k < 60; ++k) {
    step({60.0, 30.0, 0.0});
  }
  for (int k = 0; k < 30; ++k) {
    step({-150.0, -50.0, 0.0});
  }
  // One identity per sphere, none for the speck.
  EXPECT_EQ(truth_of.size(), scene.spheres_um.size());
  // Filtered centres: the synthetic detector's accuracy (SpheresTest) plus the filter's lag.
  EXPECT_LE(worst, 0.5);
  // Cheap: the first frame, then one periodic rescan per rescan_frames.
  EXPECT_LE(map.fullFrameScans(), 1 + frames / map.config().rescan_frames);
}

// Nothing in view: the full frame is searched every rescan_s, not at every frame.
TEST(SphereMap, AnEmptyViewIsSearchedOnlyEveryRescanInterval) {
  PerceptionRig rig;
  SphereMap map(config());
  const cv::Mat empty = SynthCanvas(480, 360).finish(0.8, 2.0, 3);
  double t = 0.0;
  for (int k = 0; k < 60; ++k, t += rig.frame_period_s) {
    auto out = rig.tick(map, "fine", empty, t);
    EXPECT_TRUE(out.features.empty());
  }
  // 2 s at 30 Hz with rescan_s = 1: two or three scans, not 60.
  EXPECT_GE(map.fullFrameScans(), 2);
  EXPECT_LE(map.fullFrameScans(), 3);
}

TEST(SphereMap, BadConfigNamesTheField) {
  SphereMapConfig c = config();
  c.diameter_um = -1.0;
  auto m = SphereMap::create(c);
  ASSERT_FALSE(m);
  EXPECT_NE(m.error().message().find("diameter_um=-1"), std::string::npos) << m.error().message();
  c = config();
  c.rescan_s = std::nan("");
  ASSERT_FALSE(SphereMap::create(c));
  c = config();
  c.camera.clear();
  ASSERT_FALSE(SphereMap::create(c));
}

}  // namespace
}  // namespace umanip
