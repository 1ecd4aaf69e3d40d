// SPDX-License-Identifier: GPL-3.0-or-later
// Bad calibration input is refused with an error naming the problem (issue 14): too few points,
// collinear or repeated points, a NaN. The outlier rule drops exactly the disturbed points and
// fails when too many are; the parameters' reported standard deviations agree with their spread
// over noise draws. Synthetic data from a known model (projectPx; the solver's conventions are
// checked against an independent forward model in WeakPerspectiveTest).
#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <tuple>
#include <vector>

#include <gtest/gtest.h>

#include "core/calibration/Rotation.h"
#include "core/calibration/WeakPerspective.h"

namespace umanip::calib {
namespace {

constexpr double kDeg = M_PI / 180.0;

WeakPerspectiveModel truth() {
  WeakPerspectiveModel m;
  m.M = 3.6;
  m.kappa1_per_um2 = 1e-10;
  m.R = rotationFromAngles(2.4 * kDeg, 0.9 * kDeg, -1.3 * kDeg);
  m.tx_um = -12;
  m.ty_um = 8;
  m.pixel_um = 4.65;
  m.cx_px = 511.5;
  m.cy_px = 383.5;
  return m;
}

CalibrationOptions options() {
  CalibrationOptions o;
  o.pixel_um = 4.65;
  o.cx_px = 511.5;
  o.cy_px = 383.5;
  return o;
}

/// An n x n grid on `layers` heights over about 600 px of the view, image noise sigma_px.
std::vector<Correspondence> grid(int n, int layers, double sigma_px, std::mt19937& rng) {
  const WeakPerspectiveModel m = truth();
  std::normal_distribution<double> noise(0.0, sigma_px);
  std::vector<Correspondence> pts;
  for (int l = 0; l < layers; ++l) {
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        Correspondence c;
        c.world_um = {-400.0 + 800.0 * i / (n - 1), -300.0 + 600.0 * j / (n - 1), 40.0 * l};
        c.image_px = m.projectPx(c.world_um) + Eigen::Vector2d(noise(rng), noise(rng));
        pts.push_back(c);
      }
    }
  }
  return pts;
}

