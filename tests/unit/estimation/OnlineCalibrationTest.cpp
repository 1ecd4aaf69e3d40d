// SPDX-License-Identifier: GPL-3.0-or-later
// core/estimation/OnlineCalibration: a synthetic weak-perspective camera (written out here, not
// from the simulator or core/calibration's model) observed along a circle of the sample stage;
// the estimator recovers P, the decomposition M, the angles and (tx, ty), a zoom step is tracked in
// the number of updates lambda_moving predicts, and bad input is refused.
#include <cmath>
#include <random>

#include <Eigen/Geometry>
#include <gtest/gtest.h>

#include "core/estimation/OnlineCalibration.h"

namespace umanip::est {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;

struct Camera {
  double M = 1.08;
  double pixel_um = 4.65;
  double alpha_deg = 2.4, beta_deg = 0.9, gamma_deg = -1.3;
  double tx_um = -12.0, ty_um = 8.0;
  double cx = 511.5, cy = 383.5;
  /// The stage position under the world origin: the stage frame is the world frame shifted, as
  /// for the sample stage (its encoders read about 7500 um at the image centre).
  Eigen::Vector3d stage_origin_um{7450.0, 7420.0, 0.0};

  Eigen::Matrix3d R() const {
    return (Eigen::AngleAxisd(alpha_deg * kDeg, Eigen::Vector3d::UnitZ()) *
            Eigen::AngleAxisd(beta_deg * kDeg, Eigen::Vector3d::UnitY()) *
            Eigen::AngleAxisd(gamma_deg * kDeg, Eigen::Vector3d::UnitX()))
        .toRotationMatrix();
  }
  /// Where a point given in STAGE coordinates appears (px).
  Eigen::Vector2d project(const Eigen::Vector3d& stage_um) const {
    const Eigen::Vector3d p = stage_um - stage_origin_um;
    const Eigen::Matrix3d r = R();
    const double s = M / pixel_um;
    return {cx + s * (r.row(0).dot(p) + tx_um), cy + s * (r.row(1).dot(p) + ty_um)};
  }
  /// (tx, ty) of the stage frame's origin: t - R[0:2, :] stage_origin.
  Eigen::Vector2d stageT() const {
    return Eigen::Vector2d(tx_um, ty_um) - R().topRows<2>() * stage_origin_um;
  }
};

/// The k-th point of a circle of the stage (per_rev samples a turn: 2 s at 30 Hz), at height z.
Eigen::Vector3d circle(int k, double z = 35.0, double radius = 250.0, int per_rev = 60) {
  const double a = 2 * kPi * k / per_rev;
  return {7500.0 + radius * std::cos(a), 7400.0 + radius * std::sin(a), z};
}

/// The decomposition (4.39) gives back the camera: M, the three angles and the stage frame's
/// (tx, ty).
void expectCamera(const ProjectionDecomposition& d, const Camera& cam) {
  EXPECT_NEAR(d.M, cam.M, 1e-8);
  EXPECT_NEAR(d.alpha_deg, cam.alpha_deg, 1e-6);
  EXPECT_NEAR(d.beta_deg, cam.beta_deg, 1e-6);
  EXPECT_NEAR(d.gamma_deg, cam.gamma_deg, 1e-6);
  EXPECT_NEAR(d.tx_um, cam.stageT().x(), 1e-6);
  EXPECT_NEAR(d.ty_um, cam.stageT().y(), 1e-6);
}

OnlineCalibrationOptions options(const Camera& c) {
  OnlineCalibrationOptions o;
  o.pixel_um = c.pixel_um;
  o.cx_px = c.cx;
  o.cy_px = c.cy;
  return o;
}

TEST(OnlineCalibration, RecoversThePlanarProjectionAndItsDecomposition) {
  const Camera cam;
  OnlineCalibrationOptions o = options(cam);
  o.prior_R = Eigen::Matrix3d(Eigen::AngleAxisd(0.5 * kDeg, Eigen::Vector3d::UnitY()) *
                              Eigen::AngleAxisd(-0.5 * kDeg, Eigen::Vector3d::UnitX()));
  auto oc = OnlineCalibration::create(o);
  ASSERT_TRUE(oc) << oc.error().toString();
  for (int k = 0; k < 60; ++k) {
    auto s = oc->update(circle(k), cam.project(circle(k)));
    ASSERT_TRUE(s) << s.error().toString();
  }
  // Every correspondence on the circle's plane is reproduced.
  for (int k = 0; k < 60; k += 7) {
    EXPECT_LT((oc->predictPx(circle(k)) - cam.project(circle(k))).norm(), 1e-6);
  }
  const Eigen::Matrix<double, 2, 4> P = oc->projection();
  const Eigen::Matrix3d R = cam.R();
  EXPECT_LT((P.leftCols<2>() - cam.M / cam.pixel_um * R.topLeftCorner<2, 2>()).norm(), 1e-9);
  auto d = oc->decompose();
  ASSERT_TRUE(d) << d.error().toString();
  EXPECT_FALSE(d->z_observed);
  EXPECT_NEAR(d->z_spread_um, 0.0, 1e-6);
  expectCamera(*d, cam);
}

// A stage with play (issue 11): the slide that carries the sphere lags the encoders by b / 2 along
// the direction each axis last moved. On a circle of radius r the thesis's P then turns by about
// b / 2r; with the play's columns P is the slide's and the play itself is recovered, exactly.
TEST(OnlineCalibration, TheStagesPlayIsEstimatedWithTheProjection) {
  const Camera cam;
  const Eigen::Vector3d play(2.0, 1.2, 0.0);
  const double radius = 100.0;
  auto run = [&](int play_axes) {
    OnlineCalibrationOptions o = options(cam);
    o.play_axes = play_axes;
    auto oc = OnlineCalibration::create(o);
    EXPECT_TRUE(oc) << oc.error().toString();
    AxisDirections dirs;
    for (int k = 0; k < 180; ++k) {
      const Eigen::Vector3d enc = circle(k, 35.0, radius);
      const Eigen::Vector3d d = dirs.update(enc, 2);
      const Eigen::Vector3d slide = enc - 0.5 * play.cwiseProduct(d);
      EXPECT_TRUE(oc->update(enc, cam.project(slide), d));
      if (k >= 90 && play_axes > 0) {  // from the second turn on, every step is predicted
        EXPECT_LT((oc->predictPx(enc, d) - cam.project(slide)).norm(), 1e-6) << k;
      }
    }
    return std::move(*oc);
  };
  const OnlineCalibration with = run(2);
  auto d = with.decompose();
  ASSERT_TRUE(d) << d.error().toString();
  // The play's columns start at a zero prior of weight delta: a bias of that order remains.
  EXPECT_NEAR(d->M, cam.M, 1e-7);
  EXPECT_NEAR(d->alpha_deg, cam.alpha_deg, 1e-4);
  EXPECT_NEAR(d->beta_deg, cam.beta_deg, 1e-4);
  EXPECT_NEAR(d->gamma_deg, cam.gamma_deg, 1e-4);
  EXPECT_NEAR(d->tx_um, cam.stageT().x(), 1e-3);
  EXPECT_NEAR(d->ty_um, cam.stageT().y(), 1e-3);
  ASSERT_EQ(with.playUm().size(), 2);
  EXPECT_NEAR(with.playUm()(0), play.x(), 1e-4);
  EXPECT_NEAR(with.playUm()(1), play.y(), 1e-4);
  // Without them, the play shows as a rotation of the order of b / 2r.
  const OnlineCalibration without = run(0);
  auto d0 = without.decompose();
  ASSERT_TRUE(d0);
  EXPECT_GT(std::abs(d0->alpha_deg - cam.alpha_deg), 0.1 * 0.5 * 1.2 / radius * 180.0 / kPi);
  EXPECT_EQ(without.playUm().size(), 0);
}

TEST(OnlineCalibration, AxisDirectionsFollowReversalsBeyondTheThreshold) {
  AxisDirections dirs(0.05);
  EXPECT_EQ(dirs.update({0, 0, 0}, 2), Eigen::Vector3d::Zero());
  EXPECT_EQ(dirs.update({0.03, -0.2, 5}, 2), Eigen::Vector3d(0, -1, 0));  // z is not tracked
  EXPECT_EQ(dirs.update({0.1, -0.3, 5}, 2), Eigen::Vector3d(1, -1, 0));
  EXPECT_EQ(dirs.update({0.07, -0.27, 5}, 2), Eigen::Vector3d(1, -1, 0));  // back 0.03: no
  EXPECT_EQ(dirs.update({0.04, -0.2, 5}, 2), Eigen::Vector3d(-1, 1, 0));   // back 0.06, 0.1
}

TEST(OnlineCalibration, WithMotionInZTheFullRowsAreUsedAndTheTiltSignIsObserved) {
  Camera cam;
  cam.beta_deg = -3.0;
  cam.gamma_deg = 2.0;
  OnlineCalibrationOptions o = options(cam);
  o.delta_z = 1e-6;
  auto oc = OnlineCalibration::create(o);
  ASSERT_TRUE(oc);
  for (int k = 0; k < 120; ++k) {
    const Eigen::Vector3d p = circle(k, 35.0 + 60.0 * std::sin(2 * kPi * k / 45.0));
    ASSERT_TRUE(oc->update(p, cam.project(p)));
  }
  auto d = oc->decompose();
  ASSERT_TRUE(d) << d.error().toString();
  EXPECT_TRUE(d->z_observed);
  expectCamera(*d, cam);
}

TEST(OnlineCalibration, PlanarMotionKeepsTheZColumnAtItsPrior) {
  const Camera cam;
  OnlineCalibrationOptions o = options(cam);
  o.prior_P(0, 2) = 0.01;
  o.prior_P(1, 2) = -0.02;
  auto oc = OnlineCalibration::create(o);
  ASSERT_TRUE(oc);
  for (int k = 0; k < 300; ++k) {
    ASSERT_TRUE(oc->update(circle(k), cam.project(circle(k))));
  }
  EXPECT_NEAR(oc->projection()(0, 2), 0.01, 1e-9);
  EXPECT_NEAR(oc->projection()(1, 2), -0.02, 1e-9);
  auto d = oc->decompose();
  ASSERT_TRUE(d);
  EXPECT_NEAR(d->M, cam.M, 1e-8);
}

// A zoom step (M 1.08 -> 1.44, thesis 0.9x -> 1.2x) at update 50 with the zoom signalled as moving
// for that update: the estimate forgets at lambda_moving while the motor turns and hold_updates
// after. After k such updates the old data (a memory of W_old = (1 - lambda^50) / (1 - lambda)
// samples) hold the share rho_k = l^k W_old / (l^k W_old + (1 - l^k) / (1 - l)), l =
// lambda_moving, of the weight, and the relative M error is about rho_k times the step (0.25):
// the first k with 0.25 rho_k <= 1 % is the predicted convergence (9 at 0.55 after 0.95). The
// circle's excitation is not stationary over so short a memory (a few samples), so the stage turns
// 30 degrees a sample here (the estimate then sees about a quarter turn), and two updates of slack
// either way.
TEST(OnlineCalibration, TracksAZoomStepInTheStepsLambdaPredicts) {
  Camera cam;
  OnlineCalibrationOptions o = options(cam);
  o.lambda = 0.95;
  o.lambda_moving = 0.55;
  o.hold_updates = 20;
  auto oc = OnlineCalibration::create(o);
  ASSERT_TRUE(oc);
  for (int k = 0; k < 50; ++k) {
    ASSERT_TRUE(oc->update(circle(k, 35.0, 250.0, 12), cam.project(circle(k, 35.0, 250.0, 12))));
  }
  const double m_old = cam.M;
  cam.M = 1.44;
  const double rel_step = std::abs(cam.M - m_old) / cam.M;
  const double w_old = (1.0 - std::pow(o.lambda, 50)) / (1.0 - o.lambda);
  const double l = o.lambda_moving;
  int k_pred = 1;
  for (;; ++k_pred) {
    const double old_w = std::pow(l, k_pred) * w_old;
    if (rel_step * old_w / (old_w + (1.0 - std::pow(l, k_pred)) / (1.0 - l)) <= 0.01) {
      break;
    }
  }
  ASSERT_EQ(k_pred, 9);
  int converged_at = -1;
  for (int k = 50; k < 80; ++k) {
    oc->setZoomMoving(k == 50);
    auto s = oc->update(circle(k, 35.0, 250.0, 12), cam.project(circle(k, 35.0, 250.0, 12)));
    ASSERT_TRUE(s);
    EXPECT_DOUBLE_EQ(s->lambda, k <= 70 ? 0.55 : 0.95) << k;
    auto d = oc->decompose();
    ASSERT_TRUE(d);
    const bool within = std::abs(d->M - cam.M) / cam.M <= 0.01;
    if (within && converged_at < 0) {
      converged_at = k - 50 + 1;
    }
    if (!within) {
      converged_at = -1;
    }
  }
  ASSERT_GT(converged_at, 0);
  EXPECT_LE(converged_at, k_pred + 2);
  EXPECT_GE(converged_at, k_pred - 2);
  auto d = oc->decompose();
  EXPECT_NEAR(d->M, cam.M, 1e-3);
  // Noise-free data: the prediction error (4.26) vanishes once converged.
  auto s = oc->update(circle(80, 35.0, 250.0, 12), cam.project(circle(80, 35.0, 250.0, 12)));
  ASSERT_TRUE(s);
  EXPECT_LT(s->prediction_error_px, 1e-3);
}

TEST(OnlineCalibration, NoisyDetectionsGiveAPredictionErrorAtTheNoiseLevel) {
  const Camera cam;
  auto oc = OnlineCalibration::create(options(cam));
  ASSERT_TRUE(oc);
  std::mt19937_64 rng(3);
  std::normal_distribution<double> noise(0.0, 0.05);
  double sum = 0.0;
  for (int k = 0; k < 200; ++k) {
    const Eigen::Vector2d z = cam.project(circle(k)) + Eigen::Vector2d(noise(rng), noise(rng));
    auto s = oc->update(circle(k), z);
    ASSERT_TRUE(s);
    if (k >= 170) {
      sum += s->prediction_error_px;
    }
  }
  EXPECT_LT(sum / 30.0, 0.12);  // |2-D N(0, 0.05^2)| has mean 0.063 px, plus the estimate's own
  auto d = oc->decompose();
  ASSERT_TRUE(d);
  EXPECT_NEAR(d->M, cam.M, 0.005 * cam.M);
  EXPECT_NEAR(d->alpha_deg, cam.alpha_deg, 0.1);
}

TEST(OnlineCalibration, RefusesBadInput) {
  {
    OnlineCalibrationOptions o = options(Camera{});
    o.play_axes = 4;
    auto oc = OnlineCalibration::create(o);
    ASSERT_FALSE(oc);
    EXPECT_NE(oc.error().message().find("play_axes=4"), std::string::npos);
  }
  const Camera cam;
  OnlineCalibrationOptions o = options(cam);
  o.pixel_um = 0.0;
  auto bad = OnlineCalibration::create(o);
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message().find("pixel_um=0"), std::string::npos);
  o = options(cam);
  o.lambda_moving = 0.0;
  bad = OnlineCalibration::create(o);
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.error().message().find("lambda_moving=0"), std::string::npos);
  o = options(cam);
  o.delta_z = -1.0;
  EXPECT_FALSE(OnlineCalibration::create(o));
  o = options(cam);
  o.hold_updates = -1;
  EXPECT_FALSE(OnlineCalibration::create(o));

  auto oc = OnlineCalibration::create(options(cam));
  ASSERT_TRUE(oc);
  EXPECT_FALSE(oc->decompose());  // no sample yet
  auto e = oc->update({7500.0, std::nan(""), 0.0}, {10.0, 10.0});
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("world_y_um=nan"), std::string::npos) << e.error().message();
  e = oc->update({7500.0, 7500.0, 0.0}, {10.0, INFINITY});
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("v_px=inf"), std::string::npos) << e.error().message();
  EXPECT_EQ(oc->updates(), 0);
  EXPECT_EQ(oc->rls(), nullptr);
}

}  // namespace
}  // namespace umanip::est
