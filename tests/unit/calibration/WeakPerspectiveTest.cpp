// SPDX-License-Identifier: GPL-3.0-or-later
// Weak-perspective calibration (thesis 4.2): recovery of a known camera from synthetic
// correspondences. The data come from this file's OWN forward model (explicit matrix of (4.7),
// distortion inverted by bisection), never from WeakPerspectiveModel::projectPx, so the test
// checks the model's conventions as well as the solver.
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <gtest/gtest.h>

#include "core/calibration/Rotation.h"
#include "core/calibration/WeakPerspective.h"

namespace umanip::calib {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

/// The simulator's default fine camera at zoom 3 (resources/configs/workstation.sim.json).
struct Camera {
  double M = 3.6, k = 1e-10, alpha_deg = 2.4, beta_deg = 0.9, gamma_deg = -1.3;
  double tx = -12, ty = 8;
  double pixel = 4.65, cx = 511.5, cy = 383.5;
};

/// (4.7) element by element.
Eigen::Matrix3d matrix47(double a_deg, double b_deg, double g_deg) {
  const double ca = std::cos(a_deg * kDeg), sa = std::sin(a_deg * kDeg);
  const double cb = std::cos(b_deg * kDeg), sb = std::sin(b_deg * kDeg);
  const double cg = std::cos(g_deg * kDeg), sg = std::sin(g_deg * kDeg);
  Eigen::Matrix3d R;
  R << ca * cb, ca * sb * sg - sa * cg, ca * sb * cg + sa * sg,  //
      sa * cb, sa * sb * sg + ca * cg, sa * sb * cg - ca * sg,   //
      -sb, cb * sg, cb * cg;
  return R;
}

/// Independent forward model: weak perspective, then the distorted radius rho from
/// rho (1 + k rho^2) = r' by bisection on the monotone branch.
Eigen::Vector2d forward(const Camera& c, const Eigen::Vector3d& p) {
  const Eigen::Matrix3d R = matrix47(c.alpha_deg, c.beta_deg, c.gamma_deg);
  const double up = c.M * (R.row(0).dot(p) + c.tx), vp = c.M * (R.row(1).dot(p) + c.ty);
  const double rp = std::hypot(up, vp);
  double scale = 1.0;
  if (rp > 0.0 && c.k != 0.0) {
    double lo = 0.0, hi = c.k > 0 ? rp : 1.0 / std::sqrt(-3.0 * c.k);
    for (int i = 0; i < 200; ++i) {
      const double mid = 0.5 * (lo + hi);
      (mid * (1.0 + c.k * mid * mid) < rp ? lo : hi) = mid;
    }
    scale = 0.5 * (lo + hi) / rp;
  }
  return {c.cx + up * scale / c.pixel, c.cy + vp * scale / c.pixel};
}

std::vector<Eigen::Vector3d> planeGrid(double z, int nx, int ny, double pitch) {
  std::vector<Eigen::Vector3d> g;
  for (int j = 0; j < ny; ++j) {
    for (int i = 0; i < nx; ++i) {
      g.emplace_back((i - 0.5 * (nx - 1)) * pitch, (j - 0.5 * (ny - 1)) * pitch, z);
    }
  }
  return g;
}

/// 11 x 9 points, 110 um pitch, on the glass (z = 0): 1100 x 880 um, ~850 x 680 px at M = 3.6.
std::vector<Eigen::Vector3d> coplanarGrid() {
  return planeGrid(0.0, 11, 9, 110.0);
}

/// The same plus a 10 x 8 layer 120 um higher, offset by half a pitch (a virtual pattern traced
/// by an end effector on two heights, 4.2.2).
std::vector<Eigen::Vector3d> twoLayerGrid() {
  std::vector<Eigen::Vector3d> g = coplanarGrid();
  for (const Eigen::Vector3d& p : planeGrid(120.0, 10, 8, 110.0)) {
    g.push_back(p);
  }
  return g;
}

std::vector<Correspondence> observe(const Camera& c, const std::vector<Eigen::Vector3d>& world,
                                    double sigma_px = 0.0, unsigned seed = 1) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> noise(0.0, 1.0);
  std::vector<Correspondence> out;
  for (const Eigen::Vector3d& p : world) {
    Eigen::Vector2d px = forward(c, p);
    if (sigma_px > 0) {
      px += sigma_px * Eigen::Vector2d(noise(rng), noise(rng));
    }
    out.push_back({p, px});
  }
  return out;
}

