// SPDX-License-Identifier: GPL-3.0-or-later
// The thesis's own method on the identified plant (issue 11): the optimal law (3.7) with the
// thesis's Q and L at 30 Hz, servoing the centre of the gripper's opening through a 50 px step of
// the thesis's image (ThesisServoReading), settles within 30 % of table 5.1's times at 1x and 4x.
// The plant is resources/configs/thesis-bench.sim.json (the acceleration and lag identify-plant
// fitted, the loop ticking on the frame's arrival); settling is measured on the simulator's truth.
#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>

#include "app/experiments/ServoExperiments.h"
#include "app/session/Config.h"
#include "devices/api/Checks.h"

namespace umanip {
namespace {

/// Table 5.1's settling times (s).
constexpr double kThesis1xS = 0.80;
constexpr double kThesis4xS = 0.45;
/// The bound: the thesis's methods within 30 % of the thesis's own figures.
constexpr double kRelTolerance = 0.30;

nlohmann::json benchConfig() {
  const std::string file =
      std::string(UMANIP_SOURCE_DIR) + "/resources/configs/thesis-bench.sim.json";
  auto config = loadWorkstationConfig(file);
  EXPECT_TRUE(config) << config.error().toString();
  return config ? *config : nlohmann::json::object();
}

double settlingAt(double zoom) {
  const nlohmann::json config = benchConfig();
  auto params = parseParams(servoStepParams(),
                            {"zoom=" + formatNumber(zoom), "controller=optimal", "tool=gripper",
                             "servo_px=" + formatNumber(ThesisServoReading::servo_px),
                             "band_px=" + formatNumber(ThesisServoReading::band_px),
                             "step_px=" + formatNumber(ThesisServoReading::step_px)});
  EXPECT_TRUE(params) << params.error().toString();
  if (!params) {
    return std::nan("");
  }
  ExperimentContext ctx{config, 1, *params, nullptr, [](double, const std::string&) {}};
  auto r = runServoStepExperiment(ctx);
  EXPECT_TRUE(r) << r.error().toString();
  if (!r) {
    return std::nan("");
  }
  const nlohmann::json& t = r->metrics["settling_time_s"];
  EXPECT_TRUE(t.is_number()) << "the thesis's law did not settle at " << zoom
                             << "x: " << r->metrics.dump();
  std::printf("zoom %.0fx: settling %s s, overshoot %.1f px, least %s s\n", zoom, t.dump().c_str(),
              r->metrics["overshoot_px"].get<double>(),
              r->metrics["least_settling_time_s"].dump().c_str());
  return t.is_number() ? t.get<double>() : std::nan("");
}

TEST(ThesisLawSim, SettlesAsTable51At1x) {
  const double t = settlingAt(1.0);
  EXPECT_NEAR(t, kThesis1xS, kRelTolerance * kThesis1xS);
}

TEST(ThesisLawSim, SettlesAsTable51At4x) {
  const double t = settlingAt(4.0);
  EXPECT_NEAR(t, kThesis4xS, kRelTolerance * kThesis4xS);
}

}  // namespace
}  // namespace umanip
