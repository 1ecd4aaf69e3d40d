// SPDX-License-Identifier: GPL-3.0-or-later
// `micromanip-cli run push` end to end (thesis 5.1.2): a sphere pushed round an obstacle to its
// target, judged by the simulator's truth; a bad parameter ends the run with exit 2.
#include <sstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "app/cli/Cli.h"

namespace umanip {
namespace {

nlohmann::json run(const std::vector<std::string>& args, int& code, std::string& err) {
  std::ostringstream out, e;
  code = runCli(args, out, e);
  err = e.str();
  return code == 0 ? nlohmann::json::parse(out.str()) : nlohmann::json();
}

TEST(PushExperiment, SphereReachesTheTargetRoundAnObstacle) {
  int code = 0;
  std::string err;
  auto j = run({"run", "push", "--seed", "3"}, code, err);
  ASSERT_EQ(code, 0) << err;
  const auto& m = j["metrics"];
  EXPECT_LT(m["final_error_um"].get<double>(), 2.0) << j.dump();
  EXPECT_EQ(m["collisions"].get<int>(), 0) << j.dump();
  EXPECT_LT(m["max_force_uN"].get<double>(), 400.0) << j.dump();
  EXPECT_GE(m["task"]["legs_in_last_plan"].get<int>(), 1);
  EXPECT_TRUE(j["passed"].get<bool>()) << j.dump();
}

TEST(PushExperiment, ForceAboveTheLimitStopsThePush) {
  // 1 uN is below the sliding friction of a 70 um sphere (and near the sensor noise): the task
  // stops, the run reports it as not passed, and nothing else in the scene moved.
  int code = 0;
  std::string err;
  auto j = run({"run", "push", "--seed", "3", "--set", "force_limit_uN=1"}, code, err);
  ASSERT_EQ(code, 0) << err;
  EXPECT_FALSE(j["passed"].get<bool>());
  EXPECT_NE(j["metrics"]["task_failure"].get<std::string>().find("force"), std::string::npos);
  EXPECT_EQ(j["metrics"]["collisions"].get<int>(), 0);
}

TEST(PushExperiment, BadParameterIsExit2) {
  int code = 0;
  std::string err;
  run({"run", "push", "--set", "distance_um=5"}, code, err);
  EXPECT_EQ(code, 2);
  EXPECT_NE(err.find("distance_um"), std::string::npos) << err;
}

}  // namespace
}  // namespace umanip