CalibrationOptions optionsFor(const Camera& c) {
  CalibrationOptions o;
  o.pixel_um = c.pixel;
  o.cx_px = c.cx;
  o.cy_px = c.cy;
  return o;
}

/// Parameters in the order (M, kappa1, alpha, beta, gamma, tx, ty), angles in degrees.
using Vec7 = Eigen::Matrix<double, 7, 1>;

Vec7 truthOf(const Camera& c) {
  Vec7 v;
  v << c.M, c.k, c.alpha_deg, c.beta_deg, c.gamma_deg, c.tx, c.ty;
  return v;
}

Vec7 estimateOf(const WeakPerspectiveModel& m) {
  Vec7 v;
  const Eigen::Vector3d a = m.anglesDeg();
  v << m.M, m.kappa1_per_um2, a(0), a(1), a(2), m.tx_um, m.ty_um;
  return v;
}

Camera withParams(Camera c, const Vec7& v) {
  c.M = v(0);
  c.k = v(1);
  c.alpha_deg = v(2);
  c.beta_deg = v(3);
  c.gamma_deg = v(4);
  c.tx = v(5);
  c.ty = v(6);
  return c;
}

/// First-order (Cramer-Rao) covariance of the parameters for i.i.d. Gaussian pixel noise of sigma:
/// sigma^2 (J^T J)^-1, J the Jacobian of all pixel coordinates with respect to the 7 parameters,
/// by central differences of this file's forward model. The LM estimate minimizes the pixel error,
/// i.e. it is the maximum-likelihood estimate, whose error has this covariance to first order.
Eigen::Matrix<double, 7, 7> predictedCovariance(const Camera& c,
                                                const std::vector<Eigen::Vector3d>& world,
                                                double sigma_px) {
  const Vec7 h = (Vec7() << 1e-6, 1e-14, 1e-5, 1e-5, 1e-5, 1e-4, 1e-4).finished();
  const auto n = static_cast<Eigen::Index>(world.size());
  Eigen::MatrixXd J(2 * n, 7);
  for (int j = 0; j < 7; ++j) {
    Vec7 plus = truthOf(c), minus = truthOf(c);
    plus(j) += h(j);
    minus(j) -= h(j);
    for (Eigen::Index i = 0; i < n; ++i) {
      J.block<2, 1>(2 * i, j) =
          (forward(withParams(c, plus), world[static_cast<std::size_t>(i)]) -
           forward(withParams(c, minus), world[static_cast<std::size_t>(i)])) /
          (2.0 * h(j));
    }
  }
  const Eigen::VectorXd cn = J.colwise().norm().transpose();
  const Eigen::MatrixXd Jn = J * cn.cwiseInverse().asDiagonal();
  const Eigen::MatrixXd inv = (Jn.transpose() * Jn).inverse();
  return sigma_px * sigma_px * cn.cwiseInverse().asDiagonal() * inv *
         cn.cwiseInverse().asDiagonal();
}

void expectExact(const CalibrationResult& r, const Camera& c, const char* what) {
  const Vec7 e = estimateOf(r.model), t = truthOf(c);
  EXPECT_NEAR(e(0), t(0), 1e-9 * t(0)) << what << ": M";
  EXPECT_NEAR(e(1), t(1), 1e-16) << what << ": kappa1";
  for (int i = 2; i < 5; ++i) {
    EXPECT_NEAR(e(i), t(i), 1e-7) << what << ": angle " << i - 2;
  }
  EXPECT_NEAR(e(5), t(5), 1e-6) << what << ": tx";
  EXPECT_NEAR(e(6), t(6), 1e-6) << what << ": ty";
  EXPECT_NEAR((r.model.R - matrix47(c.alpha_deg, c.beta_deg, c.gamma_deg)).norm(), 0.0, 1e-9)
      << what;
  EXPECT_LT(r.reprojection.max_px, 1e-8) << what;
}

