// SPDX-License-Identifier: GPL-3.0-or-later
#include <algorithm>
#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>

#include "core/control/ServoLaw.h"
#include "core/control/Trajectory.h"

namespace umanip {
namespace {

ImageJacobian diagJacobian(double k) {
  ImageJacobian j(2, 3);
  j << k, 0, 0, 0, k, 0;
  return j;
}

/// Ideal integrator plant with one frame of measurement latency; returns the error after n steps.
double simulate(const ServoLaw& law, double k_px_um, int n, bool predict,
                double* first_v = nullptr) {
  const double T = 1.0 / 30.0;
  Eigen::Vector2d s(0, 0), s_prev(0, 0);
  const Eigen::Vector2d target(50, 0);
  for (int i = 0; i < n; ++i) {
    ServoInput in;
    in.jacobian = diagJacobian(k_px_um);
    in.period_s = T;
    in.s_star_px = target;
    in.s_star_next_px = target;
    // The frame shows the position one period ago; prediction adds the motion since (exact here).
    in.s_px = predict ? s : s_prev;
    auto v = law.velocityUmS(in);
    EXPECT_TRUE(v);
    if (i == 0 && first_v) {
      *first_v = (*v)(0);
    }
    s_prev = s;
    s += T * (in.jacobian * *v);
  }
  return (s - target).norm();
}

TEST(ServoLaw, NamesRoundTripAndBadNamesAreRefused) {
  for (auto k : {ServoLawKind::Proportional, ServoLawKind::Optimal, ServoLawKind::Predictive}) {
    auto p = parseServoLaw(servoLawName(k));
    ASSERT_TRUE(p);
    EXPECT_EQ(*p, k);
  }
  auto bad = parseServoLaw("pid");
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message().find("controller=pid"), std::string::npos);
}

TEST(ServoLaw, ProportionalIsMinusLambdaPinvE) {
  ServoGains g;
  g.lambda_per_s = 2.0;
  auto law = makeServoLaw(ServoLawKind::Proportional, g);
  ASSERT_TRUE(law);
  ServoInput in;
  in.jacobian = diagJacobian(0.5);
  in.s_px = {10, 4};
  in.s_star_px = {0, 0};
  auto v = (*law)->velocityUmS(in);
  ASSERT_TRUE(v);
  EXPECT_NEAR((*v)(0), -2.0 * 10 / 0.5, 1e-9);
  EXPECT_NEAR((*v)(1), -2.0 * 4 / 0.5, 1e-9);
  EXPECT_NEAR((*v)(2), 0.0, 1e-12);
}

TEST(ServoLaw, OptimalMatchesClosedForm37WithTheControlAsADisplacementPerPeriod) {
  ServoGains g;  // thesis Q = diag(0.9, 0.9), L = diag(0.025, 0.05)
  auto law = makeServoLaw(ServoLawKind::Optimal, g);
  ASSERT_TRUE(law);
  ImageJacobian j(2, 2);
  j << 3.0, 0.0, 0.0, 3.0;
  ServoInput in;
  in.jacobian = j;
  in.period_s = 0.1;
  in.s_px = {10, 10};
  in.s_star_next_px = {0, 0};
  auto v = (*law)->velocityUmS(in);
  ASSERT_TRUE(v);
  // Scalar per axis, u = T v minimises q (e + j u)^2 + l u^2: u = -(j q) / (j^2 q + l) e.
  EXPECT_NEAR((*v)(0), -(3.0 * 0.9) / (9.0 * 0.9 + 0.025) * 10 / 0.1, 1e-9);
  EXPECT_NEAR((*v)(1), -(3.0 * 0.9) / (9.0 * 0.9 + 0.05) * 10 / 0.1, 1e-9);
}

TEST(ServoLaw, OptimalMinimisesCost36AndItsPerFrameGainDoesNotDependOnT) {
  ServoGains g;
  auto law = makeServoLaw(ServoLawKind::Optimal, g);
  ASSERT_TRUE(law);
  const double k = 0.258;  // px per um of the default fine camera at 1x
  for (double T : {1.0 / 30.0, 1.0 / 60.0}) {
    ServoInput in;
    in.jacobian = diagJacobian(k).leftCols(2);
    in.period_s = T;
    in.s_px = {50, -20};
    auto v = (*law)->velocityUmS(in);
    ASSERT_TRUE(v);
    // The fraction of the error removed in one period, s(k+1) - s* = (1 - g) e.
    const Eigen::Vector2d next = in.s_px + T * (in.jacobian * *v);
    EXPECT_NEAR(1.0 - next.x() / in.s_px.x(), 0.9 * k * k / (0.9 * k * k + 0.025), 1e-9);
    EXPECT_NEAR(1.0 - next.y() / in.s_px.y(), 0.9 * k * k / (0.9 * k * k + 0.05), 1e-9);
    // (3.6) with u = T v is minimal at the law's output: any perturbation costs more.
    auto cost = [&](const Eigen::Vector2d& u) {
      const Eigen::Vector2d e = in.s_px + in.jacobian * u;
      return 0.9 * e.squaredNorm() + 0.025 * u.x() * u.x() + 0.05 * u.y() * u.y();
    };
    const Eigen::Vector2d u = T * *v;
    for (const Eigen::Vector2d& d : {Eigen::Vector2d(1, 0), Eigen::Vector2d(0, -1)}) {
      EXPECT_LT(cost(u), cost(u + 0.5 * d));
      EXPECT_LT(cost(u), cost(u - 0.5 * d));
    }
  }
}

TEST(ServoLaw, PredictiveBrakesWithinTheAccelerationLimit) {
  ServoGains g;
  g.accel_um_s2 = 8000.0;
  g.v_max_um_s = {1500, 1500, 1500};
  auto law = makeServoLaw(ServoLawKind::Predictive, g);
  ASSERT_TRUE(law);
  // A rate-limited plant (the stage follows the command at most a T per period), measured
  // without latency: the law must stop without overshoot at 10000 um/s^2 of real acceleration.
  const double T = 1.0 / 30.0, k = 0.258, a_plant = 10000.0;
  double p = 0.0, vel = 0.0, max_p = 0.0;
  const double target_um = 50.0 / k;
  for (int i = 0; i < 60; ++i) {
    ServoInput in;
    in.jacobian = diagJacobian(k);
    in.period_s = T;
    in.s_px = {k * p, 0};
    in.s_star_px = in.s_star_next_px = {50, 0};
    in.v_now_um_s = Eigen::Vector3d(vel, 0, 0);
    auto v = (*law)->velocityUmS(in);
    ASSERT_TRUE(v);
    // Exact integration of the ramp towards the command at a_plant within the period.
    const int sub = 100;
    for (int s = 0; s < sub; ++s) {
      vel += std::clamp((*v)(0) - vel, -a_plant * T / sub, a_plant * T / sub);
      p += vel * T / sub;
    }
    max_p = std::max(max_p, p);
  }
  EXPECT_NEAR(p, target_um, 0.05);
  EXPECT_LT(max_p - target_um, 1.0 / k);  // less than one pixel of overshoot
}

TEST(ServoLaw, RampVelocityMovesAtMostAccelTimesDtPerAxis) {
  Eigen::VectorXd from(3), to(3);
  from << 0, 100, -50;
  to << 1000, 90, 50;
  const Eigen::VectorXd r = rampVelocity(from, to, 3000.0, 0.01);
  EXPECT_NEAR(r(0), 30.0, 1e-12);                    // ramping
  EXPECT_NEAR(r(1), 90.0, 1e-12);                    // reached
  EXPECT_NEAR(r(2), -20.0, 1e-12);                   // ramping
  EXPECT_EQ(rampVelocity(from, to, 0.0, 0.01), to);  // unknown rate: at once
}

/// A stage that ramps its reference velocity to each command at a_plant and whose position
/// follows the reference with a first-order lag, integrated in 1 ms steps; the law sees the exact
/// position each period (the latency is the prediction's business) and the modelled velocity, as
/// the servo task passes it. Returns the settling time (within 1 px to stay) and the overshoot.
struct StepResponse {
  double settle_s = -1, overshoot_um = 0, final_um = 0;
};
StepResponse rampPlantStep(const ServoLaw& law, double k, double target_um, double a_plant,
                           double lag_s) {
  const double T = 1.0 / 30.0;
  const int sub = 100;
  double ref = 0, vel = 0, pos = 0;
  Eigen::VectorXd model_v = Eigen::VectorXd::Zero(3), last = Eigen::VectorXd::Zero(3);
  StepResponse out;
  double last_outside = 0;
  for (int i = 0; i < 90; ++i) {
    ServoInput in;
    in.jacobian = diagJacobian(k);
    in.period_s = T;
    in.s_px = {k * pos, 0};
    in.s_star_px = in.s_star_next_px = {k * target_um, 0};
    model_v = rampVelocity(model_v, last, law.gains().stage_accel_um_s2, T);
    in.v_now_um_s = model_v;
    auto v = law.velocityUmS(in);
    EXPECT_TRUE(v);
    last = *v;
    for (int s = 0; s < sub; ++s) {
      vel += std::clamp((*v)(0) - vel, -a_plant * T / sub, a_plant * T / sub);
      ref += vel * T / sub;
      pos += (ref - pos) * (1.0 - std::exp(-(T / sub) / lag_s));
      out.overshoot_um = std::max(out.overshoot_um, pos - target_um);
      if (std::abs(pos - target_um) * k > 1.0) {
        last_outside = (i * sub + s + 1) * T / sub;
      }
    }
  }
  out.settle_s = last_outside;
  out.final_um = pos;
  return out;
}

TEST(ServoLaw, PredictiveWithTheStageModelStopsWithoutOvershootNearTheTimeOptimum) {
  // The default sim stage at the fine camera's 1x and 4x scales (px per um), a 50 px step.
  const double a_plant = 10000.0, lag = 0.005;
  for (double k : {0.258, 1.032}) {
    ServoGains g;
    g.stage_accel_um_s2 = a_plant;
    g.stage_lag_s = lag;
    g.accel_um_s2 = 0.95 * a_plant;
    g.v_max_um_s = {1500, 1500, 1500};
    auto law = makeServoLaw(ServoLawKind::Predictive, g);
    ASSERT_TRUE(law);
    const double target_um = 50.0 / k;
    const StepResponse r = rampPlantStep(**law, k, target_um, a_plant, lag);
    // The fastest a stage can stop at the target: bang-bang at a_plant; it enters the 1 px band
    // sqrt(2 band / a) before it stops; plus the lag. The law plans its braking at 95 % of
    // a_plant and switches only at frame times (30 Hz): allow 5 % and half a frame on top.
    const double band = 1.0 / k;
    const double ideal =
        2.0 * std::sqrt(target_um / a_plant) - std::sqrt(2.0 * band / a_plant) + lag;
    EXPECT_LE(r.settle_s, 1.05 * ideal + 0.5 / 30.0) << "k " << k << " ideal " << ideal;
    EXPECT_LT(r.overshoot_um * k, 0.1) << "k " << k;
    EXPECT_NEAR(r.final_um, target_um, 0.01 / k) << "k " << k;
    std::printf(
        "k %.3f px/um: settled in %.3f s (stop-at-target optimum %.3f s), overshoot %.3f px\n", k,
        r.settle_s, ideal, r.overshoot_um * k);
  }
}

TEST(ServoLaw, SaturationKeepsDirection) {
  Eigen::VectorXd v(3);
  v << 300, -150, 0;
  Eigen::VectorXd s = saturateVelocity(v, {100, 100, 100});
  EXPECT_NEAR(s(0), 100, 1e-12);
  EXPECT_NEAR(s(1), -50, 1e-12);
  ServoGains g;
  g.v_max_um_s = {100, 100, 100};
  auto law = makeServoLaw(ServoLawKind::Predictive, g);
  ASSERT_TRUE(law);
  double v0 = 0;
  simulate(**law, 0.3, 1, true, &v0);
  EXPECT_NEAR(v0, 100.0, 1e-9);
}

TEST(ServoLaw, PredictiveConvergesInFewFramesWithPrediction) {
  auto law = makeServoLaw(ServoLawKind::Predictive, ServoGains{});
  ASSERT_TRUE(law);
  EXPECT_LT(simulate(**law, 0.32, 8, true), 1.0);
  EXPECT_LT(simulate(**law, 0.32, 40, true), 1e-3);
}

TEST(ServoLaw, ThesisLawsConvergeOnAnIdealPlant) {
  auto p = makeServoLaw(ServoLawKind::Proportional, ServoGains{});
  ASSERT_TRUE(p);
  EXPECT_LT(simulate(**p, 0.32, 120, false), 0.1);
}

TEST(ServoLaw, OptimalWithThesisGainsSettlesIn20FramesAt1xOnAnIdealPlantWithOneFrameLatency) {
  // Our reading of (3.7) against the thesis's 0.80 s at 1x (table 5.1): a per-frame gain of 0.71
  // at the default fine camera's 1x scale and one frame of measurement latency, e(k+1) = e(k) -
  // g e(k-1), poles of modulus sqrt(g) = 0.84: a 50 px step is within 1 px after 20 frames
  // (0.67 s), not after 15. At 4x (g = 0.97, modulus 0.99) the same plant needs about 10 s.
  auto law = makeServoLaw(ServoLawKind::Optimal, ServoGains{});
  ASSERT_TRUE(law);
  // The last frame at which the error is above 1 px, over 400 frames (the error oscillates).
  auto settle_frames = [&](double k) {
    int last_out = 0;
    for (int n = 1; n <= 400; ++n) {
      if (simulate(**law, k, n, false) > 1.0) {
        last_out = n;
      }
    }
    return last_out;
  };
  EXPECT_EQ(settle_frames(0.258), 20);
  EXPECT_GT(settle_frames(1.032), 250);
}

TEST(ServoLaw, RefusesBadInput) {
  ServoGains g;
  g.gain_far = 1.5;
  auto law = makeServoLaw(ServoLawKind::Predictive, g);
  ASSERT_FALSE(law);
  EXPECT_NE(law.error().message().find("gain_far"), std::string::npos);
  ServoGains lag;
  lag.stage_lag_s = -0.001;
  auto bad_lag = makeServoLaw(ServoLawKind::Predictive, lag);
  ASSERT_FALSE(bad_lag);
  EXPECT_NE(bad_lag.error().message().find("stage_lag_s"), std::string::npos);
  auto ok = makeServoLaw(ServoLawKind::Predictive, ServoGains{});
  ServoInput in;
  in.jacobian = diagJacobian(0.3);
  in.period_s = 0.0;
  EXPECT_FALSE((*ok)->velocityUmS(in));
  in.period_s = 0.03;
  in.s_px.x() = std::nan("");
  EXPECT_FALSE((*ok)->velocityUmS(in));
}

TEST(Trajectory, PathsStartAtOriginAndVelocityIsTheDerivative) {
  for (auto kind : {PathKind::Circle, PathKind::Square, PathKind::Sine}) {
    TrajectorySpec s;
    s.kind = kind;
    s.origin_px = {100, 200};
    s.size_px = 30;
    s.period_s = 4;
    s.length_px = 60;
    auto t = Trajectory::create(s);
    ASSERT_TRUE(t) << pathKindName(kind);
    EXPECT_TRUE(t->positionPx(0).isApprox(s.origin_px, 1e-12)) << pathKindName(kind);
    for (double ts : {0.3, 1.3, 2.7, 3.6}) {
      const double h = 1e-6;
      Eigen::Vector2d fd = (t->positionPx(ts + h) - t->positionPx(ts - h)) / (2 * h);
      EXPECT_TRUE(fd.isApprox(t->velocityPxS(ts), 1e-5)) << pathKindName(kind) << " t=" << ts;
    }
  }
  TrajectorySpec bad;
  bad.kind = PathKind::Circle;
  bad.period_s = 0;
  auto b = Trajectory::create(bad);
  ASSERT_FALSE(b);
  EXPECT_NE(b.error().message().find("period_s"), std::string::npos);
  auto k = parsePathKind("zigzag");
  ASSERT_FALSE(k);
  EXPECT_NE(k.error().message().find("zigzag"), std::string::npos);
}

TEST(Trajectory, SquareVisitsItsCorners) {
  TrajectorySpec s;
  s.kind = PathKind::Square;
  s.size_px = 40;
  s.period_s = 8;
  auto t = Trajectory::create(s);
  ASSERT_TRUE(t);
  EXPECT_TRUE(t->positionPx(2).isApprox(Eigen::Vector2d(40, 0)));
  EXPECT_TRUE(t->positionPx(4).isApprox(Eigen::Vector2d(40, 40)));
  EXPECT_TRUE(t->positionPx(6).isApprox(Eigen::Vector2d(0, 40)));
}

}  // namespace
}  // namespace umanip
