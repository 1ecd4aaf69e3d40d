// SPDX-License-Identifier: GPL-3.0-or-later
// The engine's online recalibration (app/session/OnlineRecalibration.h) end to end on the
// simulated workstation, through the online-calibration experiment's servo-during-zoom mode: a
// servo step of the probe while the zoom turns 1x -> 1.5x, the session's Jacobian measured by its
// bootstrap at 1x and nothing recalibrated. Scored against the simulator's truth: the servo
// settles to the target within 1 px after the zoom stops; the Jacobian the online estimate
// installed is the simulator's true one within the bootstrap's own error plus three of the
// standard deviations the estimate reports (the detector's noise through the RLS); the same run
// with the calibration kept fixed ends with the Jacobian off by the zoom ratio.
#include <cmath>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/sim/CliRun.h"

namespace umanip {
namespace {

constexpr auto& run = testing::runCliCapture;

TEST(OnlineRecalibrationSim, AServoStepSettlesThroughAZoomChangeWithTheOnlineJacobian) {
  const testing::CliRun r =
      run({"run", "online-calibration", "--seed", "5", "--set", "mode=servo-during-zoom", "--set",
           "zoom_from=1", "--set", "zoom_to=1.5", "--json"});
  ASSERT_EQ(r.code, 0) << r.err;
  const nlohmann::json& m = r.json["metrics"];
  const nlohmann::json& gt = r.json["ground_truth"];
  EXPECT_NEAR(gt["M_before"].get<double>(), 1.2, 1e-9);
  EXPECT_NEAR(gt["M_after"].get<double>(), 1.8, 1e-9);
  // The zoom drive turns 0.5 at 1.5 per second.
  ASSERT_TRUE(m["zoom_move_s"].is_number()) << m.dump();
  EXPECT_NEAR(m["zoom_move_s"].get<double>(), 1.0 / 3.0, 0.07);
  // Installed once, after the stop, within the frames the convergence rule needs.
  EXPECT_GE(m["online_installs"].get<int>(), 1) << m.dump();
  ASSERT_TRUE(m["converge_frames_after_stop"].is_number()) << m.dump();
  EXPECT_LE(m["converge_frames_after_stop"].get<int>(), 5) << m.dump();
  // The servo settles after the stop and stays within 1 px of the target (truth).
  ASSERT_TRUE(m["settle_after_stop_s"].is_number()) << m.dump();
  EXPECT_LE(m["settle_after_stop_s"].get<double>(), 1.0) << m.dump();
  EXPECT_LE(m["final_error_px"].get<double>(), 1.0) << m.dump();
  // The installed Jacobian against the simulator's: the bootstrap's error (it is k times the
  // bootstrap's) plus three standard deviations of k (M_sd / M), in percent.
  const double rel_sd_pct = 100.0 * m["M_sd_final"].get<double>() / m["M_final"].get<double>();
  EXPECT_LE(m["jacobian_error_pct"].get<double>(),
            m["jacobian_error_before_pct"].get<double>() + 3.0 * rel_sd_pct + 0.05)
      << m.dump();
  EXPECT_LE(m["magnification_error_pct"].get<double>(),
            m["jacobian_error_before_pct"].get<double>() + 3.0 * rel_sd_pct + 0.05)
      << m.dump();
  // Fixed: the Jacobian of 1x at 1.5x is off by a third of the true one.
  EXPECT_NEAR(m["fixed_jacobian_error_pct"].get<double>(), 100.0 / 3.0, 2.0) << m.dump();
  EXPECT_TRUE(r.json["passed"].get<bool>()) << m.dump();
}

TEST(OnlineRecalibrationSim, TheCircleModeReportsFramesAfterTheStop) {
  const testing::CliRun r = run({"run", "online-calibration", "--seed", "3", "--json"});
  ASSERT_EQ(r.code, 0) << r.err;
  const nlohmann::json& m = r.json["metrics"];
  ASSERT_TRUE(m["converge_frames_after_stop"].is_number()) << m.dump();
  EXPECT_GE(m["converge_frames_after_stop"].get<int>(), 0);
  // The full projection's RLS forgets at lambda_moving for hold_frames = 8 after the stop.
  EXPECT_LE(m["converge_frames_after_stop"].get<int>(), 12) << m.dump();
}

}  // namespace
}  // namespace umanip
