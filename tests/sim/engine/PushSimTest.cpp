// SPDX-License-Identifier: GPL-3.0-or-later
// `micromanip-cli run push` end to end (thesis 5.1.2): a sphere pushed round an obstacle to its
// target, judged by the simulator's truth; a bad parameter ends the run with exit 2.
#include <sstream>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/sim/CliRun.h"

namespace umanip {
namespace {

TEST(PushExperiment, SphereReachesTheTargetRoundAnObstacle) {
  const auto r = testing::runCliCapture({"run", "push", "--seed", "3"});
  ASSERT_EQ(r.code, 0) << r.err;
  const auto& j = r.json;
  const auto& m = j["metrics"];
  EXPECT_LT(m["final_error_um"].get<double>(), 2.0) << j.dump();
  EXPECT_EQ(m["collisions"].get<int>(), 0) << j.dump();
  EXPECT_LT(m["max_force_uN"].get<double>(), 400.0) << j.dump();
  EXPECT_GE(m["task"]["legs_in_last_plan"].get<int>(), 1);
  EXPECT_TRUE(j["passed"].get<bool>()) << j.dump();
}

// Issue 12's known failures, pinned: at 1x the obstacle is 150 um (39 px) away and the first leg
// leaves the sphere 10 um (2.6 px) from it, where the detector merges the two outlines and lost
// the sphere; at 1.5x the same, and the search radius (40 px = 100 um) could take the obstacle for
// it (so the second leg was planned from the wrong place). Both now pass.
TEST(PushExperiment, SphereReachesTheTargetRoundAnObstacleAtLowZoom) {
  for (const char* zoom : {"zoom=1", "zoom=1.5"}) {
    const auto r = testing::runCliCapture({"run", "push", "--seed", "1", "--set", zoom});
    ASSERT_EQ(r.code, 0) << r.err;
    const auto& m = r.json["metrics"];
    EXPECT_FALSE(m.contains("task_failure")) << zoom << ": " << r.json.dump();
    EXPECT_LT(m["final_error_um"].get<double>(), 2.0) << zoom << ": " << r.json.dump();
    EXPECT_EQ(m["collisions"].get<int>(), 0) << zoom;
    EXPECT_TRUE(r.json["passed"].get<bool>()) << zoom;
  }
}

// Issue 14: a push in progress keeps working through a zoom change. The zoom goes 2x -> 2.5x a
// second into the push (the sphere in contact); the task takes the engine's new Jacobian (the
// calibration keeper's or the online recalibration's) without re-anchoring, keeps to its stage
// line while the image is stale, and measures the sphere through the new mapping: it reaches the
// target within the experiment's pass bound (2 tolerances, against the simulator's truth).
TEST(PushExperiment, PushSurvivesAZoomChangeMidPush) {
  const auto r = testing::runCliCapture({"run", "push", "--seed", "3", "--set", "obstacle=false",
                                         "--set", "zoom_to=2.5", "--set", "zoom_at_s=1"});
  ASSERT_EQ(r.code, 0) << r.err;
  const auto& m = r.json["metrics"];
  ASSERT_TRUE(m.contains("zoom_commanded_during")) << r.json.dump();
  EXPECT_EQ(m["zoom_commanded_during"].get<std::string>().rfind("pushing", 0), 0u) << r.json.dump();
  EXPECT_NEAR(m["zoom_end"].get<double>(), 2.5, 1e-6);
  EXPECT_GE(m["task"]["jacobian_follows"].get<int>(), 1) << r.json.dump();
  EXPECT_FALSE(m.contains("task_failure")) << r.json.dump();
  EXPECT_LE(m["final_error_um"].get<double>(), 2.0) << r.json.dump();
  EXPECT_EQ(m["collisions"].get<int>(), 0);
  EXPECT_TRUE(r.json["passed"].get<bool>()) << r.json.dump();
}

TEST(PushExperiment, ForceAboveTheLimitStopsThePush) {
  // 1 uN is below the sliding friction of a 70 um sphere (and near the sensor noise): the task
  // stops, the run reports it as not passed, and nothing else in the scene moved.
  const auto r =
      testing::runCliCapture({"run", "push", "--seed", "3", "--set", "force_limit_uN=1"});
  ASSERT_EQ(r.code, 0) << r.err;
  const auto& j = r.json;
  EXPECT_FALSE(j["passed"].get<bool>());
  EXPECT_NE(j["metrics"]["task_failure"].get<std::string>().find("force"), std::string::npos);
  EXPECT_EQ(j["metrics"]["collisions"].get<int>(), 0);
}

TEST(PushExperiment, BadParameterIsExit2) {
  const auto r = testing::runCliCapture({"run", "push", "--set", "distance_um=5"});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("distance_um"), std::string::npos) << r.err;
}

}  // namespace
}  // namespace umanip
