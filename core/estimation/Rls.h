// SPDX-License-Identifier: GPL-3.0-or-later
// Recursive least squares with exponential forgetting and a regularising prior (thesis 4.3.1,
// (4.28)-(4.38) with the DESIGN errata on (4.36)): vector outputs y(t) = Phi(t)^T theta + e(t),
// Phi(t) an n x m regressor (n parameters, m outputs per sample; the thesis's phi).
//
// The one form implemented (the estimate is the minimiser itself, (4.32), never an increment):
//   R(t)     = lambda(t) R(t-1) + Phi(t) Phi(t)^T          data information, R(0) = 0
//   f(t)     = lambda(t) f(t-1) + Phi(t) y(t)               f(0) = 0
//   theta(t) = (R(t) + D)^-1 (f(t) + D theta0)             D = diag(delta_i) >= 0, fixed
// which is exactly
//   theta(t) = argmin  sum_k beta(t,k) |y(k) - Phi(k)^T theta|^2 + sum_i delta_i (theta_i -
//   theta0_i)^2 beta(t,k) = lambda(k+1) lambda(k+2) ... lambda(t),  beta(t,t) = 1 (4.35)
// The prior enters once, outside the forgetting, so its weight stays delta whatever lambda is and
// however long the estimator runs. The thesis's (4.37)-(4.38) add delta I at every step instead;
// with forgetting that accumulates to delta / (1 - lambda), a prior that grows as lambda is
// lowered (exactly when the data should dominate). That form is not implemented.
//
// lambda in (0, 1] may change at every update (forget faster while the zoom motor turns, 5.2.2);
// the effective memory is about 1 / (1 - lambda) samples, and after a step change in the true
// parameters under a stationary excitation the old data's share of R decays as lambda^k, so the
// estimate is within a fraction eps of the new value after about ln(eps) / ln(lambda) updates.
//
// Thread: one estimator is used by one thread; not synchronised.
#pragma once

#include <Eigen/Core>

#include "devices/api/Status.h"

namespace umanip::est {

/// What one update saw: the a-priori prediction error y - Phi^T theta(t-1) (4.26) and the
/// a-posteriori one y - Phi^T theta(t), both m-vectors.
struct RlsUpdate {
  Eigen::VectorXd prior_error;
  Eigen::VectorXd posterior_error;
};

class Rls {
 public:
  /// n parameters, m outputs per sample, the prior theta0 (n) and its weights delta (n, each >= 0
  /// and finite; a zero weight leaves that parameter to the data alone). Refuses n or m < 1, a
  /// wrong size, or a non-finite or negative value, naming it.
  static Expected<Rls> create(int n_params, int n_outputs, const Eigen::VectorXd& theta0,
                              const Eigen::VectorXd& delta);
  /// Same, one weight delta >= 0 for every parameter.
  static Expected<Rls> create(int n_params, int n_outputs, const Eigen::VectorXd& theta0,
                              double delta);

  /// One sample: phi is n x m, y has m entries, lambda in (0, 1]. Refuses a wrong dimension, a
  /// non-finite entry of phi or y, or lambda outside (0, 1], naming it; the state is then left
  /// unchanged. Also refused (InvalidArgument, state unchanged) when R + D is singular (no prior
  /// weight on a direction the data have not excited).
  Expected<RlsUpdate> update(const Eigen::MatrixXd& phi, const Eigen::VectorXd& y, double lambda);

  /// Phi^T theta(t): the predicted outputs for a regressor (n x m; refused otherwise).
  Expected<Eigen::VectorXd> predict(const Eigen::MatrixXd& phi) const;

  const Eigen::VectorXd& theta() const noexcept { return m_theta; }
  const Eigen::VectorXd& theta0() const noexcept { return m_theta0; }
  const Eigen::VectorXd& delta() const noexcept { return m_delta; }
  /// R(t): the forgetting-weighted data information (without the prior).
  const Eigen::MatrixXd& information() const noexcept { return m_R; }
  /// f(t): the forgetting-weighted data moment (without the prior).
  const Eigen::VectorXd& moment() const noexcept { return m_f; }
  /// sum_k beta(t, k): the effective number of samples in memory.
  double weightSum() const noexcept { return m_weight_sum; }
  long updates() const noexcept { return m_updates; }
  int parameters() const noexcept { return static_cast<int>(m_theta.size()); }
  int outputs() const noexcept { return m_outputs; }

  /// Forgets every sample: R = 0, f = 0, theta = theta0.
  void reset();

 private:
  Rls() = default;
  Eigen::MatrixXd m_R;
  Eigen::VectorXd m_f;
  Eigen::VectorXd m_theta;
  Eigen::VectorXd m_theta0;
  Eigen::VectorXd m_delta;
  int m_outputs = 0;
  double m_weight_sum = 0.0;
  long m_updates = 0;
};

}  // namespace umanip::est