TEST(WeakPerspectiveTest, ExactRecoveryFromACoplanarGrid) {
  const Camera c;
  const auto pts = observe(c, coplanarGrid());
  auto r = calibrateWeakPerspective(pts, optionsFor(c));
  ASSERT_TRUE(r) << r.error().message();
  EXPECT_TRUE(r->coplanar);
  expectExact(*r, c, "coplanar, refined");
  EXPECT_EQ(r->reprojection.errors_px.size(), pts.size());
  // Steps 1-2 alone are exact on exact data (the RAC ignores radial distortion; (4.17) is linear).
  CalibrationOptions o = optionsFor(c);
  o.refine = false;
  auto r0 = calibrateWeakPerspective(pts, o);
  ASSERT_TRUE(r0) << r0.error().message();
  EXPECT_EQ(r0->iterations, 0);
  expectExact(*r0, c, "coplanar, closed form");
}

TEST(WeakPerspectiveTest, ExactRecoveryFromATwoLayerGrid) {
  const Camera c;
  auto r = calibrateWeakPerspective(observe(c, twoLayerGrid()), optionsFor(c));
  ASSERT_TRUE(r) << r.error().message();
  EXPECT_FALSE(r->coplanar);
  expectExact(*r, c, "two layers, refined");
  CalibrationOptions o = optionsFor(c);
  o.refine = false;
  auto r0 = calibrateWeakPerspective(observe(c, twoLayerGrid()), o);
  ASSERT_TRUE(r0) << r0.error().message();
  expectExact(*r0, c, "two layers, closed form");
  // A grid anywhere in the world, turned far from the image axes: the plane is found as such.
  Camera turned = c;
  turned.alpha_deg = -35.0;
  turned.tx = 300;
  turned.ty = -150;
  std::vector<Eigen::Vector3d> shifted = coplanarGrid();
  for (Eigen::Vector3d& p : shifted) {
    p += Eigen::Vector3d(-300, 150, 40);
  }
  auto r2 = calibrateWeakPerspective(observe(turned, shifted), optionsFor(turned));
  ASSERT_TRUE(r2) << r2.error().message();
  EXPECT_TRUE(r2->coplanar);
  expectExact(*r2, turned, "turned, shifted plane at z = 40");
}

TEST(WeakPerspectiveTest, WorldOriginOnTheOpticalAxis) {
  // t_y = 0 is where (4.13) divides by zero; the homogeneous RAC does not care.
  Camera c;
  c.tx = 0.0;
  c.ty = 0.0;
  for (const auto& world : {coplanarGrid(), twoLayerGrid()}) {
    auto r = calibrateWeakPerspective(observe(c, world), optionsFor(c));
    ASSERT_TRUE(r) << r.error().message();
    expectExact(*r, c, r->coplanar ? "origin on axis, coplanar" : "origin on axis, two layers");
  }
}

