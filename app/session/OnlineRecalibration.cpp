// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/session/OnlineRecalibration.h"

#include <cmath>

#include <Eigen/Dense>

#include "core/tasks/JacobianBootstrap.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

bool sameJacobian(const ImageJacobian& a, const ImageJacobian& b) {
  return a.cols() == b.cols() && (a - b).norm() <= 1e-12 * (1.0 + b.norm());
}

/// j = c * ref for some scalar c (the calibration keeper's zoom-ratio scaling of ref).
bool scaledCopy(const ImageJacobian& j, const Eigen::MatrixXd& ref) {
  if (j.cols() != ref.cols() || ref.norm() == 0.0) {
    return false;
  }
  const double c = (j.array() * ref.array()).sum() / ref.squaredNorm();
  return (j - c * ref).norm() <= 1e-9 * j.norm();
}

}  // namespace

Expected<std::shared_ptr<OnlineRecalibration>> OnlineRecalibration::create(
    OnlineRecalibrationConfig c) {
  if (Status s = checkPositive("online recalibration", "pixel_um", c.pixel_um); !s) {
    return s;
  }
  if (c.width_px < 1 || c.height_px < 1) {
    return makeError(ErrorCode::InvalidArgument,
                     "online recalibration: the camera's image size is unknown");
  }
  auto e = est::ZoomScaleEstimator::create(c.scale);
  if (!e) {
    return e.error();
  }
  return std::shared_ptr<OnlineRecalibration>(new OnlineRecalibration(std::move(c), std::move(*e)));
}

double OnlineRecalibration::magnification(const ImageJacobian& j) const {
  if (j.cols() < 2) {
    return 0.0;
  }
  // Weak perspective: the x-y block is (M / pixel_um) times a block of a rotation, whose largest
  // singular value is 1 (core/calibration/Rotation.h).
  const Eigen::JacobiSVD<Eigen::Matrix2d> svd(Eigen::Matrix2d(j.leftCols<2>()));
  return svd.singularValues()(0) * m_config.pixel_um;
}

EstimatorStep OnlineRecalibration::update(const TaskContext& ctx) {
  EstimatorStep out;
  const JacobianKey key{m_config.camera, m_config.stage};
  const std::string who = m_config.camera + "/" + m_config.stage;
  const double now_s = toSeconds(ctx.now);
  const Eigen::Vector2d centre(0.5 * (m_config.width_px - 1), 0.5 * (m_config.height_px - 1));

  auto cur = ctx.jacobians.find(key);
  if (cur == ctx.jacobians.end()) {
    m_installed.reset();
    out.telemetry["state"] = -1.0;  // nothing to recalibrate yet
    return out;
  }
  if (!m_installed || !sameJacobian(*m_installed, cur->second)) {
    const bool keeper_scaling = m_est.hasReference() &&
                                m_est.state() != est::ZoomScaleState::Anchoring &&
                                scaledCopy(cur->second, m_est.referenceJacobian());
    if (!keeper_scaling) {
      (void)m_est.setReference(cur->second, centre);  // a finite 2 x n: the engine checked it
    }
    m_installed = cur->second;
  }

  // The zoom drive: motion starts an episode; the tick that sees it stopped marks the frames.
  const bool moving = ctx.optics && ctx.optics->zoom_moving;
  if (moving && !m_was_moving) {
    m_stop_t_s.reset();
    m_frames_since_stop = 0;
    if (m_est.state() != est::ZoomScaleState::Anchoring) {
      out.events.push_back(
          {"online_calibration_converging",
           who + ": the zoom turns; M is re-estimated online from the tool's image",
           {{"camera", m_config.camera}, {"stage", m_config.stage}}});
    }
  }
  if (!moving && m_was_moving) {
    m_stop_t_s = now_s;
  }
  m_was_moving = moving;
  m_est.setZoomMoving(moving);

  auto f = ctx.perception.features.find(m_config.feature);
  if (f != ctx.perception.features.end() && f->second.detected &&
      f->second.frame_t_s != m_last_frame_t_s) {
    m_last_frame_t_s = f->second.frame_t_s;
    const bool after_stop = !m_stop_t_s || f->second.frame_t_s >= *m_stop_t_s;
    if (m_stop_t_s && after_stop) {
      ++m_frames_since_stop;
    }
    auto p = ctx.stages.positionAt(m_config.stage, fromSeconds(f->second.frame_t_s));
    const Eigen::Index n = m_est.referenceJacobian().cols();
    if (p && static_cast<Eigen::Index>(p->size()) >= n) {
      Eigen::VectorXd pv(n);
      // The tool rides on the slide, not on the encoder: after an axis reverses the slide lags it
      // by the play (2 um on an M-111: 0.5 px at 1x, 2 px at 4x, a bias k cannot absorb off the
      // lever). The perception's play model says where the slide sat at this frame.
      const std::vector<double>& slide = f->second.slide_offset_um;
      const bool on_slide = static_cast<Eigen::Index>(slide.size()) >= n;
      for (Eigen::Index i = 0; i < n; ++i) {
        const auto ui = static_cast<std::size_t>(i);
        pv(i) = (*p)[ui] + (on_slide ? slide[ui] : 0.0);
      }
      const Eigen::Vector2d u(f->second.measured.u_px, f->second.measured.v_px);
      auto st = m_est.update(pv, u, after_stop);
      if (st && st->used) {
        m_last_error_px = st->prediction_error_px;
        m_last_lambda = st->lambda;
      }
      if (st && st->refined_now) {
        const ImageJacobian j = m_est.rebaseRefined();
        out.jacobians.push_back({key, j});
        m_installed = j;
        const double M = magnification(j);
        out.events.push_back({"online_calibration_refined",
                              who + ": M " + formatNumber(std::round(M * 1e4) / 1e4) +
                                  ", the Jacobian refined online on the tool's travel",
                              {{"camera", m_config.camera},
                               {"stage", m_config.stage},
                               {"M", M},
                               {"jacobian_px_per_um", jacobianToJson(j)}}});
      }
      if (st && st->converged_now) {
        const double sd_rel = m_est.kSd() / std::abs(m_est.k());
        const ImageJacobian j = m_est.rebase();
        out.jacobians.push_back({key, j});
        m_installed = j;
        const double M = magnification(j);
        out.events.push_back({"online_calibration_converged",
                              who + ": M " + formatNumber(std::round(M * 1e4) / 1e4) + " +- " +
                                  formatNumber(std::round(M * sd_rel * 1e5) / 1e5) + ", online, " +
                                  std::to_string(m_frames_since_stop) +
                                  " frames after the zoom stopped",
                              {{"camera", m_config.camera},
                               {"stage", m_config.stage},
                               {"M", M},
                               {"M_sd", M * sd_rel},
                               {"frames_after_stop", m_frames_since_stop},
                               {"jacobian_px_per_um", jacobianToJson(j)}}});
      }
    }
  }

  const est::ZoomScaleState state = m_est.state();
  out.telemetry["state"] = static_cast<double>(static_cast<int>(state));
  if (state != est::ZoomScaleState::Anchoring) {
    const double M = magnification(m_est.currentJacobian());
    const double sd = m_est.kSd();
    out.telemetry["M"] = M;
    if (std::isfinite(sd)) {
      out.telemetry["M_sd"] = M * sd / std::abs(m_est.k());
    }
    out.telemetry["k"] = m_est.k();
    out.telemetry["prediction_error_px"] = m_last_error_px;
    out.telemetry["lambda"] = m_last_lambda;
    out.telemetry["frames_after_stop"] = m_frames_since_stop;
  }
  (void)now_s;
  return out;
}

}  // namespace umanip
