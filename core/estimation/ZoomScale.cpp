// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/estimation/ZoomScale.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include <Eigen/Dense>

#include "devices/api/Checks.h"

namespace umanip::est {

namespace {

constexpr const char* kWho = "zoom scale";

Status checkUnitInterval(const char* field, double v) {
  if (std::isfinite(v) && v > 0.0 && v <= 1.0) {
    return {};
  }
  return makeError(ErrorCode::InvalidArgument,
                   std::string(kWho) + ": " + field + "=" + formatNumber(v) + " is outside (0, 1]");
}

Status checkAtLeast(const char* field, int v, int lo) {
  if (v >= lo) {
    return {};
  }
  return makeError(ErrorCode::InvalidArgument, std::string(kWho) + ": " + field + "=" +
                                                   std::to_string(v) +
                                                   " must be >= " + std::to_string(lo));
}

}  // namespace

Expected<ZoomScaleEstimator> ZoomScaleEstimator::create(const ZoomScaleOptions& o) {
  for (auto [name, v] :
       {std::pair{"detector_sd_px", o.detector_sd_px}, std::pair{"error_max_px", o.error_max_px},
        std::pair{"rel_sd_max", o.rel_sd_max}, std::pair{"outlier_px", o.outlier_px}}) {
    if (Status s = checkPositive(kWho, name, v); !s) {
      return s;
    }
  }
  if (Status s = checkNonNegative(kWho, "delta", o.delta); !s) {
    return s;
  }
  if (Status s = checkUnitInterval("lambda", o.lambda); !s) {
    return s;
  }
  if (Status s = checkUnitInterval("lambda_moving", o.lambda_moving); !s) {
    return s;
  }
  if (Status s = checkAtLeast("hold_updates", o.hold_updates, 0); !s) {
    return s;
  }
  if (Status s = checkAtLeast("anchor_frames", o.anchor_frames, 1); !s) {
    return s;
  }
  if (Status s = checkAtLeast("max_rejected", o.max_rejected, 1); !s) {
    return s;
  }
  if (Status s = checkAtLeast("min_frames", o.min_frames, 1); !s) {
    return s;
  }
  for (auto [name, v] : {std::pair{"jacobian_rel_sd", o.jacobian_rel_sd},
                         std::pair{"refine_travel_px", o.refine_travel_px},
                         std::pair{"refine_still_px", o.refine_still_px},
                         std::pair{"refine_sd_factor", o.refine_sd_factor}}) {
    if (Status s = checkPositive(kWho, name, v); !s) {
      return s;
    }
  }
  if (Status s = checkUnitInterval("refine_lambda", o.refine_lambda); !s) {
    return s;
  }
  return ZoomScaleEstimator(o);
}

void ZoomScaleEstimator::restartRls(double k0) {
  // delta > 0 keeps R + D invertible before the first frame; a zero delta is allowed (the first
  // update then needs a lever, or it is refused and the state stays).
  auto r = Rls::create(1, 2, Eigen::VectorXd::Constant(1, k0), m_opt.delta);
  m_rls = std::move(*r);  // sizes and values were checked by create()
}

Status ZoomScaleEstimator::setReference(const Eigen::MatrixXd& j0, const Eigen::Vector2d& o) {
  if (j0.rows() != 2 || j0.cols() < 1 || !j0.allFinite() || !o.allFinite()) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(kWho) +
                         ": the reference Jacobian must be a finite 2 x n matrix "
                         "and the image centre finite");
  }
  m_j0 = j0;
  m_o = o;
  m_b0.reset();
  m_b0_sum.setZero();
  m_b0_n = 0;
  m_b0_var = 0.0;
  m_lever2 = 0.0;
  m_rls.reset();
  m_state = ZoomScaleState::Anchoring;
  m_episode = false;
  m_hold_left = 0;
  m_after_stop = 0;
  m_rejected_in_row = 0;
  m_recent_errors.clear();
  m_full.reset();
  m_refine_armed = false;
  m_j_installed = j0;
  m_last_u.reset();
  m_travel_px = 0.0;
  m_still = 0;
  return {};
}

