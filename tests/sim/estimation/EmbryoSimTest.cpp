// SPDX-License-Identifier: GPL-3.0-or-later
// The embryo compression (thesis 5.2.3) on the simulated workstation in lockstep: the engine's
// CompressTask recovers the simulator's true k1 and k2; a cancel mid-run brings the probe back to
// its start; no contact within the travel limit fails with the reason; a max force at the safety
// stop is refused.
//
// Sim time: the thesis's 5 um/s to 1000 uN takes ~65 s of simulated time (2000 ticks); these
// tests press at 20 um/s to 600 uN (x ~ 90 um, ~11 s), which keeps each run under a second.
// The speed only changes the damping term's share (b x' = 24 uN instead of 6); k1 and k2 are
// identified from the same shape of curve.
//
// Tolerances, from the sensor noise and the two things the standard errors do not hold:
//   5 standard errors of the fit (the residual is the per-tick force noise, ~0.3 uN / sqrt(33));
//   + the change of the estimate when the indentation's origin moves by one sensor sample of travel
//     (speed / 1 kHz: the change-point refinement of the contact instant resolves about that);
//   + the change when the force moves by the baseline's uncertainty (raw noise / sqrt(samples)),
//     times 3: the drift correction takes two baselines, a constant offset goes into k2 most.
// The two changes are measured by refitting the task's own rows (est::fitMembrane), perturbed.
#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>

#include "app/experiments/EmbryoExperiment.h"
#include "app/experiments/Experiment.h"
#include "app/session/Params.h"
#include "core/estimation/MembraneModel.h"
#include "devices/sim/SimWorld.h"