TEST(WeakPerspectiveTest, NoiseGivesErrorsAsPredictedByFirstOrderPropagation) {
  // Tolerances derived from the noise: each parameter's error must stay within 5 predicted
  // standard deviations (sigma_theta = sqrt(diag(sigma^2 (J^T J)^-1)), predictedCovariance), a
  // bound a Gaussian error exceeds with probability 6e-7; and over 24 seeds the RMS error must be
  // within [0.45, 1.65] of the prediction: the RMS of 24 Gaussian draws over their sd is
  // sqrt(chi2_24 / 24), outside that band with probability 1e-5 on each side. So the solver is
  // as good as the data allow (it reaches the Cramer-Rao bound), not only unbiased.
  const Camera c;
  const double sigma = 0.05;
  const int seeds = 24;
  const char* names[] = {"M", "kappa1", "alpha", "beta", "gamma", "tx", "ty"};
  for (const auto& world : {coplanarGrid(), twoLayerGrid()}) {
    const Eigen::Matrix<double, 7, 7> cov = predictedCovariance(c, world, sigma);
    const Vec7 sd = cov.diagonal().cwiseSqrt();
    Vec7 sum2 = Vec7::Zero();
    double rms_sum = 0.0;
    bool coplanar = false;
    for (int s = 0; s < seeds; ++s) {
      auto r = calibrateWeakPerspective(observe(c, world, sigma, 100u + static_cast<unsigned>(s)),
                                        optionsFor(c));
      ASSERT_TRUE(r) << r.error().message();
      coplanar = r->coplanar;
      const Vec7 err = estimateOf(r->model) - truthOf(c);
      for (int i = 0; i < 7; ++i) {
        EXPECT_LT(std::abs(err(i)), 5.0 * sd(i))
            << names[i] << " seed " << s << (coplanar ? " coplanar" : " two layers");
      }
      sum2 += err.cwiseAbs2();
      rms_sum += r->reprojection.rms_px;
    }
    const Vec7 rms = (sum2 / seeds).cwiseSqrt();
    for (int i = 0; i < 7; ++i) {
      EXPECT_GT(rms(i), 0.45 * sd(i)) << names[i] << (coplanar ? " coplanar" : " two layers");
      EXPECT_LT(rms(i), 1.65 * sd(i)) << names[i] << (coplanar ? " coplanar" : " two layers");
    }
    // Residual distances: E|e|^2 = 2 sigma^2 (1 - 7 / (2 N)) for N points and 7 parameters.
    const double n = static_cast<double>(world.size());
    EXPECT_NEAR(rms_sum / seeds, sigma * std::sqrt(2.0 * (1.0 - 3.5 / n)), 0.1 * sigma);
    std::printf("[ measured ] %s, sigma %.2f px, %d seeds: RMS error (predicted 1 sd)\n",
                coplanar ? "coplanar 11x9" : "two layers 11x9 + 10x8", sigma, seeds);
    for (int i = 0; i < 7; ++i) {
      std::printf("[ measured ]   %-6s %.3g (%.3g)\n", names[i], rms(i), sd(i));
    }
    std::printf("[ measured ]   reprojection rms %.4f px\n", rms_sum / seeds);
  }
}

TEST(WeakPerspectiveTest, TheThirdDimensionObservesTheTiltSign) {
  // beta < 0 makes r13 < 0: the thesis's convention (r13 >= 0) picks the mirrored tilt, which
  // projects a plane exactly like the truth. Two layers see the sign; a prior picks it for a plane.
  Camera c;
  c.beta_deg = -0.9;
  const Eigen::Matrix3d truth = matrix47(c.alpha_deg, c.beta_deg, c.gamma_deg);
  ASSERT_LT(truth(0, 2), 0.0);
  Eigen::Matrix3d mirrored = truth;
  mirrored(0, 2) = -truth(0, 2);
  mirrored(1, 2) = -truth(1, 2);
  mirrored.row(2) = mirrored.row(0).cross(mirrored.row(1));

  auto flat = calibrateWeakPerspective(observe(c, coplanarGrid()), optionsFor(c));
  ASSERT_TRUE(flat) << flat.error().message();
  EXPECT_GE(flat->model.R(0, 2), 0.0);
  EXPECT_NEAR((flat->model.R - mirrored).norm(), 0.0, 1e-9) << "the other branch, kept by LM";
  EXPECT_LT(flat->reprojection.max_px, 1e-8) << "and it fits the plane just as well";

  CalibrationOptions o = optionsFor(c);
  o.prior_R = rotationFromAngles(0.0, -1.0 * kDeg, 0.0);  // a nominal mounting, tilted that way
  auto prior = calibrateWeakPerspective(observe(c, coplanarGrid()), o);
  ASSERT_TRUE(prior) << prior.error().message();
  expectExact(*prior, c, "coplanar with prior");

  auto deep = calibrateWeakPerspective(observe(c, twoLayerGrid()), optionsFor(c));
  ASSERT_TRUE(deep) << deep.error().message();
  expectExact(*deep, c, "two layers, no prior");
  // With noise too, the two layers keep the sign (the mirrored tilt misfits the upper layer by
  // 2 * 120 um * |r13| * M / pixel ~ 5 px).
  auto noisy = calibrateWeakPerspective(observe(c, twoLayerGrid(), 0.05, 3), optionsFor(c));
  ASSERT_TRUE(noisy) << noisy.error().message();
  EXPECT_LT(noisy->model.R(0, 2), 0.0);
  // 5 sd of beta for this pattern and noise (0.0046 deg, the noise test's prediction).
  EXPECT_NEAR(noisy->model.anglesDeg()(1), c.beta_deg, 0.025);
}

