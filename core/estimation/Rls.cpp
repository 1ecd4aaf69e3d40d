// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/estimation/Rls.h"

#include <cmath>
#include <string>

#include <Eigen/Dense>

#include "devices/api/Checks.h"

namespace umanip::est {

namespace {

constexpr const char* kWho = "rls";

std::string dims(Eigen::Index r, Eigen::Index c) {
  return std::to_string(r) + "x" + std::to_string(c);
}

/// The first non-finite entry of a matrix, named "name(i,j)=value", or Ok.
Status checkAllFinite(std::string_view name, const Eigen::MatrixXd& m) {
  for (Eigen::Index j = 0; j < m.cols(); ++j) {
    for (Eigen::Index i = 0; i < m.rows(); ++i) {
      if (!std::isfinite(m(i, j))) {
        const std::string field = std::string(name) + "(" + std::to_string(i) +
                                  (m.cols() > 1 ? "," + std::to_string(j) : std::string()) + ")";
        return checkFinite(kWho, field, m(i, j));
      }
    }
  }
  return {};
}

}  // namespace

Expected<Rls> Rls::create(int n_params, int n_outputs, const Eigen::VectorXd& theta0,
                          const Eigen::VectorXd& delta) {
  if (n_params < 1 || n_outputs < 1) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(kWho) + ": n_params=" + std::to_string(n_params) +
                         " and n_outputs=" + std::to_string(n_outputs) + " must both be >= 1");
  }
  if (theta0.size() != n_params) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(kWho) + ": theta0 has " + std::to_string(theta0.size()) +
                         " entries, expected n_params=" + std::to_string(n_params));
  }
  if (delta.size() != n_params) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(kWho) + ": delta has " + std::to_string(delta.size()) +
                         " entries, expected n_params=" + std::to_string(n_params));
  }
  if (Status s = checkAllFinite("theta0", theta0); !s) {
    return s;
  }
  for (Eigen::Index i = 0; i < delta.size(); ++i) {
    if (Status s = checkNonNegative(kWho, "delta(" + std::to_string(i) + ")", delta(i)); !s) {
      return s;
    }
  }
  Rls r;
  r.m_theta0 = theta0;
  r.m_delta = delta;
  r.m_outputs = n_outputs;
  r.reset();
  return r;
}

Expected<Rls> Rls::create(int n_params, int n_outputs, const Eigen::VectorXd& theta0,
                          double delta) {
  if (Status s = checkNonNegative(kWho, "delta", delta); !s) {
    return s;
  }
  return create(n_params, n_outputs, theta0,
                Eigen::VectorXd::Constant(std::max(n_params, 0), delta));
}

void Rls::reset() {
  const Eigen::Index n = m_theta0.size();
  m_R = Eigen::MatrixXd::Zero(n, n);
  m_f = Eigen::VectorXd::Zero(n);
  m_theta = m_theta0;
  m_weight_sum = 0.0;
  m_updates = 0;
}

Expected<RlsUpdate> Rls::update(const Eigen::MatrixXd& phi, const Eigen::VectorXd& y,
                                double lambda) {
  const Eigen::Index n = m_theta.size();
  if (phi.rows() != n || phi.cols() != m_outputs) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(kWho) + ": phi is " + dims(phi.rows(), phi.cols()) +
                         ", expected " + dims(n, m_outputs) + " (n_params x n_outputs)");
  }
  if (y.size() != m_outputs) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(kWho) + ": y has " + std::to_string(y.size()) +
                         " entries, expected n_outputs=" + std::to_string(m_outputs));
  }
  if (!(std::isfinite(lambda) && lambda > 0.0 && lambda <= 1.0)) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(kWho) + ": lambda=" + formatNumber(lambda) + " is outside (0, 1]");
  }
  if (Status s = checkAllFinite("phi", phi); !s) {
    return s;
  }
  if (Status s = checkAllFinite("y", y); !s) {
    return s;
  }
  Eigen::MatrixXd R = lambda * m_R;
  R.noalias() += phi * phi.transpose();
  Eigen::VectorXd f = lambda * m_f;
  f.noalias() += phi * y;
  Eigen::MatrixXd A = R;
  A.diagonal() += m_delta;
  const Eigen::VectorXd b = f + m_delta.cwiseProduct(m_theta0);
  // A is symmetric positive semi-definite; a pivoting LDL^T tells a singular one by its pivots.
  const Eigen::LDLT<Eigen::MatrixXd> ldlt(A);
  // With every delta > 0 it is positive definite by construction; with some delta = 0 a pivot at
  // rounding level means a direction nothing determines.
  const Eigen::VectorXd d = ldlt.vectorD();
  const double dmax = d.cwiseAbs().maxCoeff();
  const bool all_prior = m_delta.minCoeff() > 0.0;
  const double tol = 64.0 * static_cast<double>(n) * 2.2e-16 * dmax;
  if (ldlt.info() != Eigen::Success || !(dmax > 0.0) || d.minCoeff() <= (all_prior ? 0.0 : tol)) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(kWho) + ": R + delta is singular after update " +
                         std::to_string(m_updates + 1) +
                         " (a parameter direction has neither data nor prior weight; give every "
                         "parameter a delta > 0)");
  }
  const Eigen::VectorXd theta = ldlt.solve(b);
  if (Status s = checkAllFinite("theta", theta); !s) {
    return s.withContext("the solve failed");
  }
  RlsUpdate u;
  u.prior_error = y - phi.transpose() * m_theta;
  u.posterior_error = y - phi.transpose() * theta;
  m_R = std::move(R);
  m_f = std::move(f);
  m_theta = theta;
  m_weight_sum = lambda * m_weight_sum + 1.0;
  ++m_updates;
  return u;
}

Expected<Eigen::VectorXd> Rls::predict(const Eigen::MatrixXd& phi) const {
  if (phi.rows() != m_theta.size() || phi.cols() != m_outputs) {
    return makeError(ErrorCode::InvalidArgument, std::string(kWho) + ": phi is " +
                                                     dims(phi.rows(), phi.cols()) + ", expected " +
                                                     dims(m_theta.size(), m_outputs) +
                                                     " (n_params x n_outputs)");
  }
  if (Status s = checkAllFinite("phi", phi); !s) {
    return s;
  }
  return Eigen::VectorXd(phi.transpose() * m_theta);
}

}  // namespace umanip::est
