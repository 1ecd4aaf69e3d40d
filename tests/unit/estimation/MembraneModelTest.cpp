// SPDX-License-Identifier: GPL-3.0-or-later
// core/estimation/MembraneModel: the batch fit recovers known (m, b, k1, k2) from noisy synthetic
// series; m is reported unobservable under constant-speed loading; the online RLS form agrees;
// bad input is refused with the problem named.
//
// Tolerances: from the noise, not tuned. The expected standard error of each parameter is the
// least-squares one, cov = sigma_eff^2 (Phi^T Phi)^-1 with Phi the noise-free regressor (exact
// derivatives), and sigma_eff^2 = sigma_F^2 + sigma_x^2 (k1^2 + (b g_v)^2 + (m g_a)^2), the force
// noise plus the encoder noise carried through the stiffness term and the Savitzky-Golay
// derivatives (g_v, g_a: derivativeNoiseGain). A parameter must lie within 5 expected standard
// errors of the truth (a false failure once in ~1.7 million per parameter for Gaussian errors),
// and the fit's own standard error must be within a factor 2 of the expected one.
#include <cmath>
#include <random>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>

#include "core/estimation/MembraneModel.h"

namespace umanip::est {
namespace {

struct Series {
  std::vector<double> t, x, v, a, f;  // f noisy; x noisy
  Eigen::MatrixXd phi_true;           // exact regressor rows
};

const MembraneParams kTruth{0.05, 1.2, 5.9, 4e-5};

/// x(t) = A (1 - cos w t) + c t: all four terms excited.
Series sinusoid(double rate, double duration, double sigma_f, double sigma_x, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  const double A = 20.0, w = 2.0 * M_PI * 0.5, c = 3.0;
  Series s;
  const int n = static_cast<int>(duration * rate);
  s.phi_true.resize(n, 4);
  for (int i = 0; i < n; ++i) {
    const double t = i / rate;
    const double x = A * (1.0 - std::cos(w * t)) + c * t;
    const double v = A * w * std::sin(w * t) + c;
    const double a = A * w * w * std::cos(w * t);
    s.t.push_back(t);
    s.x.push_back(x + sigma_x * g(rng));
    s.f.push_back(predictForce(kTruth, x, v, a) + sigma_f * g(rng));
    s.phi_true.row(i) = membraneRegressor(x, v, a).transpose();
  }
  return s;
}

/// The thesis's trapezoid: in at speed, back at the same speed (m = 0 in the truth).
Series trapezoid(const MembraneParams& p, double rate, double speed, double x_max, double sigma_f,
                 double sigma_x, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0.0, 1.0);
  Series s;
  const double T = x_max / speed;
  const int n = static_cast<int>(2.0 * T * rate);
  s.phi_true.resize(n, 4);
  for (int i = 0; i < n; ++i) {
    const double t = (i + 0.5) / rate;
    const double x = t < T ? speed * t : speed * (2.0 * T - t);
    const double v = t < T ? speed : -speed;
    s.t.push_back(t);
    s.x.push_back(x + sigma_x * g(rng));
    s.f.push_back(predictForce(p, x, v, 0.0) + sigma_f * g(rng));
    s.phi_true.row(i) = membraneRegressor(x, v, 0.0).transpose();
  }
  return s;
}

/// Expected standard errors of the kept parameters (others NaN).
Eigen::Vector4d expectedSe(const Eigen::MatrixXd& phi, const std::vector<bool>& use,
                           const std::array<bool, 4>& kept, const MembraneParams& p,
                           const LocalPolyOptions& o, double rate, double sigma_f, double sigma_x) {
  const auto [gv, ga] = derivativeNoiseGain(o, rate);
  const double s2 =
      sigma_f * sigma_f + sigma_x * sigma_x *
                              (p.k1_uN_per_um * p.k1_uN_per_um + std::pow(p.b_uN_s_per_um * gv, 2) +
                               std::pow(p.m_uN_s2_per_um * ga, 2));
  std::vector<int> cols;
  for (int j = 0; j < 4; ++j) {
    if (kept[static_cast<std::size_t>(j)]) {
      cols.push_back(j);
    }
  }
  std::vector<int> rows;
  for (int i = 0; i < phi.rows(); ++i) {
    if (use.empty() || use[static_cast<std::size_t>(i)]) {
      rows.push_back(i);
    }
  }
  Eigen::MatrixXd A(rows.size(), cols.size());
  for (std::size_t r = 0; r < rows.size(); ++r) {
    for (std::size_t c = 0; c < cols.size(); ++c) {
      A(static_cast<Eigen::Index>(r), static_cast<Eigen::Index>(c)) = phi(rows[r], cols[c]);
    }
  }
  const Eigen::MatrixXd cov = s2 * (A.transpose() * A).inverse();
  Eigen::Vector4d se = Eigen::Vector4d::Constant(std::nan(""));
  for (std::size_t c = 0; c < cols.size(); ++c) {
    se(cols[c]) = std::sqrt(cov(static_cast<Eigen::Index>(c), static_cast<Eigen::Index>(c)));
  }
  return se;
}

void expectRecovered(const MembraneFit& fit, const MembraneParams& truth,
                     const Eigen::Vector4d& se_expected) {
  const Eigen::Vector4d got = fit.params.vector();
  const Eigen::Vector4d want = truth.vector();
  for (int j = 0; j < 4; ++j) {
    if (!fit.observable[static_cast<std::size_t>(j)]) {
      continue;
    }
    SCOPED_TRACE(kMembraneParamNames[static_cast<std::size_t>(j)]);
    EXPECT_NEAR(got(j), want(j), 5.0 * se_expected(j));
    EXPECT_GT(fit.se[static_cast<std::size_t>(j)], 0.5 * se_expected(j));
    EXPECT_LT(fit.se[static_cast<std::size_t>(j)], 2.0 * se_expected(j));
  }
}

TEST(MembraneModel, DerivativesOfAPolynomialAreExactAndTheNoiseGainMatches) {
  const double rate = 30.0;
  std::vector<double> x;
  for (int i = 0; i < 40; ++i) {
    const double t = i / rate;
    x.push_back(2.0 + 5.0 * t - 3.0 * t * t);
  }
  auto k = differentiate(x, rate);
  ASSERT_TRUE(k) << k.error().toString();
  for (int i = 0; i < 40; ++i) {  // the ends too: a shifted window of the same size
    EXPECT_NEAR(k->v_um_s[static_cast<std::size_t>(i)], 5.0 - 6.0 * i / rate, 1e-9);
    EXPECT_NEAR(k->a_um_s2[static_cast<std::size_t>(i)], -6.0, 1e-8);
  }
  // The gain against a Monte-Carlo estimate on white noise.
  std::mt19937_64 rng(3);
  std::normal_distribution<double> g(0.0, 1.0);
  std::vector<double> noise(4000);
  for (double& e : noise) {
    e = g(rng);
  }
  auto kn = differentiate(noise, rate);
  ASSERT_TRUE(kn);
  double sv = 0.0, sa = 0.0;
  const int h = LocalPolyOptions{}.half_window;
  int n = 0;
  for (std::size_t i = static_cast<std::size_t>(h); i + static_cast<std::size_t>(h) < noise.size();
       ++i, ++n) {
    sv += kn->v_um_s[i] * kn->v_um_s[i];
    sa += kn->a_um_s2[i] * kn->a_um_s2[i];
  }
  const auto [gv, ga] = derivativeNoiseGain({}, rate);
  // ~4000 samples: the rms is known to a few percent (correlated neighbours: allow 10 %).
  EXPECT_NEAR(std::sqrt(sv / n), gv, 0.1 * gv);
  EXPECT_NEAR(std::sqrt(sa / n), ga, 0.1 * ga);
}

TEST(MembraneModel, RecoversAllFourParametersWhenAccelerationIsExcited) {
  const double rate = 100.0, sf = 0.3, sx = 0.005;
  const Series s = sinusoid(rate, 10.0, sf, sx, 11);
  MembraneFitOptions o;
  o.derivative = {6, 4};  // order 4: the derivative bias on a 0.5 Hz sine is far below the noise
  auto fit = fitMembrane(s.f, s.x, rate, {}, o);
  ASSERT_TRUE(fit) << fit.error().toString();
  EXPECT_TRUE(fit->notes.empty());
  for (bool ob : fit->observable) {
    EXPECT_TRUE(ob);
  }
  expectRecovered(*fit, kTruth,
                  expectedSe(s.phi_true, {}, fit->observable, kTruth, o.derivative, rate, sf, sx));
  // Force reconstruction: the residual is the noise (within 20 %).
  const auto [gv, ga] = derivativeNoiseGain(o.derivative, rate);
  const double s_eff =
      std::sqrt(sf * sf + sx * sx * (5.9 * 5.9 + std::pow(1.2 * gv, 2) + std::pow(0.05 * ga, 2)));
  EXPECT_NEAR(fit->residual_rms_uN, s_eff, 0.2 * s_eff);
  ASSERT_EQ(fit->predicted_uN.size(), s.f.size());
}

TEST(MembraneModel, ConstantSpeedLoadingLeavesTheMassUnobservable) {
  const double rate = 30.0, sf = 0.1, sx = 0.005;
  const MembraneParams truth{0.0, 1.2, 5.9, 4e-5};
  const Series s = trapezoid(truth, rate, 5.0, 120.0, sf, sx, 5);
  // The reversal: the smoothed x' is wrong within one window of it (a smoothing artefact, not
  // noise): those samples are left out of the fit, as the compression task does.
  const LocalPolyOptions d;
  const double t_rev = 120.0 / 5.0;
  std::vector<bool> use(s.t.size());
  for (std::size_t i = 0; i < s.t.size(); ++i) {
    use[i] = std::abs(s.t[i] - t_rev) > (d.half_window + 1) / rate;
  }
  auto fit = fitMembrane(s.f, s.x, rate, use);
  ASSERT_TRUE(fit) << fit.error().toString();
  // The position noise estimated from the data (MAD about the smoothing; 2400 samples: ~3 %).
  EXPECT_NEAR(fit->position_noise_um, sx, 0.2 * sx);
  EXPECT_FALSE(fit->observable[0]);
  EXPECT_TRUE(std::isnan(fit->se[0]));
  EXPECT_EQ(fit->params.m_uN_s2_per_um, 0.0);
  ASSERT_EQ(fit->notes.size(), 1U);
  EXPECT_NE(fit->notes[0].find("m unobservable"), std::string::npos) << fit->notes[0];
  EXPECT_TRUE(fit->observable[1] && fit->observable[2] && fit->observable[3]);
  expectRecovered(*fit, truth,
                  expectedSe(s.phi_true, use, fit->observable, truth, d, rate, sf, sx));

  // With the reversal in the fit, m's column is the smoothed spike there: still unobservable (a
  // handful of samples), and the other parameters stay within a few percent.
  auto all = fitMembrane(s.f, s.x, rate);
  ASSERT_TRUE(all);
  EXPECT_FALSE(all->observable[0]);
  EXPECT_NEAR(all->params.k1_uN_per_um, 5.9, 0.05 * 5.9);
}

TEST(MembraneModel, OnlineEstimatorConvergesToTheTruth) {
  const double rate = 100.0, sf = 0.3, sx = 0.005;
  const Series s = sinusoid(rate, 10.0, sf, sx, 23);
  const LocalPolyOptions d{6, 4};
  auto est = OnlineMembraneEstimator::create(rate, d, 1.0, 1e-9);
  ASSERT_TRUE(est) << est.error().toString();
  for (std::size_t i = 0; i < s.f.size(); ++i) {
    auto u = est->update(s.f[i], s.x[i]);
    ASSERT_TRUE(u) << u.error().toString();
  }
  EXPECT_EQ(est->updates(), static_cast<long>(s.f.size()) - 2 * d.half_window);
  // The online fit uses the centred derivatives of the interior samples: the batch standard
  // errors (all four observable) apply.
  const Eigen::Vector4d se =
      expectedSe(s.phi_true, {}, {true, true, true, true}, kTruth, d, rate, sf, sx);
  const Eigen::Vector4d got = est->params().vector();
  // Its own standard errors (the window's live uncertainty) agree with the expected ones within a
  // factor 2, as the batch fit's must.
  const std::array<double, 4> own = est->standardErrors();
  for (int j = 0; j < 4; ++j) {
    SCOPED_TRACE(kMembraneParamNames[static_cast<std::size_t>(j)]);
    EXPECT_NEAR(got(j), kTruth.vector()(j), 5.0 * se(j));
    EXPECT_GT(own[static_cast<std::size_t>(j)], 0.5 * se(j));
    EXPECT_LT(own[static_cast<std::size_t>(j)], 2.0 * se(j));
  }
  EXPECT_FALSE(est->update(std::nan(""), 1.0));

  // Samples marked not to fit (as given, or after the fact) fill the window but are not fitted.
  auto skip = OnlineMembraneEstimator::create(rate, d, 1.0, 1e-9);
  ASSERT_TRUE(skip);
  for (std::size_t i = 0; i < 100; ++i) {
    ASSERT_TRUE(skip->update(s.f[i], s.x[i], i % 10 != 0));
  }
  skip->excludeRecent(3);  // samples 97-99: not fitted yet (the lag is half_window = 6)
  for (std::size_t i = 100; i < 120; ++i) {
    ASSERT_TRUE(skip->update(s.f[i], s.x[i]));
  }
  // Centres 6..113 were fitted: 108, minus 10, 20, ..., 90 (added with fit = false) and 97-99.
  EXPECT_EQ(skip->updates(), 108 - 9 - 3);
}

TEST(MembraneModel, BadInputIsRefusedWithTheProblemNamed) {
  std::vector<double> x(30, 1.0), f(30, 1.0);
  for (std::size_t i = 0; i < x.size(); ++i) {
    x[i] = 0.1 * static_cast<double>(i);
  }
  auto r = fitMembrane(f, std::vector<double>(29, 1.0), 30.0);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message().find("force_uN has 30 samples but x_um has 29"), std::string::npos)
      << r.error().message();
  auto xn = x;
  xn[7] = std::nan("");
  r = fitMembrane(f, xn, 30.0);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message().find("x_um[7]"), std::string::npos) << r.error().message();
  auto fn = f;
  fn[3] = INFINITY;
  r = fitMembrane(fn, x, 30.0);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message().find("force_uN[3]"), std::string::npos) << r.error().message();
  r = fitMembrane(std::vector<double>(5, 1.0), std::vector<double>(5, 1.0), 30.0);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message().find("fewer than the derivative window"), std::string::npos)
      << r.error().message();
  std::vector<bool> use(30, false);
  use[0] = use[1] = use[2] = true;
  r = fitMembrane(f, x, 30.0, use);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message().find("3 samples used, fewer than min_samples=12"),
            std::string::npos)
      << r.error().message();
  r = fitMembrane(f, x, 0.0);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message().find("rate_hz=0"), std::string::npos) << r.error().message();
  MembraneFitOptions o;
  o.derivative.order = 1;
  r = fitMembrane(f, x, 30.0, {}, o);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message().find("order=1"), std::string::npos) << r.error().message();
  // Nothing moves: no parameter is observable.
  r = fitMembrane(f, std::vector<double>(30, 0.0), 30.0);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message().find("no parameter is observable"), std::string::npos)
      << r.error().message();
  EXPECT_FALSE(OnlineMembraneEstimator::create(30.0, {}, 1.5));
}

}  // namespace
}  // namespace umanip::est
