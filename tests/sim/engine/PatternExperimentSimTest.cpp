// SPDX-License-Identifier: GPL-3.0-or-later
// `micromanip-cli run push-pattern` end to end (thesis 3.3.1, 5.1.2): the thesis's experiment of
// three 70 um spheres on a line made from spheres scattered in the fine view, judged by the
// simulator's truth; too few spheres end with the reason and nothing pushed; a bad pattern name
// is exit 2. Built with UMANIP_PATTERN_SLOW (test_push_pattern_slow, label slow): the larger
// patterns, the 9-sphere grid of seed 1 among them (it placed 6 of 9 while the pushes anchored on
// the tracked tip, which had stayed 26 px off after a contact).
#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>
#include <utility>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/sim/CliRun.h"

namespace umanip {
namespace {

/// Every target held by a true sphere within the hold tolerance (2 um: the push's 1 um tolerance
/// plus the detector's centre error and the Jacobian's scale error, see below), no collision.
void expectPatternMade(const nlohmann::json& j, int n) {
  const auto& m = j["metrics"];
  EXPECT_EQ(m["placed"].get<int>(), n) << j.dump();
  EXPECT_EQ(m["requested"].get<int>(), n);
  EXPECT_LE(m["placement_error_max_um"].get<double>(), 2.0) << j.dump();
  EXPECT_EQ(m["collisions"].get<int>(), 0) << j.dump();
  EXPECT_LT(m["max_force_uN"].get<double>(), 400.0);
  EXPECT_TRUE(j["passed"].get<bool>()) << j.dump();
}

#ifdef UMANIP_PATTERN_SLOW
TEST(PatternExperimentSlow, NineSphereGridIsMade) {
  const auto r =
      testing::runCliCapture({"run", "push-pattern", "--seed", "1", "--set", "pattern=grid9"});
  ASSERT_EQ(r.code, 0) << r.err;
  expectPatternMade(r.json, 9);
}

// Issue 12's grid9 failures, pinned: seed 2 lost its fifth sphere under the probe's body at the
// push's start ("no sphere detected within 40 px"), seed 3 pushed its last sphere along a detour
// out of the view ("not seen near where it should be"), seed 4 filled the centre last by an
// 8-leg detour that hit 7 spheres. Now: hidden spheres stay mapped, the view is the planner's
// workspace, the most enclosed target goes first.
TEST(PatternExperimentSlow, NineSphereGridIsMadeOnTheSeedsThatFailed) {
  for (const char* seed : {"2", "3", "4"}) {
    const auto r =
        testing::runCliCapture({"run", "push-pattern", "--seed", seed, "--set", "pattern=grid9"});
    ASSERT_EQ(r.code, 0) << r.err;
    SCOPED_TRACE(seed);
    expectPatternMade(r.json, 9);
  }
}

// Issue 12's placement goal, 0.25 px of the fine camera: each push is done within tolerance_px
// (0.2 px) as measured, and the truth differs from the measurement by the detector's centre error
// (<= 0.04 px) and the Jacobian's scale error over a few um (negligible). At 2x, seed 8 pushed
// its first sphere 12 times without getting within 0.39 um: each 1-2 um corrective push ran past
// its end by its overrun before the image could stop it (now the overrun is taken only past the
// planned end, slowly). Seed 10 at 1x was the slowest of the sweep.
/// grid9 at (seed, "zoom=Z"): made, every sphere within a quarter pixel; the run's json.
nlohmann::json expectGridPlaced(const char* seed, const char* zoom) {
  const auto r = testing::runCliCapture(
      {"run", "push-pattern", "--seed", seed, "--set", "pattern=grid9", "--set", zoom});
  EXPECT_EQ(r.code, 0) << r.err;
  SCOPED_TRACE(std::string(seed) + " " + zoom);
  expectPatternMade(r.json, 9);
  EXPECT_LE(r.json["metrics"]["placement_error_max_px"].get<double>(), 0.25) << r.json.dump();
  return r.json;
}

TEST(PatternExperimentSlow, NineSphereGridIsPlacedWithinAQuarterPixelAtBothZooms) {
  for (const auto& [seed, zoom] : {std::pair<const char*, const char*>{"8", "zoom=2"},
                                   std::pair<const char*, const char*>{"10", "zoom=1"}}) {
    expectGridPlaced(seed, zoom);
  }
}

// The 20-seed sweep's failures of session 12, pinned. Seed 17 (both zooms) lost the side view's
// tip at the first z measurement: its end reached into the slide's blurred edge (one dark
// component across the view), and a template cut there lost the probe once it rose (now the
// slide is flattened out, and the probe found again). Seeds 1 and 11 at 2x stopped four 0.45 um
// corrections in a row with the sphere unmoved, read ahead of where it lay in contact (now that
// bias is learnt from the free measurement after each push). (Seed 15 at 1x, whose tip was refused
// as hidden at an anchor with nothing beside it, passed once that refusal needed something dark
// there, and fails again since a point is no longer read as a flat end: not pinned; README.)
TEST(PatternExperimentSlow, NineSphereGridIsMadeOnTheSweepsFailures) {
  for (const auto& [seed, zoom] : {std::pair<const char*, const char*>{"17", "zoom=1"},
                                   std::pair<const char*, const char*>{"17", "zoom=2"},
                                   std::pair<const char*, const char*>{"1", "zoom=2"},
                                   std::pair<const char*, const char*>{"11", "zoom=2"}}) {
    const nlohmann::json j = expectGridPlaced(seed, zoom);
    EXPECT_LE(std::abs(j["metrics"]["contact_height_error_um"].get<double>()), 4.5)
        << seed << " " << zoom;
  }
}

TEST(PatternExperimentSlow, SquareAndCircleAreMade) {
  for (const char* p : {"pattern=square4", "pattern=circle8"}) {
    const auto r = testing::runCliCapture({"run", "push-pattern", "--seed", "2", "--set", p});
    ASSERT_EQ(r.code, 0) << r.err;
    expectPatternMade(r.json, std::string(p) == "pattern=square4" ? 4 : 8);
  }
}
#else
TEST(PatternExperiment, ThreeSpheresOnALineArePlacedWithoutCollisions) {
  const auto r = testing::runCliCapture({"run", "push-pattern", "--seed", "1"});
  ASSERT_EQ(r.code, 0) << r.err;
  const auto& j = r.json;
  const auto& m = j["metrics"];
  EXPECT_EQ(m["placed"].get<int>(), 3) << j.dump();
  EXPECT_EQ(m["requested"].get<int>(), 3);
  // Each push ends when the sphere is measured within tolerance_um (1 um); the truth may differ
  // from the measurement by the detector's centre error (<= 0.04 px, 0.08 um at 2x) and the
  // bootstrapped Jacobian's scale error (0.1 % over a few hundred um: under 0.5 um): within the
  // hold tolerance of 2 um, the experiment's own placed criterion.
  EXPECT_LE(m["placement_error_max_um"].get<double>(), 2.0) << j.dump();
  EXPECT_EQ(m["collisions"].get<int>(), 0) << j.dump();
  EXPECT_LT(m["max_force_uN"].get<double>(), 400.0);
  EXPECT_GT(m["spheres_per_min"].get<double>(), 0.0);
  EXPECT_GT(m["time_push_s"].get<double>(), 0.0);
  EXPECT_TRUE(j["passed"].get<bool>()) << j.dump();
  expectPatternMade(j, 3);
  // The z movement (the probe starts 20-80 um above the spheres): the side view put the tip at
  // the spheres' equator. Its error budget: the scale from a 40 um step (the tip's detection,
  // 0.3 px in 16 px: 2 % of a 65-125 um descent, 2.5 um), the equator's image height (0.5 px,
  // 1.2 um), and what is left of each sphere's depth once the steps along x and y have measured
  // the side camera's tilt (below). Before those steps the tilt alone put a sphere 700 um deeper
  // than the tip 7 um off, and line3 at 1x and 2x erred by -7.7 to +3.3 um; with them -3.3 to
  // +1.0 um (README).
  ASSERT_TRUE(m.contains("contact_height_error_um")) << j.dump();
  EXPECT_LE(std::abs(m["contact_height_error_um"].get<double>()), 4.5) << j.dump();
  // The side view's response to y (the depth): the camera's tilt, against the simulator's
  // projection. The tip's detection (0.15 px over 3 frames, twice over a 200 um step) bounds the
  // error to about 0.0015 px/um; the response itself is 0.004 px/um on the shipped plant.
  const auto& height = m["task"]["height"];
  EXPECT_GE(height["matched"].get<int>(), 1) << height.dump();
  const auto& truth_y = j["ground_truth"]["side_px_per_um"]["y"];
  EXPECT_NEAR(height["side_px_per_um_y"][1].get<double>(), truth_y[1].get<double>(), 0.0015)
      << height.dump() << " truth " << truth_y.dump();
  EXPECT_GT(m["time_height_s"].get<double>(), 0.0);
  // The exploration: with the probe out of the view every sphere was mapped (3 and 2 spares).
  EXPECT_GT(m["time_explore_s"].get<double>(), 0.0);
  EXPECT_GE(m["task"]["spheres_mapped"].get<int>(), 5) << j.dump();
  // tolerance_px (0.2 px, the default) went through the task's own mapping: the push tolerance
  // is 0.2 px in um, the tighter of the two at 2x, within the bootstrapped Jacobian's scale
  // error (0.1 %) of the true scale.
  const double um_per_px = j["ground_truth"]["um_per_px"].get<double>();
  EXPECT_NEAR(m["task"]["tolerance_um"].get<double>(), 0.2 * um_per_px, 0.002 * um_per_px)
      << j.dump();
}

// The next default plant (issue 11's harder stages: a 2 um backlash, lead-screw error, axis skew,
// vibration, the tool's thermal drift; the identified 100 mm/s^2 plant; the tick on the frame's
// arrival). With its lead-screw error, vibration and drift on, line3 seed 1 placed 2 of 3 (the
// corrective pushes fell short of a sphere 1.1 um from its target, the probe a micrometre off its
// encoders), and with the backlash `push` ended 1.7 um off. Each push now ends on the image (the
// sphere's measured progress), a long one stops short and finishes along a fresh line.
TEST(PatternExperiment, ThreeSpheresOnALineArePlacedOnTheNextPlant) {
  const nlohmann::json plant = {{"sim",
                                 {{"stage_defaults",
                                   {{"acceleration_um_s2", 100000},
                                    {"servo_lag_s", 0.005},
                                    {"backlash_um", 2},
                                    {"leadscrew_error_um", 0.15},
                                    {"axis_skew_urad", {300, -200, 250}},
                                    {"vibration_um", 0.02}}},
                                  {"stages",
                                   {{"probe", {{"tool_drift_um_per_min", {0.4, -0.25, 0.15}}}},
                                    {"gripper", {{"tool_drift_um_per_min", {-0.3, 0.2, 0.1}}}}}}}},
                                {"session", {{"tick_on_frame", true}}}};
  const std::filesystem::path file =
      std::filesystem::temp_directory_path() / "umanip_pattern_next_plant.json";
  std::ofstream(file) << plant.dump();
  const auto r =
      testing::runCliCapture({"run", "push-pattern", "--seed", "1", "--config", file.string()});
  std::filesystem::remove(file);
  ASSERT_EQ(r.code, 0) << r.err;
  const auto& m = r.json["metrics"];
  // Against the simulator's true centres: each push ends within tolerance_um (1 um) of the
  // target as measured; the truth differs by the detector's centre error and the Jacobian's
  // scale error (under 0.5 um, as above), and the backlash and drift do not enter (the sphere is
  // measured in the image, not placed through the encoders).
  expectPatternMade(r.json, 3);
  EXPECT_LE(m["placement_error_max_um"].get<double>(), 1.5) << r.json.dump();
  for (const auto& t : r.json["ground_truth"]["targets"]) {
    EXPECT_LE(t["error_um"].get<double>(), 1.5) << t.dump();
  }
}

// With the coarse view in the exploration (issue 12: the coarse and fine views make a global
// map): three more spheres lie beyond the fine view, where only the coarse view sees them. The
// coarse view's spheres are registered on the fine view's map (a translation voted by sphere
// pairs, through the coarse view's own calibration), every one of the three is found outside,
// and the failure says where the missing spheres are.
TEST(PatternExperiment, TooFewSpheresEndsWithTheReasonAndMovesNothing) {
  const auto r =
      testing::runCliCapture({"run", "push-pattern", "--seed", "2", "--set", "pattern=square4",
                              "--set", "spares=-1", "--set", "outside=3", "--set", "coarse=true"});
  ASSERT_EQ(r.code, 0) << r.err;
  const auto& j = r.json;
  EXPECT_FALSE(j["passed"].get<bool>());
  const std::string why = j["metrics"]["task_failure"].get<std::string>();
  EXPECT_NE(why.find("too few spheres"), std::string::npos) << why;
  EXPECT_NE(why.find("the coarse view sees 3 more outside it"), std::string::npos) << why;
  EXPECT_EQ(j["metrics"]["spheres_outside_view"].get<int>(),
            j["ground_truth"]["spheres_outside_view"].get<int>());
  // All three spheres in the fine view were matched by the registration.
  EXPECT_EQ(j["metrics"]["task"]["coarse_matched"].get<int>(), 3) << j["metrics"]["task"].dump();
  EXPECT_EQ(j["metrics"]["pushes"].get<int>(), 0);
  EXPECT_EQ(j["metrics"]["collisions"].get<int>(), 0);
}

TEST(PatternExperiment, UnknownPatternIsExit2) {
  const auto r = testing::runCliCapture({"run", "push-pattern", "--set", "pattern=star5"});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("pattern"), std::string::npos) << r.err;
}
#endif

}  // namespace
}  // namespace umanip
