// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/estimation/OnlineCalibration.h"

#include <algorithm>
#include <cmath>
#include <string>

#include <Eigen/Dense>

#include "core/calibration/Rotation.h"
#include "devices/api/Checks.h"

namespace umanip::est {

namespace {

constexpr const char* kWho = "online calibration";
constexpr double kRadToDeg = 180.0 / 3.14159265358979323846;

Status checkLambda(const char* field, double v) {
  if (std::isfinite(v) && v > 0.0 && v <= 1.0) {
    return {};
  }
  return makeError(ErrorCode::InvalidArgument,
                   std::string(kWho) + ": " + field + "=" + formatNumber(v) + " is outside (0, 1]");
}

/// theta = (p11 p12 p13 p14 p21 p22 p23 p24) <-> P.
Eigen::Matrix<double, 2, 4> toP(const Eigen::VectorXd& theta) {
  Eigen::Matrix<double, 2, 4> P;
  P.row(0) = theta.segment<4>(0).transpose();
  P.row(1) = theta.segment<4>(4).transpose();
  return P;
}

}  // namespace

Expected<OnlineCalibration> OnlineCalibration::create(const OnlineCalibrationOptions& o) {
  if (Status s = checkPositive(kWho, "pixel_um", o.pixel_um); !s) {
    return s;
  }
  for (auto [name, v] : {std::pair{"cx_px", o.cx_px}, std::pair{"cy_px", o.cy_px}}) {
    if (Status s = checkFinite(kWho, name, v); !s) {
      return s;
    }
  }
  if (Status s = checkLambda("lambda", o.lambda); !s) {
    return s;
  }
  if (Status s = checkLambda("lambda_moving", o.lambda_moving); !s) {
    return s;
  }
  if (o.play_axes < 0 || o.play_axes > 3) {
    return makeError(
        ErrorCode::InvalidArgument,
        std::string(kWho) + ": play_axes=" + std::to_string(o.play_axes) + " must be in [0, 3]");
  }
  if (o.hold_updates < 0) {
    return makeError(
        ErrorCode::InvalidArgument,
        std::string(kWho) + ": hold_updates=" + std::to_string(o.hold_updates) + " must be >= 0");
  }
  for (auto [name, v] : {std::pair{"delta", o.delta}, std::pair{"delta_z", o.delta_z},
                         std::pair{"min_z_spread_um", o.min_z_spread_um}}) {
    if (Status s = checkNonNegative(kWho, name, v); !s) {
      return s;
    }
  }
  for (Eigen::Index i = 0; i < 8; ++i) {
    const double v = o.prior_P(i / 4, i % 4);
    if (Status s = checkFinite(
            kWho, "prior_P(" + std::to_string(i / 4) + "," + std::to_string(i % 4) + ")", v);
        !s) {
      return s;
    }
  }
  if (!o.prior_R.allFinite()) {
    return makeError(ErrorCode::InvalidArgument, std::string(kWho) + ": prior_R is not finite");
  }
  if (o.world_origin_um && !o.world_origin_um->allFinite()) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(kWho) + ": world_origin_um is not finite");
  }
  return OnlineCalibration(o);
}

Status OnlineCalibration::start(const Eigen::Vector3d& first_world_um,
                                const Eigen::Vector2d& first_centred_px) {
  m_origin = m_opt.world_origin_um.value_or(first_world_um);
  // The prior in internal coordinates: the X, Y, Z columns from prior_P, the offset column from
  // the first observation (what prior_P's columns leave of it), so a prior P that knows nothing of
  // the offset (hundreds of px) does not pull the estimate toward the image centre.
  const Eigen::Matrix<double, 2, 4>& P0 = m_opt.prior_P;
  const Eigen::Vector3d x0 = first_world_um - m_origin;
  const int na = m_opt.play_axes;
  Eigen::VectorXd theta0 = Eigen::VectorXd::Zero(8 + 2 * na);
  Eigen::VectorXd delta = Eigen::VectorXd::Constant(8 + 2 * na, m_opt.delta);  // play: prior 0
  for (int r = 0; r < 2; ++r) {
    theta0.segment<3>(4 * r) = P0.row(r).head<3>().transpose();
    theta0(4 * r + 3) = first_centred_px(r) - P0.row(r).head<3>().dot(x0);
    delta.segment<4>(4 * r) << m_opt.delta, m_opt.delta, m_opt.delta_z, m_opt.delta;
  }
  auto rls = Rls::create(8 + 2 * na, 2, theta0, delta);
  if (!rls) {
    return rls.error().withContext(kWho);
  }
  m_rls = std::move(*rls);
  return {};
}