void expectRefused(const std::vector<Correspondence>& pts, const std::string& words) {
  auto r = calibrateWeakPerspective(pts, options());
  ASSERT_FALSE(r) << "accepted bad input (" << words << ")";
  EXPECT_EQ(r.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(r.error().message().find(words), std::string::npos) << r.error().message();
}

TEST(CalibrationInput, FewerPointsThanTheModelNeedsAreRefused) {
  std::mt19937 rng(1);
  auto pts = grid(4, 1, 0.0, rng);
  pts.resize(5);
  expectRefused(pts, "needs at least 6 correspondences, got 5");
  // Six points off one plane: the 3-D radial alignment needs seven.
  auto pts3 = grid(4, 2, 0.0, rng);
  std::vector<Correspondence> six = {pts3[0], pts3[6], pts3[9], pts3[17], pts3[23], pts3[30]};
  expectRefused(six, "needs at least 7 points");
}

TEST(CalibrationInput, CollinearPointsAreRefused) {
  std::vector<Correspondence> pts;
  const WeakPerspectiveModel m = truth();
  for (int i = 0; i < 10; ++i) {
    Correspondence c;
    c.world_um = {-300.0 + 60.0 * i, 20.0 + 30.0 * i, 0.0};
    c.image_px = m.projectPx(c.world_um);
    pts.push_back(c);
  }
  expectRefused(pts, "collinear");
}

TEST(CalibrationInput, ARepeatedPointIsRefused) {
  std::mt19937 rng(2);
  auto pts = grid(5, 1, 0.02, rng);
  Correspondence again = pts[7];
  again.image_px += Eigen::Vector2d(0.3, -0.2);
  pts.push_back(again);
  expectRefused(pts, "correspondences 7 and 25 repeat the world point");
}

TEST(CalibrationInput, ANaNIsRefusedNamingTheCorrespondence) {
  std::mt19937 rng(3);
  auto pts = grid(5, 1, 0.02, rng);
  pts[12].image_px.x() = std::nan("");
  expectRefused(pts, "correspondence 12: image_px");
  pts = grid(5, 1, 0.02, rng);
  pts[3].world_um.z() = std::numeric_limits<double>::infinity();
  expectRefused(pts, "correspondence 3: world_um");
}

TEST(CalibrationInput, TheOutlierRuleDropsExactlyTheDisturbedPoints) {
  std::mt19937 rng(4);
  auto pts = grid(6, 2, 0.05, rng);
  pts[9].image_px += Eigen::Vector2d(3.0, 0.0);    // a speck on the tip
  pts[40].image_px += Eigen::Vector2d(-1.5, 2.0);  // a sphere in the way
  OutlierRule rule;
  auto r = calibrateRejectingOutliers(pts, options(), rule);
  ASSERT_TRUE(r) << r.status().toString();
  std::vector<std::size_t> out = r->outliers;
  std::sort(out.begin(), out.end());
  EXPECT_EQ(out, (std::vector<std::size_t>{9, 40}));
  EXPECT_EQ(r->used.size(), pts.size() - 2);
  EXPECT_NEAR(r->result.model.M, 3.6, 3.6 * 1e-4);
  EXPECT_NE(rule.describe().find("5 x the median error"), std::string::npos) << rule.describe();
}

TEST(CalibrationInput, TooManyOutliersFailNamingTheRule) {
  // 8 of 25 points thrown 40 px off in random directions (the feature mislocated, not a few points
  // disturbed): more than the fifth the rule may drop. The rule is for a few disturbed points: a
  // third or more thrown off coherently would pull the least-squares fit itself.
  std::mt19937 rng(5);
  auto pts = grid(5, 1, 0.05, rng);
  std::uniform_real_distribution<double> angle(0.0, 2.0 * M_PI);
  for (std::size_t i = 0; i < pts.size(); i += 3) {
    if (i == 24) {
      break;
    }
    const double a = angle(rng);
    pts[i].image_px += 40.0 * Eigen::Vector2d(std::cos(a), std::sin(a));
  }
  auto r = calibrateRejectingOutliers(pts, options(), OutlierRule{});
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message().find("outliers (at most 5 may be"), std::string::npos)
      << r.error().message();
}

TEST(CalibrationInput, ReportedUncertaintiesAgreeWithTheSpreadOverNoise) {
  // 300 noise draws of a two-layer 7 x 7 pattern at 0.05 px: the reported standard deviation of M,
  // alpha and t_x against their sample standard deviation (a factor of 1.3 either way: the sample
  // standard deviation of 300 draws is good to about 4 %, and the linearised covariance holds at
  // this noise).
  std::mt19937 rng(6);
  const int trials = 300;
  std::vector<double> m, a, t;
  double rep_m = 0.0, rep_a = 0.0, rep_t = 0.0;
  for (int k = 0; k < trials; ++k) {
    auto r = calibrateWeakPerspective(grid(7, 2, 0.05, rng), options());
    ASSERT_TRUE(r) << r.status().toString();
    ASSERT_TRUE(r->uncertainty);
    m.push_back(r->model.M);
    a.push_back(r->model.anglesDeg()(0));
    t.push_back(r->model.tx_um);
    rep_m += r->uncertainty->M / trials;
    rep_a += r->uncertainty->alpha_deg / trials;
    rep_t += r->uncertainty->tx_um / trials;
    EXPECT_NEAR(r->uncertainty->sigma_px, 0.05, 0.01);
  }
  auto sd = [](const std::vector<double>& v) {
    double mean = 0.0, s2 = 0.0;
    for (double x : v) {
      mean += x / v.size();
    }
    for (double x : v) {
      s2 += (x - mean) * (x - mean) / (v.size() - 1);
    }
    return std::sqrt(s2);
  };
  for (auto [name, reported, spread] :
       {std::tuple{"M", rep_m, sd(m)}, std::tuple{"alpha", rep_a, sd(a)},
        std::tuple{"tx", rep_t, sd(t)}}) {
    EXPECT_GT(reported, spread / 1.3) << name;
    EXPECT_LT(reported, spread * 1.3) << name;
  }
}

}  // namespace
}  // namespace umanip::calib