void ZoomScaleEstimator::finishAnchor() {
  m_b0 = m_b0_sum / m_b0_n;
  m_b0_var = m_opt.detector_sd_px * m_opt.detector_sd_px / m_b0_n;
  restartRls(1.0);
  m_state = ZoomScaleState::Converged;  // the reference holds until the zoom moves
}

void ZoomScaleEstimator::setZoomMoving(bool moving) {
  if (moving && m_state == ZoomScaleState::Anchoring && m_b0_n > 0 && !m_episode) {
    finishAnchor();  // the zoom starts before anchor_frames: anchor on what was seen (sd counts)
  }
  if (moving && m_full) {
    // A zoom ends the refinement: the refined model becomes the reference k is estimated against.
    const Eigen::MatrixXd j = fullJacobian();
    const Eigen::VectorXd& th = m_full->theta();
    const auto n = m_j0.cols();
    const Eigen::Vector2d c(th(n), th(2 * n + 1));
    m_b0 = c - j * m_pr;
    m_j0 = j;
    restartKeepingInformation();
    m_full.reset();
    m_refine_armed = false;
  }
  if (moving) {
    m_hold_left = 0;
    m_after_stop = 0;
    m_recent_errors.clear();
    if (m_state != ZoomScaleState::Anchoring) {
      m_state = ZoomScaleState::Converging;
    }
    m_episode = true;
  } else if (m_moving) {
    m_hold_left = m_opt.hold_updates;
  }
  m_moving = moving;
}

double ZoomScaleEstimator::k() const noexcept {
  return m_rls ? m_rls->theta()(0) : 1.0;
}

double ZoomScaleEstimator::kSd() const noexcept {
  if (!m_rls || m_rls->updates() == 0) {
    return std::numeric_limits<double>::infinity();
  }
  const double info = m_rls->information()(0, 0) + m_rls->delta()(0);
  if (!(info > 0.0) || !(m_lever2 > 0.0)) {
    return std::numeric_limits<double>::infinity();
  }
  const double kk = k();
  return std::sqrt(m_opt.detector_sd_px * m_opt.detector_sd_px / info +
                   kk * kk * m_b0_var / m_lever2);
}

std::optional<Eigen::Vector2d> ZoomScaleEstimator::predictPx(const Eigen::VectorXd& p) const {
  if (!m_b0 || p.size() != m_j0.cols()) {
    return std::nullopt;
  }
  return m_o + k() * (m_j0 * p + *m_b0 - m_o);
}