void OnlineCalibration::setZoomMoving(bool moving) {
  if (m_moving && !moving) {
    m_hold_left = m_opt.hold_updates;
  }
  if (moving) {
    m_hold_left = 0;
  }
  m_moving = moving;
}

double OnlineCalibration::currentLambda() const noexcept {
  return m_moving || m_hold_left > 0 ? m_opt.lambda_moving : m_opt.lambda;
}

Expected<OnlineCalibrationStep> OnlineCalibration::update(const Eigen::Vector3d& world_um,
                                                          const Eigen::Vector2d& image_px,
                                                          const Eigen::Vector3d& direction) {
  static constexpr const char* kWorld[] = {"world_x_um", "world_y_um", "world_z_um"};
  for (int i = 0; i < 3; ++i) {
    if (Status s = checkFinite(kWho, kWorld[i], world_um(i)); !s) {
      return s;
    }
  }
  if (Status s = checkFinite(kWho, "u_px", image_px.x()); !s) {
    return s;
  }
  if (Status s = checkFinite(kWho, "v_px", image_px.y()); !s) {
    return s;
  }
  const Eigen::Vector2d y = image_px - Eigen::Vector2d(m_opt.cx_px, m_opt.cy_px);
  if (!m_rls) {
    if (Status s = start(world_um, y); !s) {
      return s;
    }
  }
  const Eigen::Vector3d xc = world_um - m_origin;
  const int na = m_opt.play_axes;
  Eigen::MatrixXd phi = Eigen::MatrixXd::Zero(8 + 2 * na, 2);
  const Eigen::Vector4d h(xc.x(), xc.y(), xc.z(), 1.0);
  phi.block<4, 1>(0, 0) = h;
  phi.block<4, 1>(4, 1) = h;
  phi.block(8, 0, na, 1) = direction.head(na);
  phi.block(8 + na, 1, na, 1) = direction.head(na);
  const double lambda = currentLambda();
  auto u = m_rls->update(phi, y, lambda);
  if (!u) {
    return u.error().withContext(kWho);
  }
  if (!m_moving && m_hold_left > 0) {
    --m_hold_left;
  }
  ++m_updates;
  OnlineCalibrationStep s;
  s.error_px = u->prior_error;
  s.predicted_px = image_px - s.error_px;
  s.prediction_error_px = s.error_px.norm();
  s.posterior_error_px = u->posterior_error.norm();
  s.lambda = lambda;
  return s;
}

Eigen::Matrix<double, 2, 4> OnlineCalibration::projection() const {
  if (!m_rls) {
    return m_opt.prior_P;  // no sample yet
  }
  Eigen::Matrix<double, 2, 4> P = toP(m_rls->theta());
  P.col(3) -= P.leftCols<3>() * m_origin;
  return P;
}

Eigen::Vector2d OnlineCalibration::predictPx(const Eigen::Vector3d& world_um,
                                             const Eigen::Vector3d& direction) const {
  const Eigen::Matrix<double, 2, 4> P = projection();
  Eigen::Vector2d px =
      P.leftCols<3>() * world_um + P.col(3) + Eigen::Vector2d(m_opt.cx_px, m_opt.cy_px);
  const int na = m_opt.play_axes;
  if (m_rls && na > 0) {
    const Eigen::VectorXd& th = m_rls->theta();
    px.x() += th.segment(8, na).dot(direction.head(na));
    px.y() += th.segment(8 + na, na).dot(direction.head(na));
  }
  return px;
}