TEST(WeakPerspectiveTest, TurnedCamerasAndAnUntiltedOne) {
  // alpha near 90 (table 5.3's pattern), a side-camera-like mounting (gamma near -90: a pattern in
  // the world x-z plane), and a camera with no tilt at all, where the two tilt branches of a
  // plane meet and the tilt enters the projection only to second order.
  struct Case {
    Camera c;
    std::vector<Eigen::Vector3d> world;
    const char* what;
  };
  std::vector<Eigen::Vector3d> xz;
  for (const Eigen::Vector3d& p : coplanarGrid()) {
    xz.emplace_back(p.x(), 0.0, p.y());
  }
  Camera a90;
  a90.alpha_deg = 89.7;
  Camera side;
  side.alpha_deg = 179.6;
  side.beta_deg = 1.2;
  side.gamma_deg = -89.4;
  side.ty = 470;
  Camera untilted;
  untilted.beta_deg = 0.0;
  untilted.gamma_deg = 0.0;
  for (const Case& k :
       {Case{a90, coplanarGrid(), "alpha 89.7, plane"},
        Case{a90, twoLayerGrid(), "alpha 89.7, two layers"}, Case{side, xz, "side-like, x-z plane"},
        Case{untilted, coplanarGrid(), "untilted, plane"}}) {
    CalibrationOptions o = optionsFor(k.c);
    o.prior_R = matrix47(k.c.alpha_deg, k.c.beta_deg, k.c.gamma_deg);
    auto r = calibrateWeakPerspective(observe(k.c, k.world), o);
    ASSERT_TRUE(r) << k.what << ": " << r.error().message();
    const Vec7 e = estimateOf(r->model), t = truthOf(k.c);
    EXPECT_NEAR(e(0), t(0), 1e-9 * t(0)) << k.what;
    EXPECT_NEAR(e(1), t(1), 1e-16) << k.what;
    EXPECT_NEAR((r->model.R - o.prior_R.value()).norm(), 0.0, 1e-7) << k.what;
    EXPECT_NEAR(e(5), t(5), 1e-6) << k.what;
    EXPECT_NEAR(e(6), t(6), 1e-6) << k.what;
    EXPECT_LT(r->reprojection.max_px, 1e-8) << k.what;
    // With noise the rest is as precise as usual, and the optical axis is found within a bound
    // derived from the noise. A tilt t seen through a plane shrinks the image by cos t in one
    // direction: to first order in t when t is well away from 0 (the coplanar beta and gamma of
    // the noise test have sd 0.06 deg, so 0.5 deg is 8 sd), but as 1 - t^2 / 2 for an untilted
    // camera, whose tilt estimate is then sqrt(2 a) for an apparent anisotropy a of the image scale
    // produced by the noise. a has sd sigma_a = sigma sqrt(1/x_rms^2 + 1/y_rms^2) / sqrt(N) (the
    // two axes' scales, each a fit over N points of rms extent x_rms, y_rms px); 5 sigma_a give
    // t <= sqrt(10 sigma_a).
    auto noisy = calibrateWeakPerspective(observe(k.c, k.world, 0.05, 9), o);
    ASSERT_TRUE(noisy) << k.what << ": " << noisy.error().message();
    EXPECT_NEAR(noisy->model.M, k.c.M, 5 * 1.5e-4) << k.what;
    EXPECT_LT(noisy->reprojection.rms_px, 0.09) << k.what;
    const Eigen::Vector3d n = noisy->model.R.row(2).transpose();
    const Eigen::Vector3d n0 = matrix47(k.c.alpha_deg, k.c.beta_deg, k.c.gamma_deg).row(2);
    const double axis_deg = std::acos(std::min(1.0, n.dot(n0))) / kDeg;
    double bound_deg = 0.5;
    if (k.c.beta_deg == 0.0 && k.c.gamma_deg == 0.0) {
      double x2 = 0, y2 = 0;
      const auto obs = observe(k.c, k.world);
      for (const Correspondence& p : obs) {
        x2 += std::pow(p.image_px.x() - k.c.cx, 2);
        y2 += std::pow(p.image_px.y() - k.c.cy, 2);
      }
      const double nn = static_cast<double>(obs.size());
      const double sigma_a = 0.05 * std::sqrt(nn / x2 + nn / y2) / std::sqrt(nn);
      bound_deg = std::sqrt(10.0 * sigma_a) / kDeg;
      std::printf("[ measured ] untilted camera, plane, 0.05 px: tilt %.2f deg (bound %.2f)\n",
                  axis_deg, bound_deg);
    }
    EXPECT_LT(axis_deg, bound_deg) << k.what << ": optical axis";
  }
}