Expected<ZoomScaleStep> ZoomScaleEstimator::update(const Eigen::VectorXd& p,
                                                   const Eigen::Vector2d& u, bool after_stop) {
  if (m_j0.size() == 0) {
    return makeError(ErrorCode::InvalidState, std::string(kWho) + ": no reference Jacobian yet");
  }
  if (p.size() != m_j0.cols() || !p.allFinite() || !u.allFinite()) {
    return makeError(ErrorCode::InvalidArgument, std::string(kWho) + ": the encoders must have " +
                                                     std::to_string(m_j0.cols()) +
                                                     " finite entries and the image point be "
                                                     "finite");
  }
  ZoomScaleStep st;
  if (m_state == ZoomScaleState::Anchoring) {
    // The offset is measured with the optics still at the reference magnification only.
    if (m_moving || m_episode) {
      m_b0_sum.setZero();
      m_b0_n = 0;
      m_episode = m_moving;
      return st;
    }
    m_b0_sum += u - m_j0 * p;
    if (++m_b0_n >= m_opt.anchor_frames) {
      finishAnchor();
    }
    return st;
  }
  const Eigen::Vector2d phi_v = m_j0 * p + *m_b0 - m_o;
  const Eigen::MatrixXd phi = phi_v.transpose();  // 1 x 2: n = 1 parameter, m = 2 outputs
  const double lambda = m_moving || m_hold_left > 0 ? m_opt.lambda_moving : m_opt.lambda;
  if (m_state == ZoomScaleState::Converged && !m_moving && m_hold_left == 0) {
    // Gated on the model in use: while refining, the refined one (k J0 drifts from the image by
    // J0's error over the tool's travel, 3 px for 1 % over 300 px, which is no outlier).
    const double e = m_full ? (u - m_full->predict(fullRegressor(p)).value()).norm()
                            : (u - m_o - k() * phi_v).norm();
    if (e > m_opt.outlier_px) {
      st.rejected = true;
      st.prediction_error_px = e;
      if (++m_rejected_in_row >= m_opt.max_rejected) {
        (void)setReference(currentJacobian(), m_o);  // anchor again on what the image says now
      }
      return st;
    }
  }
  m_rejected_in_row = 0;
  auto r = m_rls->update(phi, u - m_o, lambda);
  if (!r) {
    return r.error().withContext(kWho);
  }
  if (!m_moving && m_hold_left > 0) {
    --m_hold_left;
  }
  m_lever2 = phi_v.squaredNorm();
  st.used = true;
  st.lambda = lambda;
  st.prediction_error_px = r->prior_error.norm();
  if (m_refine_armed && m_state == ZoomScaleState::Converged && !m_moving && m_hold_left == 0) {
    if (!m_full) {
      startRefine(p);
    }
    refineUpdate(p, u, st);
  }
  if (m_state == ZoomScaleState::Converging && !m_moving && after_stop) {
    ++m_after_stop;
    m_recent_errors.push_back(st.prediction_error_px);
    while (static_cast<int>(m_recent_errors.size()) > m_opt.min_frames) {
      m_recent_errors.pop_front();
    }
    bool small = static_cast<int>(m_recent_errors.size()) == m_opt.min_frames;
    // The reference model's own error (J0's and b0's, measured at M0) is magnified by k with the
    // image: a 4x zoom shows a 0.12 px error of the reference as 0.5 px.
    const double bound = m_opt.error_max_px * std::max(1.0, std::abs(k()));
    for (double e : m_recent_errors) {
      small = small && e <= bound;
    }
    if (small && kSd() <= m_opt.rel_sd_max * std::abs(k())) {
      m_state = ZoomScaleState::Converged;
      m_episode = false;
      st.converged_now = true;
    }
  }
  return st;
}

Eigen::MatrixXd ZoomScaleEstimator::fullJacobian() const {
  const auto n = m_j0.cols();
  const Eigen::VectorXd& th = m_full->theta();
  Eigen::MatrixXd j(2, n);
  j.row(0) = th.segment(0, n).transpose();
  j.row(1) = th.segment(n + 1, n).transpose();
  return j;
}

Eigen::MatrixXd ZoomScaleEstimator::currentJacobian() const {
  return m_full ? fullJacobian() : jacobian();
}

Eigen::MatrixXd ZoomScaleEstimator::fullRegressor(const Eigen::VectorXd& p) const {
  const auto n = m_j0.cols();
  Eigen::MatrixXd phi = Eigen::MatrixXd::Zero(2 * (n + 1), 2);
  phi.col(0).segment(0, n) = p - m_pr;
  phi(n, 0) = 1.0;
  phi.col(1).segment(n + 1, n) = p - m_pr;
  phi(2 * n + 1, 1) = 1.0;
  return phi;
}

void ZoomScaleEstimator::startRefine(const Eigen::VectorXd& p) {
  const auto n = m_j0.cols();
  m_pr = p;
  const Eigen::MatrixXd j = jacobian();
  const Eigen::Vector2d c = m_o + k() * (m_j0 * p + *m_b0 - m_o);
  Eigen::VectorXd th0(2 * (n + 1));
  th0 << j.row(0).transpose(), c(0), j.row(1).transpose(), c(1);
  // J's entries known to jacobian_rel_sd of its scale (its largest singular value); the offset
  // left to the data (the first frame sets it).
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(j);
  const double sd_j = m_opt.jacobian_rel_sd * std::max(1e-12, svd.singularValues()(0));
  const double w_j = m_opt.detector_sd_px * m_opt.detector_sd_px / (sd_j * sd_j);
  Eigen::VectorXd delta = Eigen::VectorXd::Constant(2 * (n + 1), w_j);
  delta(n) = 1e-6;
  delta(2 * n + 1) = 1e-6;
  auto r = Rls::create(static_cast<int>(2 * (n + 1)), 2, th0, delta);
  m_full = std::move(*r);  // sizes and values were checked above
  m_last_u.reset();
  m_travel_px = 0.0;
  m_still = 0;
}