Eigen::VectorXd OnlineCalibration::playUm() const {
  const int na = m_opt.play_axes;
  Eigen::VectorXd b = Eigen::VectorXd::Zero(na);
  if (!m_rls) {
    return b;
  }
  const Eigen::VectorXd& th = m_rls->theta();
  const Eigen::Matrix<double, 2, 4> P = toP(th);
  for (int i = 0; i < na; ++i) {
    const Eigen::Vector2d q(th(8 + i), th(8 + na + i));
    const double n2 = P.col(i).squaredNorm();
    b(i) = n2 > 0.0 ? -2.0 * q.dot(P.col(i)) / n2 : 0.0;
  }
  return b;
}

Eigen::Vector3d AxisDirections::update(const Eigen::Vector3d& p, int axes) {
  if (!m_extreme) {
    m_extreme = p;
  }
  for (int i = 0; i < std::clamp(axes, 0, 3); ++i) {
    double& e = (*m_extreme)(i);
    double& d = m_dir(i);
    if (d == 0.0) {
      if (std::abs(p(i) - e) > m_reversal_um) {
        d = p(i) > e ? 1.0 : -1.0;
        e = p(i);
      }
    } else if (d > 0.0 ? p(i) > e : p(i) < e) {
      e = p(i);  // further along
    } else if (std::abs(p(i) - e) > m_reversal_um) {
      d = -d;  // back by more than the threshold: reversed
      e = p(i);
    }
  }
  return m_dir;
}

Expected<ProjectionDecomposition> OnlineCalibration::decompose() const {
  if (!m_rls || m_rls->updates() == 0) {
    return makeError(ErrorCode::InvalidState, std::string(kWho) + ": no sample yet");
  }
  const Eigen::Matrix<double, 2, 4> P = projection();
  // Weighted mean and spread of Z (internal frame) from the information of the first output:
  // its rows are (X, Y, Z, 1), so R(3,3) = sum beta, R(2,3) = sum beta Z, R(2,2) = sum beta Z^2.
  const Eigen::MatrixXd& R = m_rls->information();
  const double w = R(3, 3);
  const double z_mean = R(2, 3) / w;
  const double z_var = std::max(0.0, R(2, 2) / w - z_mean * z_mean);
  ProjectionDecomposition d;
  d.z_spread_um = std::sqrt(z_var);
  d.z_observed = d.z_spread_um >= m_opt.min_z_spread_um && m_opt.min_z_spread_um > 0.0;
  const Eigen::Matrix<double, 2, 3> B = P.leftCols<3>();
  auto sr = d.z_observed ? calib::scaledRotationFromRows(B)
                         : calib::scaledRotationFromBlock(B.leftCols<2>());
  if (!sr) {
    return sr.error().withContext(std::string(kWho) + ": decomposing P after " +
                                  std::to_string(m_updates) + " updates");
  }
  d.R = sr->R;
  if (!d.z_observed && (sr->R_mirrored - m_opt.prior_R).norm() < (sr->R - m_opt.prior_R).norm()) {
    d.R = sr->R_mirrored;
  }
  const double s = sr->scale;  // px per um: M / pixel_um
  d.M = s * m_opt.pixel_um;
  const Eigen::Vector3d ang = calib::anglesFromRotation(d.R) * kRadToDeg;
  d.alpha_deg = ang(0);
  d.beta_deg = ang(1);
  d.gamma_deg = ang(2);
  // (tx, ty): P's offset column is s (R[0:2,:] . 0 + t), except that an unobserved Z column holds
  // its prior instead of s R[0:2, 2]: the offset then absorbed the difference at the data's mean Z.
  Eigen::Vector2d off = P.col(3);
  if (!d.z_observed) {
    const double z_abs = z_mean + m_origin.z();
    off += (P.col(2) - s * d.R.block<2, 1>(0, 2)) * z_abs;
  }
  d.tx_um = off(0) / s;
  d.ty_um = off(1) / s;
  return d;
}

}  // namespace umanip::est
