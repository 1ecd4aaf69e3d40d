// SPDX-License-Identifier: GPL-3.0-or-later
// The probe aligned with the embryo's centre from the top and side views (issue 13; the task's
// Align phase, core/tasks/EmbryoAlign.h) on the simulated workstation in lockstep, scored against
// the simulator's truth: the distance of the true embryo centre from the line through the true tip
// along the push, when the alignment ended, from a start tens of um off that line sideways and in
// height. Then the compression runs from there.
//
// Tolerance, from what the images and the stage can resolve: 3 of the alignment's own standard
// errors (the frames' scatter of tip - centre, and the tip detectors' accuracy of 0.5 px in the tip
// and in the push's image direction, extrapolated from its 140 um baseline to the centre, through
// the measured Jacobians), plus the stage's settle window (EmbryoAlignConfig::settle_um) and the
// configured repeatability (0.1 um).
#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>

#include "app/experiments/EmbryoExperiment.h"

namespace umanip {
namespace {

EmbryoRigOptions alignOptions(double side_um, double z_um) {
  EmbryoRigOptions o;
  o.embryo = sim::EmbryoSpec{};  // k1 5.9, k2 4e-5, b 1.2, m 0; 1400 um
  o.gap_um = 20.0;
  o.task.speed_um_s = 20.0;
  o.task.max_force_uN = 250.0;
  o.task.max_approach_um = 150.0;
  o.align = true;
  o.misalign_side_um = side_um;
  o.misalign_z_um = z_um;
  return o;
}

void expectAligned(double side_um, double z_um, std::uint64_t seed) {
  const EmbryoRigOptions o = alignOptions(side_um, z_um);
  auto run = runEmbryoCompression(nlohmann::json::object(), seed, o);
  ASSERT_TRUE(run) << run.error().toString();
  ASSERT_EQ(run->phase, TaskPhase::Succeeded) << run->message << "\n" << run->result.dump();
  const nlohmann::json& al = run->result.at("alignment");
  const double sigma = al.at("sigma_um").get<double>();
  const double tol = 3.0 * sigma + 0.2 + 0.1;
  std::printf(
      "start (%+.0f, %+.0f) um off: aligned %.3f um off the line (side %+.3f, up %+.3f), "
      "claimed sigma %.3f um, tolerance %.3f um, %d moves\n",
      side_um, z_um, run->alignment_error_um, run->alignment_side_um, run->alignment_z_um, sigma,
      tol, al.at("moves").get<int>());
  EXPECT_LT(run->alignment_error_um, tol) << al.dump();
  // The compression then found the membrane where the alignment said (the gap it measured).
  EXPECT_NEAR(run->result.at("contact_travel_um").get<double>(), al.at("gap_um").get<double>(), 5.0)
      << run->result.dump();
  EXPECT_NEAR(run->result["params"]["k1_uN_per_um"].get<double>(), o.embryo.k1_uN_per_um,
              0.02 * o.embryo.k1_uN_per_um);
}

TEST(EmbryoAlignSim, ThePushLineGoesThroughTheCentreFromAStartOffItSidewaysAndInHeight) {
  expectAligned(40.0, -30.0, 1);
}

TEST(EmbryoAlignSim, AStartOnTheOtherSideAndAboveAlignsToo) {
  expectAligned(-70.0, 45.0, 2);
}

}  // namespace
}  // namespace umanip