void ZoomScaleEstimator::refineUpdate(const Eigen::VectorXd& p, const Eigen::Vector2d& u,
                                      ZoomScaleStep& st) {
  auto r = m_full->update(fullRegressor(p), u, m_opt.refine_lambda);
  if (!r) {
    return;  // R + D is positive definite (D > 0): not reached
  }
  const double e = r->prior_error.norm();
  st.prediction_error_px = e;
  const double moved = m_last_u ? (u - *m_last_u).norm() : 0.0;
  m_last_u = u;
  m_travel_px += moved;
  m_still = moved < m_opt.refine_still_px && e <= m_opt.error_max_px ? m_still + 1 : 0;
  if (m_travel_px < m_opt.refine_travel_px || m_still < m_opt.min_frames) {
    return;
  }
  // Significant: some entry of J moved from the installed one by refine_sd_factor of its sd.
  const auto n = m_j0.cols();
  const Eigen::MatrixXd info =
      m_full->information() + Eigen::MatrixXd(m_full->delta().asDiagonal());
  const Eigen::VectorXd var =
      m_opt.detector_sd_px * m_opt.detector_sd_px * info.inverse().diagonal();
  const Eigen::MatrixXd j = fullJacobian();
  for (Eigen::Index row = 0; row < 2; ++row) {
    for (Eigen::Index col = 0; col < n; ++col) {
      const double sd = std::sqrt(std::max(0.0, var(row * (n + 1) + col)));
      if (std::abs(j(row, col) - m_j_installed(row, col)) > m_opt.refine_sd_factor * sd) {
        st.refined_now = true;
        return;
      }
    }
  }
}

Eigen::MatrixXd ZoomScaleEstimator::rebaseRefined() {
  if (!m_full) {
    return m_j0;
  }
  const auto n = m_j0.cols();
  const Eigen::MatrixXd j = fullJacobian();
  const Eigen::Vector2d c(m_full->theta()(n), m_full->theta()(2 * n + 1));
  m_b0 = c - j * m_pr;
  m_j0 = j;
  m_j_installed = j;
  restartKeepingInformation();
  m_travel_px = 0.0;
  m_still = 0;
  return m_j0;
}

void ZoomScaleEstimator::restartKeepingInformation() {
  // k = 1 against the new reference, with k's information carried over (after rebase(), or a
  // refined J, which differs from k J0 by a fraction of a percent): sd(k) / k stays what it was.
  const double info = m_rls ? m_rls->information()(0, 0) : 0.0;
  const double kk = k();
  restartRls(1.0);
  if (info > 0.0) {
    // Seed the fresh estimator with the equivalent of that information at k = 1 (one synthetic
    // sample whose lever carries it), so sd(k) stays what it was rather than jumping to the prior.
    const double lever = std::sqrt(info) * std::abs(kk);
    Eigen::MatrixXd phi(1, 2);
    phi << lever, 0.0;
    (void)m_rls->update(phi, Eigen::Vector2d(lever, 0.0), 1.0);
  }
}

Eigen::MatrixXd ZoomScaleEstimator::rebase() {
  const double kk = k();
  m_j0 = kk * m_j0;
  if (m_b0) {
    m_b0 = m_o + kk * (*m_b0 - m_o);
    m_b0_var *= kk * kk;
    m_lever2 *= kk * kk;
  }
  // The information about k carries over, rescaled: k' = k / kk and the lever grew by kk, so
  // R(k') = kk^2 R(k) (sd(k) / k is unchanged).
  restartKeepingInformation();
  m_recent_errors.clear();
  m_j_installed = m_j0;
  m_refine_armed = m_opt.refine;
  return m_j0;
}

}  // namespace umanip::est
