// SPDX-License-Identifier: GPL-3.0-or-later
// core/estimation/ZoomScale: the magnification-ratio RLS the engine's online recalibration runs,
// on synthetic signals written out here (a homothety about the image centre, u - o = k (J0 p + b0 -
// o)): the anchoring, the forgetting while the zoom turns against the closed-form weighted least
// squares it must equal, the convergence rule after a zoom stop, the standard deviation it reports
// against the spread over noise seeds, a tool at the image centre (no lever), the refinement of
// the full model on the tool's travel after a zoom, and bad input.
#include <cmath>
#include <random>
#include <vector>

#include <Eigen/LU>
#include <gtest/gtest.h>

#include "core/estimation/ZoomScale.h"

namespace umanip::est {
namespace {

struct Synthetic {
  Eigen::Matrix<double, 2, 3> j0;
  Eigen::Vector2d b0{-3450.0, 2210.0};  ///< the tool's image offset (px) at the reference zoom
  Eigen::Vector2d o{511.5, 383.5};
  Synthetic() {
    // 1.2 px/um turned by 2 degrees, a small z column (a tilt).
    const double c = std::cos(0.035), s = std::sin(0.035);
    j0 << 1.2 * c, -1.2 * s, 0.01, 1.2 * s, 1.2 * c, -0.02;
  }
  Eigen::Vector2d image(const Eigen::Vector3d& p, double k) const {
    return o + k * (j0 * p + b0 - o);
  }
};

ZoomScaleEstimator make(const ZoomScaleOptions& o = {}) {
  auto e = ZoomScaleEstimator::create(o);
  EXPECT_TRUE(e) << e.status().toString();
  return std::move(*e);
}

/// The tool parked where its image is lever px right of the centre (p such that J0 p + b0 = o + d).
Eigen::Vector3d parked(const Synthetic& sy, const Eigen::Vector2d& d) {
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  p.head<2>() = Eigen::Matrix2d(sy.j0.leftCols<2>()).inverse() * (sy.o + d - sy.b0);
  return p;
}

TEST(ZoomScale, AnchorsTheOffsetThenPredictsExactlyWithTheOpticsStill) {
  Synthetic sy;
  ZoomScaleEstimator e = make();
  ASSERT_TRUE(e.setReference(sy.j0, sy.o).ok());
  const Eigen::Vector3d p = parked(sy, {200.0, -50.0});
  for (int i = 0; i < e.options().anchor_frames; ++i) {
    EXPECT_EQ(e.state(), ZoomScaleState::Anchoring);
    ASSERT_TRUE(e.update(p, sy.image(p, 1.0)).hasValue());
  }
  EXPECT_EQ(e.state(), ZoomScaleState::Converged);
  const Eigen::Vector3d q = p + Eigen::Vector3d(30.0, -20.0, 5.0);
  auto u = e.predictPx(q);
  ASSERT_TRUE(u);
  EXPECT_LT((*u - sy.image(q, 1.0)).norm(), 1e-9);
  auto st = e.update(q, sy.image(q, 1.0));
  ASSERT_TRUE(st);
  EXPECT_TRUE(st->used);
  EXPECT_NEAR(st->prediction_error_px, 0.0, 1e-9);
  EXPECT_NEAR(e.k(), 1.0, 1e-12);
  EXPECT_DOUBLE_EQ(st->lambda, e.options().lambda);
}

// A step of the magnification while the zoom turns: every estimate equals the weighted least
// squares with the weights the forgetting factors give (lambda while still, lambda_moving while
// moving), the prior included, computed here in closed form.
TEST(ZoomScale, ForgetsAtLambdaMovingWhileTheZoomTurnsExactlyAsWeightedLeastSquares) {
  Synthetic sy;
  ZoomScaleOptions o;
  ZoomScaleEstimator e = make(o);
  ASSERT_TRUE(e.setReference(sy.j0, sy.o).ok());
  const Eigen::Vector3d p = parked(sy, {180.0, 90.0});
  for (int i = 0; i < o.anchor_frames; ++i) {
    ASSERT_TRUE(e.update(p, sy.image(p, 1.0)).hasValue());
  }
  const Eigen::Vector2d lever = sy.j0 * p + sy.b0 - sy.o;
  const double L2 = lever.squaredNorm();
  // 40 still frames at k = 1, then the zoom turns and k = 1.25 at once.
  double R = 0.0, f = 0.0;  // sum beta |phi|^2, sum beta phi.y (y = k phi): f = sum beta k L2
  for (int i = 0; i < 40; ++i) {
    ASSERT_TRUE(e.update(p, sy.image(p, 1.0)).hasValue());
    R = o.lambda * R + L2;
    f = o.lambda * f + L2;
  }
  EXPECT_NEAR(e.k(), (f + o.delta) / (R + o.delta), 1e-12);
  e.setZoomMoving(true);
  EXPECT_EQ(e.state(), ZoomScaleState::Converging);
  for (int i = 0; i < 6; ++i) {
    auto st = e.update(p, sy.image(p, 1.25));
    ASSERT_TRUE(st);
    EXPECT_DOUBLE_EQ(st->lambda, o.lambda_moving);
    R = o.lambda_moving * R + L2;
    f = o.lambda_moving * f + 1.25 * L2;
    EXPECT_NEAR(e.k(), (f + o.delta) / (R + o.delta), 1e-12) << "moving frame " << i;
  }
  // lambda_moving = 0.1 forgets the 40 still frames (their weight 1 / (1 - 0.98) = 50 frames)
  // to 50 * 1e-6 after six updates: k is 1.25 to 1e-5.
  EXPECT_NEAR(e.k(), 1.25, 1e-5);
  // Noise-free anchoring (its variance is still counted: sd(b0) = sd / sqrt(anchor_frames)).
  const double sd_rls2 = o.detector_sd_px * o.detector_sd_px / (R + o.delta);
  const double sd_b02 = e.k() * e.k() * o.detector_sd_px * o.detector_sd_px / o.anchor_frames / L2;
  EXPECT_NEAR(e.kSd(), std::sqrt(sd_rls2 + sd_b02), 1e-12);
}

// The convergence rule after a stop: Converging while the zoom turns and until min_frames frames
// exposed after the stop each predicted within error_max_px and sd(k) / k <= rel_sd_max; then
// Converged once, and rebase() makes k J0 the reference.
TEST(ZoomScale, ConvergesWithinThreeFramesOfAStopAndRebases) {
  Synthetic sy;
  ZoomScaleOptions o;
  ZoomScaleEstimator e = make(o);
  ASSERT_TRUE(e.setReference(sy.j0, sy.o).ok());
  const Eigen::Vector3d p = parked(sy, {-220.0, 60.0});
  for (int i = 0; i < o.anchor_frames + 20; ++i) {
    ASSERT_TRUE(e.update(p, sy.image(p, 1.0)).hasValue());
  }
  // A zoom 3x -> 4x at 1.5 per second, 30 frames per second: k ramps by 1/60 per frame.
  e.setZoomMoving(true);
  double k = 1.0;
  for (int i = 0; i < 20; ++i) {
    k = std::min(4.0 / 3.0, k + 1.0 / 60.0);
    auto st = e.update(p, sy.image(p, k));
    ASSERT_TRUE(st);
    EXPECT_FALSE(st->converged_now);
  }
  // A frame exposed before the stop was seen does not count.
  e.setZoomMoving(false);
  ASSERT_TRUE(e.update(p, sy.image(p, k), false).hasValue());
  EXPECT_EQ(e.framesAfterStop(), 0);
  int converged_at = -1;
  for (int n = 1; n <= 10; ++n) {
    auto st = e.update(p, sy.image(p, k), true);
    ASSERT_TRUE(st);
    if (st->converged_now) {
      EXPECT_EQ(converged_at, -1) << "converged twice";
      converged_at = n;
    }
  }
  EXPECT_GE(converged_at, o.min_frames);
  EXPECT_LE(converged_at, 3);
  EXPECT_EQ(e.state(), ZoomScaleState::Converged);
  EXPECT_NEAR(e.k(), 4.0 / 3.0, 1e-5);  // the ramp's last frames still weigh ~1e-4
  const double rel_sd = e.kSd() / e.k();
  const Eigen::MatrixXd j = e.rebase();
  EXPECT_LT((j - (4.0 / 3.0) * sy.j0).norm(), 1e-5 * sy.j0.norm());
  EXPECT_NEAR(e.k(), 1.0, 1e-12);
  EXPECT_NEAR(e.kSd() / e.k(), rel_sd, 1e-9 * rel_sd);
  const Eigen::Vector3d q = p + Eigen::Vector3d(40.0, 10.0, 0.0);
  EXPECT_LT((*e.predictPx(q) - sy.image(q, 4.0 / 3.0)).norm(), 1e-2);
}

// With the detector's noise, the error of k after convergence is within a few of the standard
// deviations the estimator reports, and those match the spread over seeds.
TEST(ZoomScale, TheReportedStandardDeviationMatchesTheSpreadOverNoise) {
  Synthetic sy;
  ZoomScaleOptions o;
  const Eigen::Vector3d p = parked(sy, {150.0, 0.0});
  double sum_sq = 0.0, sd_sum = 0.0;
  constexpr int kSeeds = 200;
  for (int seed = 0; seed < kSeeds; ++seed) {
    std::mt19937 rng(static_cast<unsigned>(seed));
    std::normal_distribution<double> noise(0.0, o.detector_sd_px);
    auto noisy = [&](double k) {
      return Eigen::Vector2d(sy.image(p, k) + Eigen::Vector2d(noise(rng), noise(rng)));
    };
    ZoomScaleEstimator e = make(o);
    ASSERT_TRUE(e.setReference(sy.j0, sy.o).ok());
    for (int i = 0; i < o.anchor_frames; ++i) {
      ASSERT_TRUE(e.update(p, noisy(1.0)).hasValue());
    }
    e.setZoomMoving(true);
    for (int i = 0; i < 5; ++i) {
      ASSERT_TRUE(e.update(p, noisy(1.1)).hasValue());
    }
    e.setZoomMoving(false);
    for (int i = 0; i < 10; ++i) {
      ASSERT_TRUE(e.update(p, noisy(1.1)).hasValue());
    }
    EXPECT_EQ(e.state(), ZoomScaleState::Converged) << "seed " << seed;
    const double err = e.k() - 1.1;
    EXPECT_LE(std::abs(err), 5.0 * e.kSd()) << "seed " << seed;
    sum_sq += err * err;
    sd_sum += e.kSd();
  }
  // The reported sd (the RLS's and the anchored offset's) is the spread within a factor of 1.5.
  const double spread = std::sqrt(sum_sq / kSeeds);
  const double sd = sd_sum / kSeeds;
  EXPECT_GT(spread, sd / 1.5);
  EXPECT_LT(spread, 1.5 * sd);
}

TEST(ZoomScale, ATipAtTheImageCentreHasNoLeverUntilItMoves) {
  Synthetic sy;
  ZoomScaleOptions o;
  ZoomScaleEstimator e = make(o);
  ASSERT_TRUE(e.setReference(sy.j0, sy.o).ok());
  const Eigen::Vector3d p = parked(sy, {0.0, 0.0});
  for (int i = 0; i < o.anchor_frames; ++i) {
    ASSERT_TRUE(e.update(p, sy.image(p, 1.0)).hasValue());
  }
  e.setZoomMoving(true);
  ASSERT_TRUE(e.update(p, sy.image(p, 1.2)).hasValue());
  e.setZoomMoving(false);
  for (int i = 0; i < 10; ++i) {
    auto st = e.update(p, sy.image(p, 1.2));
    ASSERT_TRUE(st);
    EXPECT_FALSE(st->converged_now);  // the image does not move: nothing says what k is
  }
  EXPECT_EQ(e.state(), ZoomScaleState::Converging);
  // The tool moves 100 um: the image says k.
  bool converged = false;
  for (int i = 1; i <= 20 && !converged; ++i) {
    const Eigen::Vector3d q = p + Eigen::Vector3d(5.0 * i, 0.0, 0.0);
    auto st = e.update(q, sy.image(q, 1.2));
    ASSERT_TRUE(st);
    converged = st->converged_now;
  }
  EXPECT_TRUE(converged);
  EXPECT_NEAR(e.k(), 1.2, 1e-3);
}

// With the optics still, a detection far off the model (a sphere against the tool) is not used;
// max_rejected of them in a row anchor the offset again.
TEST(ZoomScale, RejectsOutliersAndAnchorsAgainAfterTooMany) {
  Synthetic sy;
  ZoomScaleOptions o;
  ZoomScaleEstimator e = make(o);
  ASSERT_TRUE(e.setReference(sy.j0, sy.o).ok());
  const Eigen::Vector3d p = parked(sy, {120.0, 40.0});
  for (int i = 0; i < o.anchor_frames + 5; ++i) {
    ASSERT_TRUE(e.update(p, sy.image(p, 1.0)).hasValue());
  }
  const double k0 = e.k();
  auto st = e.update(p, sy.image(p, 1.0) + Eigen::Vector2d(3.0, 0.0));
  ASSERT_TRUE(st);
  EXPECT_TRUE(st->rejected);
  EXPECT_FALSE(st->used);
  EXPECT_DOUBLE_EQ(e.k(), k0);
  for (int i = 1; i < o.max_rejected; ++i) {
    ASSERT_TRUE(e.update(p, sy.image(p, 1.0) + Eigen::Vector2d(3.0, 0.0)).hasValue());
  }
  EXPECT_EQ(e.state(), ZoomScaleState::Anchoring);
  for (int i = 0; i < o.anchor_frames; ++i) {
    ASSERT_TRUE(e.update(p, sy.image(p, 1.0) + Eigen::Vector2d(3.0, 0.0)).hasValue());
  }
  EXPECT_EQ(e.state(), ZoomScaleState::Converged);
  EXPECT_LT((*e.predictPx(p) - (sy.image(p, 1.0) + Eigen::Vector2d(3.0, 0.0))).norm(), 1e-9);
}

// The refinement after a zoom: the reference J0 is 1 % off in its x column (a bootstrap's error),
// the zoom 3x -> 4x, then the tool travels 200 um along x and stands still; detections carry
// 0.03 px of noise per coordinate (a seeded normal). k J0 would be 1 % off over the travel (3.2
// px); the refined model's x column is the truth within four of its standard deviations from the
// noise, its a-priori error with the tool still is the noise's, and the refined J is installed
// once (refined_now) and becomes the reference. The y column, never excited, keeps k J0's.
TEST(ZoomScale, RefinesTheJacobianOnTheToolsTravelAfterAZoomAndInstallsItOnce) {
  Synthetic sy;
  ZoomScaleOptions o;
  o.detector_sd_px = 0.03;
  ZoomScaleEstimator e = make(o);
  Eigen::Matrix<double, 2, 3> j_ref = sy.j0;
  j_ref.col(0) *= 1.01;
  ASSERT_TRUE(e.setReference(j_ref, sy.o).ok());
  std::mt19937 rng(7);
  std::normal_distribution<double> noise(0.0, o.detector_sd_px);
  auto seen = [&](const Eigen::Vector3d& p, double k) {
    return Eigen::Vector2d(sy.image(p, k) + Eigen::Vector2d(noise(rng), noise(rng)));
  };
  const Eigen::Vector3d p0 = parked(sy, {-150.0, 40.0});
  for (int i = 0; i < o.anchor_frames + 10; ++i) {
    ASSERT_TRUE(e.update(p0, seen(p0, 1.0)).hasValue());
  }
  const double k_true = 4.0 / 3.0;
  e.setZoomMoving(true);
  double k = 1.0;
  for (int i = 0; i < 20; ++i) {
    k = std::min(k_true, k + 1.0 / 60.0);
    ASSERT_TRUE(e.update(p0, seen(p0, k)).hasValue());
  }
  e.setZoomMoving(false);
  bool converged = false;
  for (int i = 0; i < 10 && !converged; ++i) {
    auto st = e.update(p0, seen(p0, k_true), true);
    ASSERT_TRUE(st);
    converged = st->converged_now;
  }
  ASSERT_TRUE(converged);
  (void)e.rebase();
  // The travel: 200 um along x in 40 frames, then 10 frames still.
  std::vector<double> xs;
  int refined = 0;
  Eigen::MatrixXd installed;
  double last_error = 0.0;
  for (int i = 0; i <= 50; ++i) {
    const Eigen::Vector3d p = p0 + Eigen::Vector3d(5.0 * std::min(i, 40), 0.0, 0.0);
    xs.push_back(p.x());
    auto st = e.update(p, seen(p, k_true));
    ASSERT_TRUE(st);
    ASSERT_TRUE(st->used) << "frame " << i;
    ASSERT_TRUE(e.refining());
    last_error = st->prediction_error_px;
    if (st->refined_now) {
      EXPECT_GT(i, 40) << "installed while the tool moved";
      ++refined;
      installed = e.rebaseRefined();
    }
  }
  EXPECT_EQ(refined, 1);
  ASSERT_EQ(installed.cols(), 3);
  EXPECT_TRUE(installed.isApprox(e.referenceJacobian()));
  // The x column against the truth: the least-squares sd of a slope over these x is
  // sd / sqrt(sum (x - mean)^2).
  double mean = 0.0;
  for (double x : xs) {
    mean += x / static_cast<double>(xs.size());
  }
  double sxx = 0.0;
  for (double x : xs) {
    sxx += (x - mean) * (x - mean);
  }
  const double sd_slope = o.detector_sd_px / std::sqrt(sxx);
  const Eigen::Vector2d truth_x = k_true * sy.j0.col(0);
  EXPECT_NEAR(installed(0, 0), truth_x(0), 4.0 * sd_slope);
  EXPECT_NEAR(installed(1, 0), truth_x(1), 4.0 * sd_slope);
  // k J0 is 1 % off along x; the refined one is not.
  EXPECT_GT(std::abs(k_true * j_ref(0, 0) - truth_x(0)), 20.0 * sd_slope);
  // The y column (not excited) is k J0's.
  EXPECT_NEAR(installed(0, 1), k_true * j_ref(0, 1), 1e-3 * std::abs(j_ref(0, 1)) + 1e-4);
  // With the tool still its a-priori error is the noise's (a norm of two 0.03 px coordinates).
  EXPECT_LT(last_error, 5.0 * o.detector_sd_px);
  const Eigen::Vector3d q = p0 + Eigen::Vector3d(100.0, 0.0, 0.0);
  EXPECT_LT((*e.predictPx(q) - sy.image(q, k_true)).norm(), 5.0 * o.detector_sd_px);
  // The next zoom starts from the refined model.
  const Eigen::MatrixXd now = e.currentJacobian();
  e.setZoomMoving(true);
  EXPECT_FALSE(e.refining());
  EXPECT_TRUE(e.referenceJacobian().isApprox(now, 1e-12));
}

// Only after a zoom: a tool travelling under the Jacobian it was anchored with (a calibration, a
// bootstrap) is not refined, so no task sees its Jacobian replaced when no zoom changed it.
TEST(ZoomScale, RefinesNothingWithoutAZoom) {
  Synthetic sy;
  ZoomScaleEstimator e = make();
  ASSERT_TRUE(e.setReference(sy.j0, sy.o).ok());
  const Eigen::Vector3d p0 = parked(sy, {-150.0, 40.0});
  for (int i = 0; i < e.options().anchor_frames; ++i) {
    ASSERT_TRUE(e.update(p0, sy.image(p0, 1.0)).hasValue());
  }
  for (int i = 0; i <= 50; ++i) {
    const Eigen::Vector3d p = p0 + Eigen::Vector3d(5.0 * std::min(i, 40), 0.0, 0.0);
    auto st = e.update(p, sy.image(p, 1.0));
    ASSERT_TRUE(st);
    EXPECT_FALSE(st->refined_now) << "frame " << i;
    EXPECT_LT(st->prediction_error_px, 1e-9) << "frame " << i;
  }
  EXPECT_FALSE(e.refining());
}

TEST(ZoomScale, RefusesBadOptionsAndInput) {
  ZoomScaleOptions o;
  o.lambda_moving = 0.0;
  auto e = ZoomScaleEstimator::create(o);
  ASSERT_FALSE(e);
  EXPECT_NE(e.status().message().find("lambda_moving=0"), std::string::npos);
  o = {};
  o.min_frames = 0;
  EXPECT_FALSE(ZoomScaleEstimator::create(o));
  o = {};
  o.detector_sd_px = -1.0;
  EXPECT_FALSE(ZoomScaleEstimator::create(o));
  o = {};
  o.refine_lambda = 1.5;
  EXPECT_FALSE(ZoomScaleEstimator::create(o));
  o = {};
  o.jacobian_rel_sd = 0.0;
  EXPECT_FALSE(ZoomScaleEstimator::create(o));

  ZoomScaleEstimator z = make();
  EXPECT_FALSE(z.update(Eigen::Vector3d::Zero(), Eigen::Vector2d::Zero()));  // no reference
  Synthetic sy;
  EXPECT_FALSE(z.setReference(Eigen::MatrixXd::Zero(3, 3), sy.o).ok());
  ASSERT_TRUE(z.setReference(sy.j0, sy.o).ok());
  EXPECT_FALSE(z.update(Eigen::Vector2d::Zero(), Eigen::Vector2d::Zero()));  // 2 axes, J0 has 3
  EXPECT_FALSE(z.update(Eigen::Vector3d(std::nan(""), 0.0, 0.0), Eigen::Vector2d::Zero()));
}

}  // namespace
}  // namespace umanip::est
