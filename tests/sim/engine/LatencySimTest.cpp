// SPDX-License-Identifier: GPL-3.0-or-later
// Loop latency as on a bench (issue 11): the lockstep engine ticks when the tick camera's frame
// arrives (plus a configured phase), so the newest frame a tick acts on is one frame period old
// from its mid-exposure, whatever the run did before (bootstrap moves, a caller's finer truth
// sampling, skipped time). On the old grid the age was anywhere in [1, 2) periods, set by when the
// run started.
#include <cmath>
#include <optional>
#include <vector>

#include <gtest/gtest.h>

#include "app/DefaultConfig.h"
#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"

namespace umanip {
namespace {

std::unique_ptr<SimBench> bench(const nlohmann::json& session_patch, double zoom = 1.0) {
  SimBenchOptions o;
  o.zoom = zoom;
  o.config_patch = {{"session", session_patch}};
  o.scene = probeAtViewCentre(zoom, 30.0, false);
  auto b = openSimBench(nlohmann::json::parse(kDefaultWorkstationConfigJson), 3, o);
  EXPECT_TRUE(b) << b.status().toString();
  return b ? std::make_unique<SimBench>(std::move(*b)) : nullptr;
}

/// The fine frame's age at every tick that took a new fine frame, in frame periods.
std::vector<double> agesOverTicks(SimBench& b, int ticks, double truth_dt_s = 0.0) {
  std::vector<double> ages;
  const double period = b.engine().periodS();
  for (int i = 0; i < ticks; ++i) {
    EXPECT_TRUE(b.engine().runTicks(1));
    auto s = b.engine().latestSnapshot();
    const CameraView& v = s->cameras.at("fine");
    if (v.new_this_tick) {
      ages.push_back(v.frame_age_s / period);
    }
    // A caller sampling the truth between ticks (as the servo experiments do) moves no tick.
    for (double t = s->t_s + truth_dt_s; truth_dt_s > 0.0 && t < s->t_s + 0.9 * period;
         t += truth_dt_s) {
      EXPECT_TRUE(b.advanceTo(fromSeconds(t)));
    }
  }
  return ages;
}

TEST(LatencySim, TheServoActsOnFramesOneFramePeriodOld) {
  for (double zoom : {1.0, 4.0}) {
    auto b = bench({{"tick_on_frame", true}}, zoom);
    ASSERT_TRUE(b);
    // The bootstrap of the Jacobian takes its own number of ticks and waits for the stage.
    ASSERT_TRUE(b->session->ensureJacobian("fine", "probe"));
    const PointPx t0 = *b->truthTipPx();
    auto task = b->session->tasks().make("servo", {{"u_px", t0.u_px + 50}, {"v_px", t0.v_px}});
    ASSERT_TRUE(task) << task.status().toString();
    b->engine().pushCommand(StartTaskCommand{*task});
    const std::vector<double> ages = agesOverTicks(*b, 40, 0.001);
    ASSERT_GE(ages.size(), 38u);
    for (double a : ages) {
      EXPECT_GE(a, 1.0 - 1e-6) << "zoom " << zoom;
      EXPECT_LE(a, 1.15) << "zoom " << zoom;
    }
  }
}

TEST(LatencySim, OnTheFramesArrivalEveryTickTakesANewFrame) {
  // The arrivals are whole nanoseconds of a 33 333 333.3 ns period: every third frame is 1 ns off
  // the period's grid, which once ticked the same frame twice, 1 ns apart (with no new force
  // sample and an encoder record 1 ns from the last: embryo-compress's fit failed).
  for (double phase : {0.0, 0.004}) {
    auto b = bench({{"tick_on_frame", true}, {"tick_phase_s", phase}});
    ASSERT_TRUE(b);
    const double period = b->engine().periodS();
    std::optional<double> last;
    for (int i = 0; i < 60; ++i) {
      ASSERT_TRUE(b->engine().runTicks(1));
      auto s = b->engine().latestSnapshot();
      if (last) {
        EXPECT_NEAR(s->t_s - *last, period, 1e-6) << "tick " << i << ", phase " << phase;
        EXPECT_TRUE(s->cameras.at("fine").new_this_tick) << "tick " << i << ", phase " << phase;
      }
      last = s->t_s;
    }
  }
}

TEST(LatencySim, AConfiguredPhaseAddsToTheAgeAndSkippedTimeDoesNot) {
  auto b = bench({{"tick_on_frame", true}, {"tick_phase_s", 0.004}});
  ASSERT_TRUE(b);
  const double period = b->engine().periodS();
  auto expectAges = [&](const std::vector<double>& ages) {
    ASSERT_FALSE(ages.empty());
    for (double a : ages) {
      EXPECT_NEAR(a * period, period + 0.004, 1e-6);
    }
  };
  expectAges(agesOverTicks(*b, 10));
  // The caller skips 45 ms (more than a period, not a multiple): the next tick is still on the
  // next frame's arrival plus the phase.
  ASSERT_TRUE(b->advanceTo(b->clock->now() + fromSeconds(0.045)));
  expectAges(agesOverTicks(*b, 10));
}

TEST(LatencySim, OnTheGridTheAgeDependsOnWhenTheRunStarted) {
  auto b = bench({{"tick_on_frame", false}});
  ASSERT_TRUE(b);
  const std::vector<double> before = agesOverTicks(*b, 5);
  ASSERT_TRUE(b->advanceTo(b->clock->now() + fromSeconds(0.045)));
  const std::vector<double> after = agesOverTicks(*b, 5);
  ASSERT_FALSE(before.empty());
  ASSERT_FALSE(after.empty());
  for (double a : before) {
    EXPECT_GE(a, 1.0 - 1e-6);
    EXPECT_LT(a, 2.0);
    EXPECT_NEAR(a, before.front(), 1e-6);  // a grid: the same phase at every tick
  }
  // Skipping 45 ms moved the grid by 45 ms modulo the 33.3 ms period: 11.7 ms more or less age.
  EXPECT_NEAR(std::abs(after.back() - before.back()) * b->engine().periodS(),
              after.back() > before.back() ? 0.045 - b->engine().periodS()
                                           : 2 * b->engine().periodS() - 0.045,
              1e-6);
}

TEST(LatencySim, APhaseOfAFramePeriodOrMoreIsRefused) {
  SimBenchOptions o;
  o.config_patch = {{"session", {{"tick_on_frame", true}, {"tick_phase_s", 0.05}}}};
  auto b = openSimBench(nlohmann::json::parse(kDefaultWorkstationConfigJson), 3, o);
  ASSERT_FALSE(b);
  EXPECT_NE(b.error().message().find("tick_phase_s=0.05"), std::string::npos)
      << b.error().message();
}

// The embedded default config (what micromanip-cli and the window run with) has every error source
// of the bench on (issue 11): each one's key is there and not zero.
TEST(DefaultPlant, TheEmbeddedDefaultHasEveryErrorSourceOn) {
  const nlohmann::json sim = nlohmann::json::parse(kDefaultWorkstationConfigJson)["sim"];
  auto positive = [&](const nlohmann::json::json_pointer& at) {
    ASSERT_TRUE(sim.contains(at)) << at.to_string();
    const nlohmann::json& v = sim.at(at);
    double mag = 0;
    if (v.is_array()) {
      for (const auto& x : v) {
        mag += std::abs(x.get<double>());
      }
    } else {
      mag = std::abs(v.get<double>());
    }
    EXPECT_GT(mag, 0.0) << at.to_string() << " is off";
  };
  // The stages' mechanics (SimMechanics.TheShippedDefaultsHaveEveryStageSourceOn tests them in the
  // world) and the optics' sources.
  for (const char* key : {"backlash_um", "leadscrew_error_um", "vibration_um", "axis_skew_urad"}) {
    positive(nlohmann::json::json_pointer(std::string("/stage_defaults/") + key));
  }
  for (const char* st : {"probe", "gripper"}) {
    positive(nlohmann::json::json_pointer(std::string("/stages/") + st + "/tool_drift_um_per_min"));
  }
  for (const char* cam : {"fine", "coarse", "side"}) {
    for (const char* key : {"illumination_tilt", "prnu_fraction", "dsnu_dn"}) {
      positive(nlohmann::json::json_pointer(std::string("/cameras/") + cam + "/" + key));
    }
  }
  for (const char* key : {"flicker_fraction", "field_curvature_um_per_mm2"}) {
    positive(nlohmann::json::json_pointer(std::string("/optics/") + key));
  }
  positive("/scene/dust_drift_um_s"_json_pointer);
  // The bead spread follows the diameter (3 %, the code's default): not pinned in the file to 0.
  EXPECT_FALSE(sim.contains("/scene/sphere_diameter_sd_um"_json_pointer));
  // The loop ticks on the servo camera's frame arrival, as on a bench (item 2), and the stages have
  // the acceleration identified from table 5.1 (IdentifyExperiment; SOURCES.md).
  const nlohmann::json cfg = nlohmann::json::parse(kDefaultWorkstationConfigJson);
  ASSERT_TRUE(cfg.contains("/session/tick_on_frame"_json_pointer));
  EXPECT_TRUE(cfg.at("/session/tick_on_frame"_json_pointer).get<bool>());
  EXPECT_EQ(sim.at("/stage_defaults/acceleration_um_s2"_json_pointer).get<double>(), 100000.0);
}

}  // namespace
}  // namespace umanip
