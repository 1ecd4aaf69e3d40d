// SPDX-License-Identifier: GPL-3.0-or-later
// servo-step at high zoom in the default scene (issue 17, crowded scenes): at 8x the default
// slide's spheres (70 um: 145 px across) crowd the fine view. The experiment finds a start from
// which the whole step and the bootstrap's moves stay clear of them, with the tracking window in
// the view, or says why it cannot; it used to refuse every start there (two tracking windows from
// each border left no row of the view). Scored against the simulator's truth by the experiment.
#include <cmath>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/sim/CliRun.h"

namespace umanip {
namespace {

constexpr auto& run = testing::runCliCapture;

TEST(CrowdedServoSim, AStepAt8xFindsRoomAmongTheSpheresAndSettles) {
  const testing::CliRun r =
      run({"run", "servo-step", "--seed", "1", "--set", "zoom=8", "--set", "step_px=50", "--json"});
  ASSERT_EQ(r.code, 0) << r.err;
  const nlohmann::json& m = r.json["metrics"];
  const nlohmann::json& gt = r.json["ground_truth"];
  // The tip starts in the view with its tracking window (24 px a zoom unit: 192 px) inside it.
  const auto start = gt["start_px"];
  ASSERT_TRUE(start.is_array()) << gt.dump();
  const double u = start[0].get<double>(), v = start[1].get<double>();
  EXPECT_GT(u, 192.0);
  EXPECT_GT(v, 192.0);
  EXPECT_LT(u, 1024.0 - 192.0);
  EXPECT_LT(v, 768.0 - 192.0);
  // The step settles within 1 px of the target (truth), in a few frames.
  ASSERT_TRUE(m["settling_time_s"].is_number()) << m.dump();
  EXPECT_LE(m["settling_time_s"].get<double>(), 0.5) << m.dump();
  EXPECT_LE(m["accuracy_px"].get<double>(), 0.5) << m.dump();
}

TEST(CrowdedServoSim, AStepThatCannotFitIsRefusedWithTheReason) {
  // 700 px along y cannot fit in a 768 px view with the window at both ends at 8x.
  const testing::CliRun r = run({"run", "servo-step", "--seed", "1", "--set", "zoom=8", "--set",
                                 "step_px=700", "--set", "axis=y", "--json"});
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.err.find("larger than the fine field of view allows"), std::string::npos) << r.err;
}

}  // namespace
}  // namespace umanip
