// SPDX-License-Identifier: GPL-3.0-or-later
// core/estimation/Rls: the recursion equals the batch weighted least-squares solution with the
// prior counted once; forgetting tracks a step change in the number of updates lambda predicts;
// the prior's weight stays delta; bad input is refused with the field named.
#include <cmath>
#include <random>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>

#include "core/estimation/Rls.h"

namespace umanip::est {
namespace {

struct Sample {
  Eigen::MatrixXd phi;
  Eigen::VectorXd y;
  double lambda;
};

/// The minimiser of sum_k beta(t,k) |y_k - phi_k^T theta|^2 + sum_i delta_i (theta_i - theta0_i)^2,
/// beta(t,k) = lambda_{k+1} ... lambda_t, by a QR solve of the stacked, square-root-weighted rows
/// (independent of the normal equations the recursion accumulates).
Eigen::VectorXd batchSolve(const std::vector<Sample>& s, std::size_t t,
                           const Eigen::VectorXd& theta0, const Eigen::VectorXd& delta) {
  const Eigen::Index n = theta0.size();
  const Eigen::Index m = s[0].y.size();
  const Eigen::Index rows = static_cast<Eigen::Index>(t) * m + n;
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(rows, n);
  Eigen::VectorXd b = Eigen::VectorXd::Zero(rows);
  for (std::size_t k = 0; k < t; ++k) {
    double beta = 1.0;
    for (std::size_t j = k + 1; j < t; ++j) {
      beta *= s[j].lambda;
    }
    const double w = std::sqrt(beta);
    A.block(static_cast<Eigen::Index>(k) * m, 0, m, n) = w * s[k].phi.transpose();
    b.segment(static_cast<Eigen::Index>(k) * m, m) = w * s[k].y;
  }
  for (Eigen::Index i = 0; i < n; ++i) {
    A(static_cast<Eigen::Index>(t) * m + i, i) = std::sqrt(delta(i));
    b(static_cast<Eigen::Index>(t) * m + i) = std::sqrt(delta(i)) * theta0(i);
  }
  return A.colPivHouseholderQr().solve(b);
}

TEST(Rls, EqualsBatchWeightedLeastSquaresWithThePriorCountedOnce) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> g(0.0, 1.0);
  std::uniform_real_distribution<double> lam(0.6, 1.0);
  const int n = 5, m = 2;
  Eigen::VectorXd truth(n), theta0(n), delta(n);
  truth << 1.5, -2.0, 0.3, 4.0, -0.7;
  theta0 << 1.0, 0.0, 0.0, 3.0, 0.0;
  delta << 0.5, 2.0, 0.1, 1.0, 3.0;
  auto rls = Rls::create(n, m, theta0, delta);
  ASSERT_TRUE(rls) << rls.error().toString();
  std::vector<Sample> samples;
  for (int t = 0; t < 40; ++t) {
    Sample s{Eigen::MatrixXd(n, m), Eigen::VectorXd(m), t < 20 ? lam(rng) : 1.0};
    for (Eigen::Index i = 0; i < s.phi.size(); ++i) {
      s.phi.data()[i] = g(rng);
    }
    s.y = s.phi.transpose() * truth;
    for (Eigen::Index i = 0; i < m; ++i) {
      s.y(i) += 0.1 * g(rng);
    }
    samples.push_back(s);
    auto u = rls->update(s.phi, s.y, s.lambda);
    ASSERT_TRUE(u) << u.error().toString();
    const Eigen::VectorXd batch = batchSolve(samples, samples.size(), theta0, delta);
    EXPECT_LT((rls->theta() - batch).norm(), 1e-9 * (1.0 + batch.norm())) << "t=" << t;
    EXPECT_NEAR(u->posterior_error.norm(), (s.y - s.phi.transpose() * batch).norm(), 1e-9);
  }
  EXPECT_EQ(rls->updates(), 40);
}

TEST(Rls, BeforeAnyDataTheEstimateIsThePrior) {
  Eigen::VectorXd theta0(2);
  theta0 << 3.0, -1.0;
  auto rls = Rls::create(2, 1, theta0, 1e-3);
  ASSERT_TRUE(rls);
  EXPECT_EQ(rls->theta(), theta0);
  // One sample excites only the first parameter: the second stays at its prior.
  Eigen::MatrixXd phi(2, 1);
  phi << 1.0, 0.0;
  ASSERT_TRUE(rls->update(phi, Eigen::VectorXd::Constant(1, 5.0), 1.0));
  EXPECT_NEAR(rls->theta()(0), (5.0 + 1e-3 * 3.0) / (1.0 + 1e-3), 1e-12);
  EXPECT_DOUBLE_EQ(rls->theta()(1), -1.0);
}

// theta = (W theta_data + delta theta0) / (W + delta), W = sum of the forgetting weights: the prior
// keeps its weight delta at every step whatever lambda is. The thesis's (4.37)-(4.38) would give
// the prior delta / (1 - lambda) = 2 here after a few steps, and the estimate 1.0 instead of 4/3.
TEST(Rls, ThePriorWeightDoesNotGrowWithTime) {
  const double lambda = 0.5, delta = 1.0, truth = 2.0;
  auto rls = Rls::create(1, 1, Eigen::VectorXd::Zero(1), delta);
  ASSERT_TRUE(rls);
  const Eigen::MatrixXd phi = Eigen::MatrixXd::Ones(1, 1);
  double W = 0.0;
  for (int t = 1; t <= 1000; ++t) {
    ASSERT_TRUE(rls->update(phi, Eigen::VectorXd::Constant(1, truth), lambda));
    W = lambda * W + 1.0;
    EXPECT_NEAR(rls->theta()(0), W * truth / (W + delta), 1e-12) << "t=" << t;
    EXPECT_NEAR(rls->weightSum(), W, 1e-12);
  }
  EXPECT_NEAR(rls->theta()(0), 4.0 / 3.0, 1e-12);
  EXPECT_NEAR(rls->information()(0, 0), 1.0 / (1.0 - lambda), 1e-12);
  EXPECT_DOUBLE_EQ(rls->delta()(0), delta);
}

// With the same excitation every step (phi = I), the old data's share of R after k updates is
// lambda^k exactly (once the memory is full), so the error is lambda^k |step|: within eps after
// k_eps = ceil(ln eps / ln lambda) updates and not one update earlier.
TEST(Rls, ForgettingTracksAStepChangeInTheDerivedNumberOfSteps) {
  for (double lambda : {0.5, 0.6, 0.8, 0.9}) {
    const double eps = 0.02;
    const int k_eps = static_cast<int>(std::ceil(std::log(eps) / std::log(lambda)));
    const int n = 3;
    auto rls = Rls::create(n, n, Eigen::VectorXd::Zero(n), 1e-9);
    ASSERT_TRUE(rls);
    Eigen::VectorXd a(n), b(n);
    a << 1.0, 2.0, -1.0;
    b << 2.0, 1.0, 0.5;
    const Eigen::MatrixXd phi = Eigen::MatrixXd::Identity(n, n);
    for (int t = 0; t < 400; ++t) {
      ASSERT_TRUE(rls->update(phi, a, lambda));
    }
    ASSERT_LT((rls->theta() - a).norm(), 1e-6);
    const double step = (b - a).norm();
    for (int k = 1; k <= k_eps; ++k) {
      ASSERT_TRUE(rls->update(phi, b, lambda));
      const double rel = (rls->theta() - b).norm() / step;
      EXPECT_NEAR(rel, std::pow(lambda, k), 1e-6) << "lambda=" << lambda << " k=" << k;
      if (k == k_eps - 1) {
        EXPECT_GT(rel, eps) << "lambda=" << lambda;
      }
      if (k == k_eps) {
        EXPECT_LE(rel, eps) << "lambda=" << lambda;
      }
    }
  }
}

// A memory of W_old = 1 / (1 - 0.95) samples at the old value, then k samples at the new value:
// the old data's share of the weight is lambda^k W_old / (lambda^k W_old + W_new(k)), with
// W_new(k) = (1 - lambda^k) / (1 - lambda). Lowering lambda while the change happens (the zoom
// turning) makes it small in a few samples; keeping 0.95 does not.
TEST(Rls, LoweringLambdaForgetsFaster) {
  auto slow = Rls::create(1, 1, Eigen::VectorXd::Zero(1), 1e-12);
  auto fast = Rls::create(1, 1, Eigen::VectorXd::Zero(1), 1e-12);
  ASSERT_TRUE(slow && fast);
  const Eigen::MatrixXd phi = Eigen::MatrixXd::Ones(1, 1);
  for (int t = 0; t < 1000; ++t) {
    ASSERT_TRUE(slow->update(phi, Eigen::VectorXd::Constant(1, 1.0), 0.95));
    ASSERT_TRUE(fast->update(phi, Eigen::VectorXd::Constant(1, 1.0), 0.95));
  }
  auto share = [](double lambda, int k) {
    const double old_w = std::pow(lambda, k) / (1.0 - 0.95);
    return old_w / (old_w + (1.0 - std::pow(lambda, k)) / (1.0 - lambda));
  };
  for (int k = 1; k <= 12; ++k) {
    ASSERT_TRUE(slow->update(phi, Eigen::VectorXd::Constant(1, 2.0), 0.95));
    ASSERT_TRUE(fast->update(phi, Eigen::VectorXd::Constant(1, 2.0), 0.5));
    EXPECT_NEAR(2.0 - fast->theta()(0), share(0.5, k), 1e-9) << k;
    EXPECT_NEAR(2.0 - slow->theta()(0), share(0.95, k), 1e-9) << k;
  }
  EXPECT_LT(2.0 - fast->theta()(0), 0.003);
  EXPECT_GT(2.0 - slow->theta()(0), 0.5);
}

TEST(Rls, RefusesBadInputAndKeepsItsState) {
  auto rls = Rls::create(2, 2, Eigen::VectorXd::Zero(2), 0.1);
  ASSERT_TRUE(rls);
  const Eigen::MatrixXd phi = Eigen::MatrixXd::Identity(2, 2);
  const Eigen::VectorXd y = Eigen::VectorXd::Ones(2);
  ASSERT_TRUE(rls->update(phi, y, 0.9));
  const Eigen::VectorXd before = rls->theta();

  auto e = rls->update(Eigen::MatrixXd::Identity(3, 2), y, 0.9);
  ASSERT_FALSE(e);
  EXPECT_EQ(e.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(e.error().message().find("phi is 3x2, expected 2x2"), std::string::npos)
      << e.error().message();
  e = rls->update(phi, Eigen::VectorXd::Ones(3), 0.9);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("y has 3 entries"), std::string::npos);
  Eigen::MatrixXd bad = phi;
  bad(1, 0) = std::nan("");
  e = rls->update(bad, y, 0.9);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("phi(1,0)=nan"), std::string::npos) << e.error().message();
  Eigen::VectorXd ybad = y;
  ybad(1) = INFINITY;
  e = rls->update(phi, ybad, 0.9);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("y(1)=inf"), std::string::npos) << e.error().message();
  for (double l : {0.0, -0.5, 1.5, std::nan("")}) {
    e = rls->update(phi, y, l);
    ASSERT_FALSE(e) << l;
    EXPECT_NE(e.error().message().find("lambda="), std::string::npos);
    EXPECT_NE(e.error().message().find("outside (0, 1]"), std::string::npos);
  }
  EXPECT_EQ(rls->theta(), before);
  EXPECT_EQ(rls->updates(), 1);
  EXPECT_FALSE(rls->predict(Eigen::MatrixXd::Identity(1, 2)));

  EXPECT_FALSE(Rls::create(0, 1, Eigen::VectorXd::Zero(0), 1.0));
  EXPECT_FALSE(Rls::create(2, 1, Eigen::VectorXd::Zero(3), 1.0));
  EXPECT_FALSE(Rls::create(2, 1, Eigen::VectorXd::Zero(2), -1.0));
  Eigen::VectorXd d(2);
  d << 1.0, std::nan("");
  auto c = Rls::create(2, 1, Eigen::VectorXd::Zero(2), d);
  ASSERT_FALSE(c);
  EXPECT_NE(c.error().message().find("delta(1)=nan"), std::string::npos) << c.error().message();
}

TEST(Rls, RefusesASingularSystemWithoutPrior) {
  auto rls = Rls::create(2, 1, Eigen::VectorXd::Zero(2), 0.0);
  ASSERT_TRUE(rls);
  Eigen::MatrixXd phi(2, 1);
  phi << 1.0, 0.0;  // the second parameter is neither excited nor held by a prior
  auto e = rls->update(phi, Eigen::VectorXd::Ones(1), 1.0);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("singular"), std::string::npos);
  EXPECT_EQ(rls->updates(), 0);
  EXPECT_EQ(rls->information(), Eigen::MatrixXd::Zero(2, 2));
}

}  // namespace
}  // namespace umanip::est