namespace umanip {
namespace {

nlohmann::json defaultConfig() {
  // The default workstation config, through the CLI's loader (the simulated one).
  return nlohmann::json::object();
}

EmbryoRigOptions fastOptions() {
  EmbryoRigOptions o;
  o.embryo = sim::EmbryoSpec{};  // the simulator's default truth: k1 5.9, k2 4e-5, b 1.2, m 0
  o.gap_um = 10.0;
  o.task.speed_um_s = 20.0;
  o.task.max_force_uN = 600.0;
  o.task.max_approach_um = 60.0;
  return o;
}

/// Refits the task's rows with x shifted by dx and the force by df; returns (k1, k2).
std::pair<double, double> refit(const std::vector<CompressSample>& rows, double rate_hz, double dx,
                                double df) {
  std::vector<double> f, x;
  std::vector<bool> use;
  for (const CompressSample& r : rows) {
    f.push_back(r.force_uN + df);
    x.push_back(r.x_um + dx);
    use.push_back(r.used);
  }
  auto fit = est::fitMembrane(f, x, rate_hz, use);
  EXPECT_TRUE(fit) << fit.error().toString();
  if (!fit) {
    return {NAN, NAN};
  }
  return {fit->params.k1_uN_per_um, fit->params.k2_uN_per_um3};
}

TEST(EmbryoSim, CompressionRecoversK1AndK2WithinTheNoise) {
  const EmbryoRigOptions o = fastOptions();
  auto run = runEmbryoCompression(defaultConfig(), 1, o);
  ASSERT_TRUE(run) << run.error().toString();
  ASSERT_EQ(run->phase, TaskPhase::Succeeded) << run->message;
  const nlohmann::json& r = run->result;
  ASSERT_TRUE(r["params"]["k1_uN_per_um"].is_number()) << r.dump();
  const double k1 = r["params"]["k1_uN_per_um"].get<double>();
  const double k2 = r["params"]["k2_uN_per_um3"].get<double>();
  const double se1 = r["se"]["k1_uN_per_um"].get<double>();
  const double se2 = r["se"]["k2_uN_per_um3"].get<double>();
  // Under constant speed m is not observable: reported as null with the reason.
  EXPECT_TRUE(r["params"]["m_uN_s2_per_um"].is_null());
  EXPECT_FALSE(r["notes"].empty());

  const double rate = 30.0;  // the tick (fine camera frame rate)
  const double dx = o.task.speed_um_s / 1000.0;
  const double sigma_raw = r["baseline_sigma_uN"].get<double>();
  const double df = 3.0 * sigma_raw / std::sqrt(o.task.baseline_s * 1000.0);
  const auto [k1x, k2x] = refit(run->samples, rate, dx, 0.0);
  const auto [k1f, k2f] = refit(run->samples, rate, 0.0, df);
  const auto [k10, k20] = refit(run->samples, rate, 0.0, 0.0);
  const double tol1 = 5.0 * se1 + std::abs(k1x - k10) + std::abs(k1f - k10);
  const double tol2 = 5.0 * se2 + std::abs(k2x - k20) + std::abs(k2f - k20);
  std::printf("k1 %.6g (se %.3g, dx %.3g, df %.3g)  k2 %.6g (se %.3g, dx %.3g, df %.3g)\n", k1, se1,
              std::abs(k1x - k10), std::abs(k1f - k10), k2, se2, std::abs(k2x - k20),
              std::abs(k2f - k20));
  EXPECT_NEAR(k1, o.embryo.k1_uN_per_um, tol1) << r.dump();
  EXPECT_NEAR(k2, o.embryo.k2_uN_per_um3, tol2) << r.dump();
  // And the tolerances are tight enough to mean something.
  EXPECT_LT(tol1, 0.01 * o.embryo.k1_uN_per_um);
  EXPECT_LT(tol2, 0.1 * o.embryo.k2_uN_per_um3);
  // The model reconstructs the measured force to about the per-tick noise.
  EXPECT_LT(r["force_rms_uN"].get<double>(), 0.5);
  EXPECT_GE(r["max_force_uN"].get<double>(), 0.9 * o.task.max_force_uN);
  // Back at the start.
  ASSERT_EQ(run->end_um.size(), run->start_um.size());
  for (std::size_t i = 0; i < run->start_um.size(); ++i) {
    EXPECT_NEAR(run->end_um[i], run->start_um[i], o.task.return_tolerance_um);
  }
}

TEST(EmbryoSim, CancelMidRunReturnsTheStageToItsStart) {
  EmbryoRigOptions o = fastOptions();
  // Baseline 0.5 s, 10 um of approach at 20 um/s (0.5 s): cancelled 1 s into the compression.
  o.cancel_after_s = 2.0;
  auto run = runEmbryoCompression(defaultConfig(), 2, o);
  ASSERT_TRUE(run) << run.error().toString();
  EXPECT_EQ(run->phase, TaskPhase::Cancelled) << run->message;
  EXPECT_TRUE(run->result.value("cancelled", false));
  EXPECT_GT(run->result["max_indentation_um"].get<double>(), 5.0);  // it was pressing
  ASSERT_EQ(run->end_um.size(), run->start_um.size());
  for (std::size_t i = 0; i < run->start_um.size(); ++i) {
    EXPECT_NEAR(run->end_um[i], run->start_um[i], o.task.return_tolerance_um);
  }
}

TEST(EmbryoSim, NoContactWithinTheTravelLimitFailsWithTheReason) {
  EmbryoRigOptions o = fastOptions();
  o.embryo_offset_um = 200.0;  // the membrane is 210 um away; the limit is 60 um
  auto run = runEmbryoCompression(defaultConfig(), 3, o);
  ASSERT_TRUE(run) << run.error().toString();
  EXPECT_EQ(run->phase, TaskPhase::Failed);
  EXPECT_NE(run->message.find("no contact within max_approach_um=60"), std::string::npos)
      << run->message;
}

TEST(EmbryoSim, AMaxForceAtTheSafetyStopIsRefused) {
  EmbryoRigOptions o = fastOptions();
  o.task.max_force_uN = 1600.0;  // the rig's stop: 80 % of the 2000 uN range
  auto run = runEmbryoCompression(defaultConfig(), 4, o);
  ASSERT_TRUE(run) << run.error().toString();
  EXPECT_EQ(run->phase, TaskPhase::Failed);
  EXPECT_NE(run->message.find("not below the safety stop"), std::string::npos) << run->message;
}

}  // namespace
}  // namespace umanip
