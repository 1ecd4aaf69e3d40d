// SPDX-License-Identifier: GPL-3.0-or-later
// The session's composed perception on the simulated workstation (issue 10 item 3): Session::build
// plugs the probe tip, the sphere map, the gripper and the side tip into the engine; their features
// reach the snapshots, agree with the simulator's truth, and a lockstep run stays deterministic.
#include <cmath>
#include <cstdio>
#include <map>
#include <string>

#include <gtest/gtest.h>

#include "app/DefaultConfig.h"
#include "app/experiments/SimBench.h"
#include "core/perception/CompositePerception.h"
#include "core/perception/GripperPipeline.h"
#include "core/perception/SphereMap.h"
#include "tests/sim/vision/ToolTruth.h"

namespace umanip {
namespace {

/// The default simulated workstation at zoom 3, the gripper's opening brought into the fine view
/// (at 70 % across, 60 % down: clear of the probe), the probe tip found by its search.
std::unique_ptr<SimBench> bench(std::uint64_t seed) {
  SimBenchOptions o;
  o.scene = [](sim::SimWorld& w) -> Status {
    const sim::CameraTruth ct = w.cameraTruth("fine");
    auto at = w.worldAtPixel("fine", 0.7 * ct.width, 0.6 * ct.height, w.gripperCentreUm().z());
    if (!at) {
      return makeError(ErrorCode::Internal, "no world point there");
    }
    std::vector<double> g = w.stageTruthUm("gripper");
    g[0] += at->x() - w.gripperCentreUm().x();
    g[1] += at->y() - w.gripperCentreUm().y();
    return w.placeStageUm("gripper", g);
  };
  auto b = openSimBench(nlohmann::json::parse(kDefaultWorkstationConfigJson), seed, o);
  EXPECT_TRUE(b) << b.status().toString();
  return b ? std::make_unique<SimBench>(std::move(*b)) : nullptr;
}

TEST(SessionPerception, ThePipelinesAreComposedAndTheirFeaturesMatchTheTruth) {
  auto b = bench(5);
  ASSERT_TRUE(b);
  Session& s = *b->session;
  ASSERT_NE(s.perception(), nullptr);
  ASSERT_NE(s.sphereMap(), nullptr);
  ASSERT_NE(s.gripper(), nullptr);
  ASSERT_NE(s.sideTip(), nullptr);
  std::vector<std::string> parts;
  for (const auto& t : s.perception()->timing()) {
    parts.push_back(t.name);
  }
  EXPECT_EQ(parts, (std::vector<std::string>{"probe_tip", "spheres", "gripper", "side_tip"}));
  ASSERT_TRUE(s.waitForFeature("gripper_centre", 5.0));
  ASSERT_TRUE(s.tick(10));
  auto snap = s.engine().latestSnapshot();
  EXPECT_TRUE(snap->features.at("probe_tip").valid);

  // The gripper: at the silhouette's centre (ToolTruth.h), the configured jaws. Without a
  // Jacobian of the gripper stage the feature is the raw detection: the detector's accuracy
  // (VisionSimTest: 0.2 px max with spheres about).
  const Eigen::Vector2d gc = sim::testing::gripperSilhouetteCentre(*b->world, "fine");
  const FeatureState& gf = snap->features.at("gripper_centre");
  ASSERT_TRUE(gf.valid);
  EXPECT_LE(std::hypot(gf.position.u_px - gc.x(), gf.position.v_px - gc.y()), 0.35);

  // The spheres: every sphere feature is a true single sphere (not dust, not a cluster), at its
  // centre within the detector's accuracy plus the filter's (VisionSimTest: 0.1 px rms).
  const nlohmann::json truth = b->world->truthJson("fine");
  int mapped = 0;
  for (const auto& [name, f] : snap->features) {
    if (name.rfind("sphere/", 0) != 0 || !f.valid) {
      continue;
    }
    ++mapped;
    double best = 1e9;
    bool cluster = false;
    for (const auto& t : truth["spheres"]) {
      const double d = std::hypot(t["u_px"].get<double>() - f.position.u_px,
                                  t["v_px"].get<double>() - f.position.v_px);
      if (d < best) {
        best = d;
        cluster = t["in_cluster"].get<bool>();
      }
    }
    EXPECT_LE(best, 0.5) << name;
    EXPECT_FALSE(cluster) << name;
  }
  std::printf("session: %d spheres mapped; per-tick cost:", mapped);
  for (const auto& t : s.perception()->timing()) {
    std::printf(" %s %.2f ms (max %.1f)", t.name.c_str(), 1e3 * t.total_s / double(t.ticks),
                1e3 * t.max_s);
  }
  std::printf("\n");
  EXPECT_GE(mapped, 4);
}

// Two lockstep runs with one seed perceive the same, to the last bit.
TEST(SessionPerception, ALockstepRunIsDeterministic) {
  std::map<std::string, FeatureState> first;
  for (int run = 0; run < 2; ++run) {
    auto b = bench(9);
    ASSERT_TRUE(b);
    ASSERT_TRUE(b->session->tick(60));
    auto snap = b->session->engine().latestSnapshot();
    if (run == 0) {
      first = snap->features;
      EXPECT_TRUE(first.count("gripper_centre"));
      continue;
    }
    ASSERT_EQ(snap->features.size(), first.size());
    for (const auto& [name, f] : snap->features) {
      ASSERT_TRUE(first.count(name)) << name;
      const FeatureState& a = first.at(name);
      EXPECT_EQ(f.valid, a.valid) << name;
      EXPECT_EQ(f.position.u_px, a.position.u_px) << name;
      EXPECT_EQ(f.position.v_px, a.position.v_px) << name;
      EXPECT_EQ(f.frame_t_s, a.frame_t_s) << name;
    }
  }
}

TEST(SessionPerception, TheConfigTurnsPipelinesOffAndItsErrorsNameTheKey) {
  nlohmann::json patch = {{"perception", {{"gripper", {{"enabled", false}}}}}};
  SimBenchOptions o;
  o.find_probe_tip = false;
  o.config_patch = patch;
  auto b = openSimBench(nlohmann::json::parse(kDefaultWorkstationConfigJson), 1, o);
  ASSERT_TRUE(b) << b.status().toString();
  EXPECT_EQ(b->session->gripper(), nullptr);
  EXPECT_NE(b->session->sphereMap(), nullptr);
  for (const auto& [bad, key] : std::vector<std::pair<nlohmann::json, std::string>>{
           {{{"spheres", {{"diameter_um", -3}}}}, "perception.spheres.diameter_um=-3"},
           {{{"spheres", {{"colour", 1}}}}, "perception.spheres.colour is not a setting"},
           {{{"side_tip", {{"border", "up"}}}}, "perception.side_tip.border=\"up\""},
           {{{"lasers", {{"enabled", true}}}}, "perception.lasers is not a pipeline"}}) {
    SimBenchOptions ob;
    ob.find_probe_tip = false;
    ob.config_patch = {{"perception", bad}};
    auto r = openSimBench(nlohmann::json::parse(kDefaultWorkstationConfigJson), 1, ob);
    ASSERT_FALSE(r) << key;
    EXPECT_EQ(r.error().code(), ErrorCode::InvalidArgument) << key;
    EXPECT_NE(r.error().message().find(key), std::string::npos) << r.error().message();
  }
}

}  // namespace
}  // namespace umanip
