// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/perception/EncoderFusion.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>

#include "devices/api/Checks.h"

namespace umanip {

Status checkFusionParams(const TipFusionParams& p, const std::string& who) {
  if (!(p.gate_px > 0.0) || !std::isfinite(p.gate_px)) {
    return makeError(ErrorCode::InvalidArgument,
                     who + ": fusion.gate_px=" + formatNumber(p.gate_px) + ": expected > 0 px");
  }
  if (!(p.offset_gain > 0.0 && p.offset_gain <= 1.0)) {
    return makeError(
        ErrorCode::InvalidArgument,
        who + ": fusion.offset_gain=" + formatNumber(p.offset_gain) + ": expected in (0, 1]");
  }
  if (!(p.backlash_max_um >= 0.0) || !std::isfinite(p.backlash_max_um)) {
    return makeError(
        ErrorCode::InvalidArgument,
        who + ": fusion.backlash_max_um=" + formatNumber(p.backlash_max_um) + ": expected >= 0 um");
  }
  if (!(p.reversal_um > 0.0) || !(p.detector_sd_px > 0.0)) {
    return makeError(ErrorCode::InvalidArgument,
                     who + ": fusion.reversal_um and fusion.detector_sd_px must be positive");
  }
  if (p.replay_frames < 0) {
    return makeError(
        ErrorCode::InvalidArgument,
        who + ": fusion.replay_frames=" + std::to_string(p.replay_frames) + ": expected >= 0");
  }
  if (p.max_rejected < 1) {
    return makeError(
        ErrorCode::InvalidArgument,
        who + ": fusion.max_rejected=" + std::to_string(p.max_rejected) + ": expected >= 1");
  }
  return {};
}

bool EncoderFusion::setJacobian(const ImageJacobian* j) {
  if (perception_detail::sameJacobian(m_j, j)) {
    return false;
  }
  const bool first = !m_j && j;
  m_j = j ? std::optional<ImageJacobian>(*j) : std::nullopt;
  m_offset.reset();  // the play b is the stage's: it is kept
  m_rejected_in_row = 0;
  if (first) {
    replay();
  } else {
    m_history.clear();  // frames of another Jacobian (another zoom): not comparable
  }
  return true;
}

void EncoderFusion::replay() {
  if (!m_params.learn_backlash || m_history.empty()) {
    m_history.clear();
    return;
  }
  auto frames = std::move(m_history);
  m_history.clear();
  // The play model starts again at the first frame kept (where the slide sat in the play then is
  // not known: inside it, as at the start); b and its uncertainty, the stage's, carry on.
  if (m_slide.size() == static_cast<Eigen::Index>(frames.front().first.size())) {
    m_slide = Eigen::Map<const Eigen::VectorXd>(frames.front().first.data(), m_slide.size());
    m_extreme = m_slide;
    m_dir.setZero();
  }
  for (const auto& [stage_um, det] : frames) {
    (void)update(stage_um, det);
  }
}

void EncoderFusion::reset() {
  m_offset.reset();
  m_rejected_in_row = 0;
  m_history.clear();  // the tool was found again: what was detected before may not be it
}

Eigen::VectorXd EncoderFusion::trackPlay(const std::vector<double>& stage_um) {
  const auto n = static_cast<Eigen::Index>(stage_um.size());
  const Eigen::Map<const Eigen::VectorXd> p(stage_um.data(), n);
  if (m_slide.size() != n) {
    m_slide = p;
    m_extreme = p;
    m_dir = Eigen::VectorXi::Zero(n);
    m_b = Eigen::VectorXd::Zero(n);
    const double sd = 0.5 * m_params.backlash_max_um;
    m_P = Eigen::MatrixXd::Zero(2 + n, 2 + n);
    m_P.bottomRightCorner(n, n) = sd * sd * Eigen::MatrixXd::Identity(n, n);
  }
  Eigen::VectorXd g = Eigen::VectorXd::Zero(n);
  for (Eigen::Index i = 0; i < n; ++i) {
    const double tau = m_params.reversal_um;
    if (m_dir(i) == 0) {
      if (std::abs(p(i) - m_extreme(i)) > tau) {
        m_dir(i) = p(i) > m_extreme(i) ? 1 : -1;
        m_extreme(i) = p(i);
      }
    } else if (m_dir(i) > 0) {
      if (p(i) > m_extreme(i)) {
        m_extreme(i) = p(i);
      } else if (p(i) < m_extreme(i) - tau) {
        m_dir(i) = -1;
        m_extreme(i) = p(i);
      }
    } else {
      if (p(i) < m_extreme(i)) {
        m_extreme(i) = p(i);
      } else if (p(i) > m_extreme(i) + tau) {
        m_dir(i) = 1;
        m_extreme(i) = p(i);
      }
    }
    const double h = 0.5 * m_b(i);
    m_slide(i) = std::clamp(m_slide(i), p(i) - h, p(i) + h);
    // Pressed against the end of the play it moves towards: the slide is p -+ b/2.
    if (m_dir(i) > 0 && m_slide(i) <= p(i) - h + 1e-9) {
      g(i) = -0.5;
    } else if (m_dir(i) < 0 && m_slide(i) >= p(i) + h - 1e-9) {
      g(i) = 0.5;
    }
  }
  return g;
}

void EncoderFusion::anchor(const Eigen::Vector2d& det, const Eigen::VectorXd& slide,
                           const Eigen::VectorXd& g) {
  // c from this detection with the play as estimated: its error is -J G (b - b_hat)'s share.
  const auto n = m_b.size();
  const auto k = std::min<Eigen::Index>(n, m_j->cols());
  m_offset = det - m_j->leftCols(k) * slide.head(k);
  Eigen::MatrixXd JG = Eigen::MatrixXd::Zero(2, n);
  for (Eigen::Index i = 0; i < k; ++i) {
    JG.col(i) = m_j->col(i) * g(i);
  }
  const Eigen::MatrixXd Pbb = m_P.bottomRightCorner(n, n);
  const double r = m_params.detector_sd_px * m_params.detector_sd_px;
  m_P.topLeftCorner(2, 2) = JG * Pbb * JG.transpose() + r * Eigen::Matrix2d::Identity();
  // An axis that has not moved yet (g = 0): its slide is anywhere in the play, uniform over
  // +-b/2 (variance E[b^2] / 12), whichever way it then turns out to be pressed.
  for (Eigen::Index i = 0; i < k; ++i) {
    if (g(i) == 0.0) {
      const double var = (m_b(i) * m_b(i) + Pbb(i, i)) / 12.0;
      m_P.topLeftCorner(2, 2) += var * m_j->col(i) * m_j->col(i).transpose();
    }
  }
  m_P.topRightCorner(2, n) = -JG * Pbb;
  m_P.bottomLeftCorner(n, 2) = m_P.topRightCorner(2, n).transpose();
}

EncoderFusion::Estimate EncoderFusion::update(const std::optional<std::vector<double>>& stage_um,
                                              const std::optional<Eigen::Vector2d>& detection_px) {
  Estimate e;
  if (!m_j && stage_um && detection_px && m_params.learn_backlash && m_params.replay_frames > 0) {
    m_history.emplace_back(*stage_um, *detection_px);
    while (m_history.size() > static_cast<std::size_t>(m_params.replay_frames)) {
      m_history.pop_front();
    }
  }
  std::optional<Eigen::Vector2d> jp;
  Eigen::VectorXd g;
  if (stage_um && m_params.learn_backlash) {
    g = trackPlay(*stage_um);
  }
  if (m_j && stage_um && static_cast<Eigen::Index>(stage_um->size()) >= m_j->cols()) {
    if (m_params.learn_backlash) {
      jp = *m_j * m_slide.head(m_j->cols());
    } else {
      jp = *m_j * Eigen::Map<const Eigen::VectorXd>(stage_um->data(), m_j->cols());
    }
  }
  if (detection_px && jp && !m_params.learn_backlash) {
    const Eigen::Vector2d& det = *detection_px;
    if (!m_offset) {
      m_offset = det - *jp;
    } else {
      const Eigen::Vector2d r = det - (*m_offset + *jp);
      if (r.norm() <= m_params.gate_px) {
        *m_offset += m_params.offset_gain * r;
        m_rejected_in_row = 0;
      } else {
        e.rejected = true;
        ++m_rejected_total;
        if (++m_rejected_in_row >= m_params.max_rejected) {
          m_offset = det - *jp;  // re-acquire: the tool moved on its stage, or c was wrong
          m_rejected_in_row = 0;
        }
      }
    }
  } else if (detection_px && jp) {
    const Eigen::Vector2d& det = *detection_px;
    const auto n = m_b.size();
    const auto k = m_j->cols();
    const double r = m_params.detector_sd_px * m_params.detector_sd_px;
    if (!m_offset) {
      anchor(det, m_slide, g);
    } else {
      // Predict: c walks (its steady Kalman gain is offset_gain), b stays.
      const double gain = m_params.offset_gain;
      m_P.topLeftCorner(2, 2) +=
          (r * gain * gain / std::max(1e-9, 1.0 - gain)) * Eigen::Matrix2d::Identity();
      Eigen::MatrixXd H = Eigen::MatrixXd::Zero(2, 2 + n);
      H.leftCols(2) = Eigen::Matrix2d::Identity();
      for (Eigen::Index i = 0; i < k; ++i) {
        H.col(2 + i) = m_j->col(i) * g(i);
      }
      const Eigen::Vector2d res = det - (*m_offset + *jp);
      const Eigen::Matrix2d HPH = H * m_P * H.transpose();
      const Eigen::Matrix2d gate =
          HPH + m_params.gate_px * m_params.gate_px * Eigen::Matrix2d::Identity();
      if (res.dot(gate.ldlt().solve(res)) <= 1.0) {
        const Eigen::Matrix2d S = HPH + r * Eigen::Matrix2d::Identity();
        const Eigen::MatrixXd K = m_P * H.transpose() * S.inverse();
        Eigen::VectorXd x(2 + n);
        x << *m_offset, m_b;
        x += K * res;
        m_P = (Eigen::MatrixXd::Identity(2 + n, 2 + n) - K * H) * m_P;
        m_P = 0.5 * (m_P + m_P.transpose());
        *m_offset = x.head(2);
        m_b = x.tail(n).cwiseMax(0.0).cwiseMin(m_params.backlash_max_um);
        // The slides pressed against their play move with the new b.
        if (stage_um) {
          for (Eigen::Index i = 0; i < n; ++i) {
            if (g(i) != 0.0) {
              m_slide(i) = (*stage_um)[static_cast<std::size_t>(i)] + 2.0 * g(i) * 0.5 * m_b(i);
            }
          }
          jp = *m_j * m_slide.head(k);
        }
        m_rejected_in_row = 0;
      } else {
        e.rejected = true;
        ++m_rejected_total;
        if (++m_rejected_in_row >= m_params.max_rejected) {
          anchor(det, m_slide, g);  // re-acquire: the tool moved on its stage, or c was wrong
          m_rejected_in_row = 0;
        }
      }
    }
  }
  if (stage_um && m_params.learn_backlash &&
      m_slide.size() == static_cast<Eigen::Index>(stage_um->size())) {
    for (Eigen::Index i = 0; i < m_slide.size(); ++i) {
      e.play_um.push_back(m_b(i));
      e.slide_offset_um.push_back(m_slide(i) - (*stage_um)[static_cast<std::size_t>(i)]);
    }
  }
  if (m_offset && jp) {
    e.valid = true;
    e.fused = true;
    e.position_px = *m_offset + *jp;
  } else if (detection_px) {
    e.valid = true;  // no Jacobian (or no encoders) yet: the raw detection
    e.position_px = *detection_px;
  }
  return e;
}

}  // namespace umanip
