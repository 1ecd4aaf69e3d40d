// SPDX-License-Identifier: GPL-3.0-or-later
// core/estimation/MembraneVariants: the four fits of thesis 5.2.3 recover known parameters from a
// prescribed noise-free compression cycle with an exact answer.
//
// The cycle is the thesis's trapezoid: constant speed in, the same speed out, sampled at 30 Hz.
// A piecewise-linear x is differentiated exactly by the Savitzky-Golay windows (order 2) away from
// the reversal, which the fit leaves out, so a fit whose model holds on its samples recovers the
// parameters to rounding: tolerances are 1e-6 relative. Where a variant's model does not hold
// (split on a cycle whose unloading has damping), the test says what it must get wrong. The offset
// variant searches (A, alpha) on a grid refined by halving: its answer is exact to the search's
// resolution, which the tolerance states.
#include <algorithm>
#include <cmath>
#include <numbers>
#include <vector>

#include <gtest/gtest.h>

#include "core/estimation/MembraneVariants.h"

namespace umanip::est {
namespace {

constexpr double kRate = 30.0;
constexpr double kSpeed = 5.0;   // um/s
constexpr double kLoadS = 20.0;  // s of loading: x up to 100 um
const MembraneParams kTruth{0.0, 1.2, 5.9, 4e-5};

/// The trapezoid x*(t), its force with damping on the loading and (damped_unloading) the
/// unloading, and x = x* + A (1 - e^(-alpha t)) as the encoders would see a drifting membrane.
CycleSeries cycle(bool damped_unloading, double A = 0.0, double alpha = 0.0) {
  CycleSeries c;
  c.rate_hz = kRate;
  const int n = static_cast<int>(2 * kLoadS * kRate);
  const int rev = static_cast<int>(kLoadS * kRate);
  const int guard = LocalPolyOptions{}.half_window + 1;
  for (int i = 0; i <= n; ++i) {
    const double t = i / kRate;
    const bool loading = i < rev;
    const double xs = i <= rev ? kSpeed * t : kSpeed * (2 * kLoadS - t);
    const double v = i < rev ? kSpeed : (i == rev ? 0.0 : -kSpeed);
    const double b = loading || damped_unloading ? kTruth.b_uN_s_per_um : 0.0;
    // The membrane pushes and never pulls: where the damping outweighs the stiffness near the
    // unloading's end, it has let go of the probe (force 0).
    const double f =
        xs > 0.0
            ? std::max(0.0, b * v + kTruth.k1_uN_per_um * xs + kTruth.k2_uN_per_um3 * xs * xs * xs)
            : 0.0;
    c.t_s.push_back(t);
    c.x_um.push_back(xs + A * (1.0 - std::exp(-alpha * t)));
    c.force_uN.push_back(f);
    c.loading.push_back(loading);
    const bool ok = xs > 0.5 && std::abs(i - rev) > guard;
    c.fit.push_back(ok);
    c.scored.push_back(ok);
  }
  return c;
}

void expectTruth(const VariantFit& f, double rel) {
  EXPECT_NEAR(f.params.b_uN_s_per_um, kTruth.b_uN_s_per_um, rel * kTruth.b_uN_s_per_um);
  EXPECT_NEAR(f.params.k1_uN_per_um, kTruth.k1_uN_per_um, rel * kTruth.k1_uN_per_um);
  EXPECT_NEAR(f.params.k2_uN_per_um3, kTruth.k2_uN_per_um3, rel * kTruth.k2_uN_per_um3);
  EXPECT_FALSE(f.observable[0]) << "constant speed: m unobservable";
}

TEST(MembraneVariants, FullRecoversTheParametersOfADampedCycleExactly) {
  auto f = fitMembraneVariant(cycle(true), MembraneVariant::Full);
  ASSERT_TRUE(f) << f.error().toString();
  expectTruth(*f, 1e-6);
  EXPECT_LT(f->force_error_pct, 1e-6);
}

TEST(MembraneVariants, LoadingFitsTheLoadingAndReconstructsTheUnloadingWithoutDamping) {
  auto f = fitMembraneVariant(cycle(false), MembraneVariant::Loading);
  ASSERT_TRUE(f) << f.error().toString();
  expectTruth(*f, 1e-6);
  EXPECT_LT(f->force_error_pct, 1e-6);  // the unloading truly has b = 0 here
  // On a damped unloading the same fit misses the unloading by b v exactly.
  const CycleSeries c = cycle(true);
  auto g = fitMembraneVariant(c, MembraneVariant::Loading);
  ASSERT_TRUE(g) << g.error().toString();
  expectTruth(*g, 1e-6);
  for (std::size_t i = 0; i < c.x_um.size(); ++i) {
    if (c.scored[i] && !c.loading[i] && c.force_uN[i] > 0.0) {
      EXPECT_NEAR(c.force_uN[i] - g->predicted_uN[i], -kTruth.b_uN_s_per_um * kSpeed, 1e-6);
    }
  }
}

TEST(MembraneVariants, SplitRecoversStiffnessFromTheUnloadingAndDampingFromTheLoading) {
  auto f = fitMembraneVariant(cycle(false), MembraneVariant::Split);
  ASSERT_TRUE(f) << f.error().toString();
  expectTruth(*f, 1e-6);
  EXPECT_TRUE(f->observable[1]);
  EXPECT_LT(f->force_error_pct, 1e-6);
}

TEST(MembraneVariants, OffsetRecoversTheMembranesDriftAndTheParameters) {
  const double A = 20.0, alpha = 0.1;
  const CycleSeries c = cycle(true, A, alpha);
  // Without the correction the thesis's full fit is wrong by far more than the noise-free data
  // allow (ours' full takes a set that follows the largest indentation, close to this drift).
  MembraneFitOptions thesis;
  thesis.relaxation_aware = false;
  auto plain = fitMembraneVariant(c, MembraneVariant::Full, thesis);
  ASSERT_TRUE(plain) << plain.error().toString();
  EXPECT_GT(plain->force_error_pct, 1.0);
  auto f = fitMembraneVariant(c, MembraneVariant::Offset);
  ASSERT_TRUE(f) << f.error().toString();
  // Search resolution: A on a 12-step grid of [0, x_max / 2] halved 10 times (< 0.005 um), alpha
  // on a log grid of 1000:1 in 12 steps halved 10 times (< 0.06 %); 1e-3 relative holds both.
  EXPECT_NEAR(f->offset_um, A, 1e-3 * A);
  EXPECT_NEAR(f->offset_rate_per_s, alpha, 1e-3 * alpha);
  expectTruth(*f, 1e-3);
  EXPECT_LT(f->force_error_pct, 0.05);
}

// Ours on a membrane that is not (4.40): a standard linear solid's relaxing branch (kr, tau). The
// branch's force for the
// trapezoid is exact (q' = kr x' - q / tau, x piecewise linear); the fit finds tau by search, so
// tau, kr and the parameters are exact to the search's resolution (a golden section to 0.2 % in
// tau). The thesis's (4.40) alone cannot fit it.
TEST(MembraneVariants, OursFitsARelaxingMembrane) {
  CycleSeries c = cycle(true);
  const double kr = 0.3, tau = 4.0;
  const double tr = kLoadS;
  const double q_rev = kr * tau * kSpeed * (1.0 - std::exp(-tr / tau));
  for (std::size_t i = 0; i < c.t_s.size(); ++i) {
    const double t = c.t_s[i];
    const double q = t <= tr ? kr * tau * kSpeed * (1.0 - std::exp(-t / tau))
                             : q_rev * std::exp(-(t - tr) / tau) -
                                   kr * tau * kSpeed * (1.0 - std::exp(-(t - tr) / tau));
    if (c.force_uN[i] > 0.0) {
      c.force_uN[i] = std::max(0.0, c.force_uN[i] + q);
    }
  }
  auto f = fitMembraneVariant(c, MembraneVariant::Full);
  ASSERT_TRUE(f) << f.error().toString();
  EXPECT_NEAR(f->relax_tau_s, tau, 0.01 * tau);
  EXPECT_NEAR(f->relax_k_uN_per_um, kr, 0.01 * kr);
  expectTruth(*f, 0.01);
  EXPECT_LT(f->force_error_pct, 0.01);
  MembraneFitOptions thesis;
  thesis.relaxation_aware = false;
  auto g = fitMembraneVariant(c, MembraneVariant::Full, thesis);
  ASSERT_TRUE(g) << g.error().toString();
  EXPECT_EQ(g->relax_k_uN_per_um, 0.0);
  EXPECT_GT(g->force_error_pct, 10.0 * f->force_error_pct);
  // The relaxation soaks into b when it is not fitted: b + about kr tau.
  EXPECT_GT(g->params.b_uN_s_per_um, kTruth.b_uN_s_per_um + 0.3 * kr * tau);
}

// On (4.40) itself the extra terms are fitted as zero.
TEST(MembraneVariants, OursFindsNoRelaxationWhereThereIsNone) {
  auto f = fitMembraneVariant(cycle(true), MembraneVariant::Full);
  ASSERT_TRUE(f) << f.error().toString();
  EXPECT_NEAR(f->relax_k_uN_per_um, 0.0, 1e-6);
}

/// The trapezoid on a membrane with a permanent set that follows the largest indentation, as the
/// simulator's (devices/sim EmbryoSpec::set_fraction): x_e = x - s max x, F = b x_e' + k1 x_e +
/// k2 x_e^3 where that is positive, else 0 (the membrane pushes, never pulls): the unloading's
/// last rows read 0 while the encoders still count an indentation.
CycleSeries setCycle(double s) {
  CycleSeries c = cycle(true);
  double peak = 0.0;
  for (std::size_t i = 0; i < c.x_um.size(); ++i) {
    const double x = c.x_um[i];
    peak = std::max(peak, x);
    const double xe = x - s * peak;
    const double v = c.loading[i] ? (1.0 - s) * kSpeed : -kSpeed;
    const double f =
        kTruth.b_uN_s_per_um * v + kTruth.k1_uN_per_um * xe + kTruth.k2_uN_per_um3 * xe * xe * xe;
    c.force_uN[i] = xe > 0.0 ? std::max(0.0, f) : 0.0;
  }
  return c;
}

// Ours takes the set (x* = x - s max x, s by the residual) and leaves the rows where the membrane
// let go of the probe out of its fit; the rows stay scored for both methods (x > 0 by the
// encoders), where ours' model reads 0 (x* <= 0, or its force below 0). s is found by a golden
// section to 0.05 * 0.618^12 (< 2e-4); the parameters follow to 1e-3.
TEST(MembraneVariants, OursFitsASetThatFollowsTheLargestIndentationAndLeavesTheReleasedRows) {
  const double s = 0.1;
  const CycleSeries c = setCycle(s);
  int released = 0;
  for (std::size_t i = 0; i < c.x_um.size(); ++i) {
    released += c.scored[i] && c.force_uN[i] == 0.0 ? 1 : 0;
  }
  ASSERT_GT(released, 50) << "the cycle must have rows where the membrane let go";
  auto f = fitMembraneVariant(c, MembraneVariant::Full);
  ASSERT_TRUE(f) << f.error().toString();
  EXPECT_NEAR(f->set_fraction, s, 2e-4);
  expectTruth(*f, 1e-3);
  EXPECT_LT(f->force_error_pct, 0.05);
  MembraneFitOptions thesis;
  thesis.relaxation_aware = false;
  auto g = fitMembraneVariant(c, MembraneVariant::Full, thesis);
  ASSERT_TRUE(g) << g.error().toString();
  EXPECT_GT(g->force_error_pct, 20.0 * f->force_error_pct);
  // Split: the unloading on x* as well.
  auto sp = fitMembraneVariant(c, MembraneVariant::Split);
  ASSERT_TRUE(sp) << sp.error().toString();
  EXPECT_NEAR(sp->set_fraction, s, 2e-4);
  auto spt = fitMembraneVariant(c, MembraneVariant::Split, thesis);
  ASSERT_TRUE(spt) << spt.error().toString();
  EXPECT_GT(spt->force_error_pct, 20.0 * sp->force_error_pct);
}

// Loading only never sees the set; ours reconstructs the unloading on (x - s max x) / (1 - s)
// with s where the membrane let go of the probe (its loading's model, b included, equal to the
// force there, solved by bisection): exact here. The reconstruction keeps the variant's b = 0 on
// the unloading, so it misses the unloading by b v where the membrane presses, as on (4.40).
TEST(MembraneVariants, OursLoadingTakesTheSetWhereTheMembraneLetGo) {
  const double s = 0.1;
  const CycleSeries c = setCycle(s);
  auto f = fitMembraneVariant(c, MembraneVariant::Loading);
  ASSERT_TRUE(f) << f.error().toString();
  EXPECT_NEAR(f->set_fraction, s, 1e-6);
  expectTruth(*f, 1e-6);  // reported on x - s max x: the membrane's own
  double xmax = 0.0;
  for (double x : c.x_um) {
    xmax = std::max(xmax, x);
  }
  for (std::size_t i = 0; i < c.x_um.size(); ++i) {
    const double xe = c.x_um[i] - s * xmax;
    if (c.scored[i] && !c.loading[i] && c.force_uN[i] > 0.0 &&
        kTruth.k1_uN_per_um * xe > 2.0 * kTruth.b_uN_s_per_um * kSpeed) {
      EXPECT_NEAR(c.force_uN[i] - f->predicted_uN[i], -kTruth.b_uN_s_per_um * kSpeed, 1e-4) << i;
    }
  }
  MembraneFitOptions thesis;
  thesis.relaxation_aware = false;
  auto g = fitMembraneVariant(c, MembraneVariant::Loading, thesis);
  ASSERT_TRUE(g) << g.error().toString();
  EXPECT_GT(g->force_error_pct, 5.0 * f->force_error_pct);
}

// The bench's vibration moves the probe against the membrane at a fixed frequency, which the
// encoders do not see and the force does; a rounded tip's onset leaves the force short by a
// constant in contact. Ours finds the line (the periodogram's peak, refined) and the constant;
// the noise-free cycle then fits to rounding of the line's frequency search.
TEST(MembraneVariants, OursTakesTheBenchsVibrationAndTheOnsetsConstant) {
  CycleSeries c = cycle(true);
  const double f_hz = 7.3, amp = 2.0, onset = -3.0;
  for (std::size_t i = 0; i < c.x_um.size(); ++i) {
    if (c.force_uN[i] > 0.0) {
      c.force_uN[i] =
          std::max(0.0, c.force_uN[i] + onset +
                            amp * std::sin(2.0 * std::numbers::pi * f_hz * c.t_s[i] + 0.4));
    }
  }
  auto f = fitMembraneVariant(c, MembraneVariant::Full);
  ASSERT_TRUE(f) << f.error().toString();
  EXPECT_NEAR(f->vibration_hz, f_hz, 1e-4);
  EXPECT_NEAR(f->vibration_uN, amp, 1e-3 * amp);
  EXPECT_NEAR(f->onset_uN, onset, 1e-2);
  expectTruth(*f, 1e-3);
  EXPECT_LT(f->force_error_pct, 0.01);
  MembraneFitOptions thesis;
  thesis.relaxation_aware = false;
  auto g = fitMembraneVariant(c, MembraneVariant::Full, thesis);
  ASSERT_TRUE(g) << g.error().toString();
  EXPECT_GT(g->force_error_pct, 10.0 * f->force_error_pct);
  // Where there is no line, none is taken.
  auto h = fitMembraneVariant(cycle(true), MembraneVariant::Full);
  ASSERT_TRUE(h) << h.error().toString();
  EXPECT_EQ(h->vibration_uN, 0.0);
}

TEST(MembraneVariants, BadInputIsRefusedWithTheProblemNamed) {
  auto v = parseMembraneVariant("both");
  ASSERT_FALSE(v);
  EXPECT_NE(v.error().message().find("variant='both'"), std::string::npos);
  CycleSeries c = cycle(true);
  c.loading.pop_back();
  auto f = fitMembraneVariant(c, MembraneVariant::Full);
  ASSERT_FALSE(f);
  EXPECT_NE(f.error().message().find("differ in length"), std::string::npos);
  CycleSeries u = cycle(true);
  for (std::size_t i = 0; i < u.loading.size(); ++i) {
    u.loading[i] = true;  // no unloading to fit
  }
  auto s = fitMembraneVariant(u, MembraneVariant::Split);
  ASSERT_FALSE(s);
  EXPECT_NE(s.error().message().find("split variant: the unloading"), std::string::npos)
      << s.error().message();
}

}  // namespace
}  // namespace umanip::est