TEST(WeakPerspectiveTest, WithoutDistortionKappaIsZero) {
  Camera c;
  c.k = 0.0;
  CalibrationOptions o = optionsFor(c);
  o.estimate_distortion = false;
  auto r = calibrateWeakPerspective(observe(c, coplanarGrid()), o);
  ASSERT_TRUE(r) << r.error().message();
  EXPECT_EQ(r->model.kappa1_per_um2, 0.0);
  expectExact(*r, c, "no distortion");
}

WeakPerspectiveModel modelOf(const Camera& c) {
  WeakPerspectiveModel m;
  m.M = c.M;
  m.kappa1_per_um2 = c.k;
  m.R = matrix47(c.alpha_deg, c.beta_deg, c.gamma_deg);
  m.tx_um = c.tx;
  m.ty_um = c.ty;
  m.pixel_um = c.pixel;
  m.cx_px = c.cx;
  m.cy_px = c.cy;
  return m;
}

TEST(WeakPerspectiveTest, ProjectionMatchesTheIndependentModelAndUndistortInvertsIt) {
  for (double k : {1e-10, -2e-10, 0.0}) {
    Camera c;
    c.k = k;
    const WeakPerspectiveModel m = modelOf(c);
    for (const Eigen::Vector3d& p : twoLayerGrid()) {
      const Eigen::Vector2d px = m.projectPx(p);
      EXPECT_NEAR((px - forward(c, p)).norm(), 0.0, 1e-9) << "k=" << k;
      const Eigen::Vector2d undistorted =
          c.M * (m.R.topRows<2>() * p + Eigen::Vector2d(c.tx, c.ty));
      EXPECT_NEAR((m.undistortUm(px) - undistorted).norm(), 0.0, 1e-8) << "k=" << k;
    }
  }
  // Beyond the fold of a barrel distortion there is no image point.
  Camera c;
  c.k = -1e-6;
  EXPECT_FALSE(modelOf(c).projectPx(Eigen::Vector3d(500, 0, 0)).allFinite());
}

