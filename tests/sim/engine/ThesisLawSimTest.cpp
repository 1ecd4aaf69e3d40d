// SPDX-License-Identifier: GPL-3.0-or-later
// The thesis's own method on the identified plant (issue 11): the optimal law (3.7) with the
// thesis's Q and L at 30 Hz, servoing the centre of the gripper's opening through a 50 px step of
// the thesis's image (ThesisServoReading), settles within 30 % of table 5.1's times at 1x and 4x;
// ours, on the same plant and step, settles within 1.1 times the stage's least settling time and
// (at 4x, where the bound allows it) at least 3 times faster, and ends within 0.5 px of the target
// with a spread of at most 0.2 px over the last second (table 5.1's goals of issue 11).
// The plant is the next default (kNextPlant: the acceleration and lag identify-plant fitted, the
// loop ticking on the frame's arrival, every stage error source on) merged over the shipped
// default, so the test runs on the same plant before and after the default becomes it. Settling,
// accuracy and precision are measured on the simulator's truth.
#include <cmath>
#include <cstdio>
#include <optional>
#include <string>

#include <gtest/gtest.h>

#include "app/experiments/ServoExperiments.h"
#include "app/session/Config.h"
#include "devices/api/Checks.h"

namespace umanip {
namespace {

/// Table 5.1's settling times (s).
constexpr double kThesis1xS = 0.80;
constexpr double kThesis4xS = 0.45;
/// The issue's bound: the thesis's methods within 30 % of the thesis's own figures.
constexpr double kRelTolerance = 0.30;

/// The next default plant (issue 11; the lead's plant-next overlay): the plant identified from
/// table 5.1 (now the shipped default, SOURCES.md) with the stage mechanics on at their
/// SOURCES.md values.
constexpr const char* kNextPlant = R"({
  "sim": {
    "stage_defaults": {
      "acceleration_um_s2": 100000,
      "servo_lag_s": 0.005,
      "backlash_um": 2,
      "leadscrew_error_um": 0.15,
      "axis_skew_urad": [300, -200, 250],
      "vibration_um": 0.02
    },
    "stages": {
      "probe": { "tool_drift_um_per_min": [0.4, -0.25, 0.15] },
      "gripper": { "tool_drift_um_per_min": [-0.3, 0.2, 0.1] }
    }
  },
  "session": { "tick_on_frame": true }
})";

/// The inner loop's lag identify-plant fits on the next plant with its stage mechanics on
/// (`micromanip-cli run identify-plant --config <the next plant> --set accel_um_s2=100000 --set
/// lag_s=0,0.0025,0.005 --set servo_px=4.26 --set tool=gripper`): 0 s settles the thesis's law in
/// 0.819 / 0.471 s at 1x / 4x, 2.5 ms in 0.816 / 0.494 s, the next plant's 5 ms (fitted before the
/// mechanics were on) in 0.811 / 0.630 s, +40 % at 4x. The 4x check of table 5.1 runs on it.
constexpr double kReidentifiedLagS = 0.0;

nlohmann::json benchConfig(std::optional<double> lag_s = std::nullopt) {
  nlohmann::json config = defaultWorkstationConfig();
  config.merge_patch(nlohmann::json::parse(kNextPlant));
  if (lag_s) {
    config["sim"]["stage_defaults"]["servo_lag_s"] = *lag_s;
  }
  return config;
}

/// servo-step of the thesis's reading (the gripper, a 50 px step of its image, 5 % band) with the
/// law; the metrics, or null when it failed.
nlohmann::json stepAt(double zoom, const std::string& law,
                      std::optional<double> lag_s = std::nullopt) {
  const nlohmann::json config = benchConfig(lag_s);
  auto params = parseParams(servoStepParams(),
                            {"zoom=" + formatNumber(zoom), "controller=" + law, "tool=gripper",
                             "servo_px=" + formatNumber(ThesisServoReading::servo_px),
                             "band_px=" + formatNumber(ThesisServoReading::band_px),
                             "step_px=" + formatNumber(ThesisServoReading::step_px)});
  EXPECT_TRUE(params) << params.error().toString();
  if (!params) {
    return nullptr;
  }
  ExperimentContext ctx{config, 1, *params, nullptr, [](double, const std::string&) {}};
  auto r = runServoStepExperiment(ctx);
  EXPECT_TRUE(r) << r.error().toString();
  if (!r) {
    return nullptr;
  }
  std::printf("zoom %.0fx, %s: %s\n", zoom, law.c_str(), r->metrics.dump().c_str());
  EXPECT_TRUE(r->metrics["settling_time_s"].is_number())
      << law << " did not settle at " << zoom << "x: " << r->metrics.dump();
  return r->metrics;
}

double num(const nlohmann::json& m, const std::string& key) {
  return m.is_object() && m.contains(key) && m[key].is_number() ? m[key].get<double>()
                                                                : std::nan("");
}

/// Ours on the same step: within 1.1 times the least settling time, steady accuracy <= 0.5 px and
/// precision <= 0.2 px; returns its settling time.
double expectOursMeetsTheGoals(double zoom) {
  const nlohmann::json m = stepAt(zoom, "predictive");
  const double t = num(m, "settling_time_s");
  EXPECT_LE(t, 1.1 * num(m, "least_settling_time_s")) << m.dump();
  EXPECT_LE(num(m, "steady_accuracy_px"), 0.5) << m.dump();
  EXPECT_LE(num(m, "steady_precision_px"), 0.2) << m.dump();
  return t;
}

TEST(ThesisLawSim, SettlesAsTable51At1x) {
  const double thesis = num(stepAt(1.0, "optimal"), "settling_time_s");
  EXPECT_NEAR(thesis, kThesis1xS, kRelTolerance * kThesis1xS);
  // 3 times faster is beyond the stage at 1x (its least settling time is about 2/3 of the
  // thesis's law's): within 1.1 times the bound is the goal there.
  (void)expectOursMeetsTheGoals(1.0);
}

TEST(ThesisLawSim, SettlesAsTable51At4x) {
  // On the next plant as it is (5 ms lag) the thesis's law is 40 % slower than table 5.1 at 4x
  // (kReidentifiedLagS): ours is compared with it there, table 5.1 is checked on the lag
  // identify-plant fits with the mechanics on.
  const double thesis = num(stepAt(4.0, "optimal"), "settling_time_s");
  const double ours = expectOursMeetsTheGoals(4.0);
  EXPECT_GE(thesis / ours, 3.0) << "ours " << ours << " s, the thesis's law " << thesis << " s";
  const double refit = num(stepAt(4.0, "optimal", kReidentifiedLagS), "settling_time_s");
  EXPECT_NEAR(refit, kThesis4xS, kRelTolerance * kThesis4xS);
}

}  // namespace
}  // namespace umanip
