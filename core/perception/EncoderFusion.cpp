// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/perception/EncoderFusion.h"

#include <algorithm>
#include <cmath>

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
  m_j = j ? std::optional<ImageJacobian>(*j) : std::nullopt;
  m_offset.reset();
  m_rejected_in_row = 0;
  return true;
}

void EncoderFusion::reset() {
  m_offset.reset();
  m_rejected_in_row = 0;
}

EncoderFusion::Estimate EncoderFusion::update(const std::optional<std::vector<double>>& stage_um,
                                              const std::optional<Eigen::Vector2d>& detection_px) {
  Estimate e;
  std::optional<Eigen::Vector2d> jp;
  if (m_j && stage_um && static_cast<Eigen::Index>(stage_um->size()) >= m_j->cols()) {
    jp = *m_j * Eigen::Map<const Eigen::VectorXd>(stage_um->data(), m_j->cols());
  }
  if (detection_px && jp) {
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