TEST(WeakPerspectiveTest, JacobianMatchesFiniteDifferences) {
  Camera c;
  c.k = 3e-10;  // stronger than the default, so that the distortion term matters
  const WeakPerspectiveModel m = modelOf(c);
  for (const Eigen::Vector3d& p : {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(500, -400, 30),
                                   Eigen::Vector3d(-320, 210, -80)}) {
    const Eigen::Matrix<double, 2, 3> J = m.jacobianPxPerUm(p);
    const double h = 1e-2;
    for (int j = 0; j < 3; ++j) {
      const Eigen::Vector3d d = h * Eigen::Vector3d::Unit(j);
      const Eigen::Vector2d fd = (m.projectPx(p + d) - m.projectPx(p - d)) / (2 * h);
      EXPECT_NEAR((J.col(j) - fd).norm(), 0.0, 1e-8) << "column " << j << " at " << p.transpose();
    }
  }
  // At the image centre and without distortion it is M / pixel times the rotation's rows.
  Camera flat;
  flat.k = 0;
  const WeakPerspectiveModel f = modelOf(flat);
  EXPECT_NEAR((f.jacobianPxPerUm({1, 2, 3}) - (flat.M / flat.pixel) * f.R.topRows<2>()).norm(), 0.0,
              1e-12);
  EXPECT_NEAR(f.umPerPx(), flat.pixel / flat.M, 1e-15);
}

TEST(WeakPerspectiveTest, JsonRoundTrip) {
  const WeakPerspectiveModel m = modelOf(Camera{});
  const nlohmann::json j = m.toJson();
  for (const char* key : {"M", "kappa1_per_um2", "alpha_deg", "beta_deg", "gamma_deg", "tx_um",
                          "ty_um", "pixel_um", "cx_px", "cy_px", "R"}) {
    EXPECT_TRUE(j.contains(key)) << key;
  }
  EXPECT_NEAR(j["alpha_deg"].get<double>(), 2.4, 1e-12);
  auto back = WeakPerspectiveModel::fromJson(nlohmann::json::parse(j.dump()));
  ASSERT_TRUE(back) << back.error().message();
  EXPECT_EQ(back->M, m.M);
  EXPECT_EQ(back->kappa1_per_um2, m.kappa1_per_um2);
  EXPECT_EQ(back->R, m.R);
  EXPECT_EQ(back->tx_um, m.tx_um);
  EXPECT_EQ(back->ty_um, m.ty_um);
  EXPECT_EQ(back->pixel_um, m.pixel_um);
  EXPECT_EQ(back->cx_px, m.cx_px);
  EXPECT_EQ(back->cy_px, m.cy_px);
  // Without "R", the angles give it.
  nlohmann::json no_r = j;
  no_r.erase("R");
  auto from_angles = WeakPerspectiveModel::fromJson(no_r);
  ASSERT_TRUE(from_angles) << from_angles.error().message();
  EXPECT_NEAR((from_angles->R - m.R).norm(), 0.0, 1e-14);
  // A calibration result serializes its model and statistics.
  auto r = calibrateWeakPerspective(observe(Camera{}, coplanarGrid()), optionsFor(Camera{}));
  ASSERT_TRUE(r);
  const nlohmann::json rj = r->toJson();
  EXPECT_TRUE(rj["coplanar"].get<bool>());
  EXPECT_TRUE(rj["reprojection"].contains("rms_px"));
  EXPECT_TRUE(WeakPerspectiveModel::fromJson(rj["model"]));
}

