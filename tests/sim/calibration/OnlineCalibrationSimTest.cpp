// SPDX-License-Identifier: GPL-3.0-or-later
// The online-calibration experiment (thesis 5.2.2) through the headless contract: a sphere
// circling on the sample stage, detected in simulator frames, feeds the online RLS estimator
// through a zoom step 0.9x -> 1.2x; the estimated magnification converges to the simulator's TRUE
// magnification and the prediction error decays to the detection's noise level. Bad parameters
// exit 2 naming the key.
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/sim/CliRun.h"

namespace umanip {
namespace {

using Result = testing::CliRun;
constexpr auto& run = testing::runCliCapture;

TEST(OnlineCalibrationSim, ConvergesToTheTrueMagnificationAfterTheZoomStep) {
  const Result r = run({"run", "online-calibration", "--seed", "3", "--json"});
  ASSERT_EQ(r.code, 0) << r.err;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  const nlohmann::json& m = j["metrics"];
  const nlohmann::json& gt = j["ground_truth"];
  // The truth: M = 1.2 zoom before and after the step.
  EXPECT_NEAR(gt["M_before"].get<double>(), 1.08, 1e-9);
  EXPECT_NEAR(gt["M_after"].get<double>(), 1.44, 1e-9);
  ASSERT_TRUE(m["converge_steps"].is_number()) << m.dump();
  // The zoom motor needs 0.3 / zoom_rate_per_s = 0.2 s (6 frames) to turn; the estimate follows
  // within a few frames of it (thesis: 8 steps, 0.26 s).
  EXPECT_GE(m["converge_steps"].get<double>(), 5.0) << m.dump();
  EXPECT_LE(m["converge_steps"].get<double>(), 16.0) << m.dump();
  EXPECT_LT(m["magnification_error_pct"].get<double>(), 0.5) << m.dump();
  EXPECT_LT(m["magnification_error_max_after_converge_pct"].get<double>(), 1.0) << m.dump();
  EXPECT_LT(m["alpha_error_deg"].get<double>(), 0.2) << m.dump();
  EXPECT_LE(m["final_prediction_error_px"].get<double>(), 0.2) << m.dump();
  EXPECT_EQ(m["missed_frames"].get<int>(), 0) << m.dump();
  EXPECT_TRUE(j["passed"].get<bool>()) << m.dump();
}

TEST(OnlineCalibrationSim, RefusesParametersOutsideTheWorkstation) {
  Result r = run({"run", "online-calibration", "--set", "zoom_to=20"});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("zoom_to=20"), std::string::npos) << r.err;
  r = run({"run", "online-calibration", "--set", "period_s=0.2"});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("period_s=0.2"), std::string::npos) << r.err;
  r = run({"run", "online-calibration", "--set", "frames=60"});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("frames=60"), std::string::npos) << r.err;
  r = run({"run", "online-calibration", "--set", "radius_um=3000"});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("radius_um=3000"), std::string::npos) << r.err;
}

}  // namespace
}  // namespace umanip