TEST(WeakPerspectiveTest, JsonErrorsNameTheField) {
  const nlohmann::json good = modelOf(Camera{}).toJson();
  auto expectError = [](const nlohmann::json& j, const std::string& needle) {
    auto m = WeakPerspectiveModel::fromJson(j);
    ASSERT_FALSE(m) << needle;
    EXPECT_EQ(m.error().code(), ErrorCode::InvalidArgument);
    EXPECT_NE(m.error().message().find(needle), std::string::npos) << m.error().message();
  };
  nlohmann::json j = good;
  j.erase("M");
  expectError(j, "missing field \"M\"");
  j = good;
  j["M"] = -2.0;
  expectError(j, "\"M\" = -2 must be > 0");
  j = good;
  j["pixel_um"] = 0.0;
  expectError(j, "\"pixel_um\" = 0 must be > 0");
  j = good;
  j["kappa1_per_um2"] = "small";
  expectError(j, "\"kappa1_per_um2\" is not a number");
  j = good;
  j["ty_um"] = std::nan("");
  expectError(j, "\"ty_um\"");
  j = good;
  j["R"] = {{1, 0, 0}, {0, 1, 0}};
  expectError(j, "\"R\" is not a 3x3");
  j = good;
  j["R"] = {{1, 0, 0}, {0, 1, 0}, {0, 0, -1}};
  expectError(j, "\"R\" is not a rotation");
  j = good;
  j.erase("R");
  j.erase("gamma_deg");
  expectError(j, "missing field \"gamma_deg\"");
  expectError(nlohmann::json::array(), "not a JSON object");
}

void expectRefused(const std::vector<Correspondence>& pts, const CalibrationOptions& o,
                   const std::string& needle) {
  auto r = calibrateWeakPerspective(pts, o);
  ASSERT_FALSE(r) << needle;
  EXPECT_EQ(r.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(r.error().message().find(needle), std::string::npos) << r.error().message();
}

TEST(WeakPerspectiveTest, DegenerateInputsAreRefusedWithTheCause) {
  const Camera c;
  const auto pts = observe(c, coplanarGrid());
  const CalibrationOptions o = optionsFor(c);

  expectRefused({pts.begin(), pts.begin() + 5}, o, "at least 6 correspondences, got 5");

  auto nan_world = pts;
  nan_world[3].world_um.y() = std::nan("");
  expectRefused(nan_world, o, "correspondence 3: world_um = (");
  expectRefused(nan_world, o, "nan");
  auto inf_image = pts;
  inf_image[7].image_px.x() = INFINITY;
  expectRefused(inf_image, o, "correspondence 7: image_px = (inf");

  for (double bad : {0.0, -4.65, std::nan("")}) {
    CalibrationOptions b = o;
    b.pixel_um = bad;
    expectRefused(pts, b, "pixel_um = ");
  }
  CalibrationOptions bad_centre = o;
  bad_centre.cx_px = std::nan("");
  expectRefused(pts, bad_centre, "image centre");

  // Collinear world points (one row of the grid).
  std::vector<Eigen::Vector3d> row;
  for (int i = 0; i < 11; ++i) {
    row.emplace_back(-550 + 110 * i, 0, 0);
  }
  expectRefused(observe(c, row), o, "world points are collinear");
  std::vector<Correspondence> same(8, pts[0]);
  expectRefused(same, o, "coincide");

  // Every image point on one line through the image centre (a pattern seen edge-on through the
  // centre, or mislabelled data): the RAC cannot give the rotation.
  auto radial = pts;
  for (Correspondence& p : radial) {
    const double s = 0.3 * p.world_um.x() + 0.1 * p.world_um.y();
    p.image_px = Eigen::Vector2d(c.cx, c.cy) + s * Eigen::Vector2d(std::cos(0.5), std::sin(0.5));
  }
  expectRefused(radial, o, "one line through the image centre");
  std::vector<Correspondence> centred = pts;
  for (Correspondence& p : centred) {
    p.image_px = Eigen::Vector2d(c.cx, c.cy);
  }
  expectRefused(centred, o, "observed at the image centre");

  // Six points off one plane: the 3-D RAC has 8 unknowns up to scale.
  const auto deep = observe(c, twoLayerGrid());
  std::vector<Correspondence> six = {deep[0], deep[10], deep[50], deep[99], deep[120], deep[150]};
  expectRefused(six, o, "needs at least 7 points");

  // A prior that is not a rotation.
  CalibrationOptions bad_prior = o;
  bad_prior.prior_R = 2.0 * Eigen::Matrix3d::Identity();
  expectRefused(pts, bad_prior, "prior_R is not a rotation");
}

}  // namespace
}  // namespace umanip::calib
