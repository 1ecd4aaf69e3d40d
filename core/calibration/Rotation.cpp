// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/calibration/Rotation.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Geometry>
#include <Eigen/SVD>

#include "devices/api/Checks.h"

namespace umanip::calib {

Eigen::Matrix3d rotationFromAngles(double alpha_rad, double beta_rad, double gamma_rad) {
  return (Eigen::AngleAxisd(alpha_rad, Eigen::Vector3d::UnitZ()) *
          Eigen::AngleAxisd(beta_rad, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(gamma_rad, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

Eigen::Vector3d anglesFromRotation(const Eigen::Matrix3d& R) {
  const double beta = std::asin(std::clamp(-R(2, 0), -1.0, 1.0));
  if (std::abs(std::cos(beta)) < 1e-12) {
    return {std::atan2(-R(0, 1), R(1, 1)), beta, 0.0};
  }
  return {std::atan2(R(1, 0), R(0, 0)), beta, std::atan2(R(2, 1), R(2, 2))};
}

namespace {

Status checkBlock(const auto& block, const Eigen::VectorXd& sv, const char* what) {
  if (!block.allFinite()) {
    return makeError(ErrorCode::InvalidArgument, std::string(what) + ": not finite");
  }
  if (!(sv(0) > 0.0) || sv(1) <= 1e-9 * sv(0)) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(what) + ": rank < 2 (singular values " + formatNumber(sv(0)) +
                         ", " + formatNumber(sv(1)) +
                         "): the points are collinear or the pattern is seen edge-on");
  }
  return {};
}

Eigen::Matrix3d embed(const Eigen::Matrix2d& r2) {
  Eigen::Matrix3d r = Eigen::Matrix3d::Identity();
  r.topLeftCorner<2, 2>() = r2;
  return r;
}

}  // namespace

Eigen::Matrix3d mirrorTilt(const Eigen::Matrix3d& R) {
  Eigen::Matrix3d m = R;
  m(0, 2) = -R(0, 2);
  m(1, 2) = -R(1, 2);
  m.row(2) = m.row(0).cross(m.row(1));
  return m;
}

Expected<ScaledRotation> scaledRotationFromBlock(const Eigen::Matrix2d& A) {
  Eigen::JacobiSVD<Eigen::Matrix2d> svd(A, Eigen::ComputeFullU | Eigen::ComputeFullV);
  if (Status s = checkBlock(A, svd.singularValues(), "rotation block"); !s) {
    return s;
  }
  // A / s = U diag(1, c) V^T with c <= 1. Make U and V proper rotations; a reflection moves into
  // the sign of c. Then A / s is exactly the top-left block of blk(U) * Rx(theta) * blk(V)^T with
  // cos(theta) = +-c, and the two signs of sin(theta) are the two tilt solutions.
  Eigen::Matrix2d U = svd.matrixU(), V = svd.matrixV();
  const double s = svd.singularValues()(0);
  double c = std::min(1.0, svd.singularValues()(1) / s);
  if (U.determinant() < 0) {
    U.col(1) *= -1.0;
    c = -c;
  }
  if (V.determinant() < 0) {
    V.col(1) *= -1.0;
    c = -c;
  }
  const double sn = std::sqrt(std::max(0.0, 1.0 - c * c));
  Eigen::Matrix3d rx;
  rx << 1, 0, 0, 0, c, -sn, 0, sn, c;
  Eigen::Matrix3d R = embed(U) * rx * embed(V).transpose();
  // Thesis convention (4.15): r13 >= 0 (then r23's sign follows from the rows' orthogonality).
  if (R(0, 2) < 0.0 || (R(0, 2) == 0.0 && R(1, 2) < 0.0)) {
    R = mirrorTilt(R);
  }
  return ScaledRotation{s, R, mirrorTilt(R)};
}

Expected<ScaledRotation> scaledRotationFromRows(const Eigen::Matrix<double, 2, 3>& B) {
  Eigen::JacobiSVD<Eigen::Matrix<double, 2, 3>> svd(B, Eigen::ComputeFullU | Eigen::ComputeFullV);
  if (Status s = checkBlock(B, svd.singularValues(), "rotation rows"); !s) {
    return s;
  }
  // Orthogonal Procrustes: the nearest matrix with orthonormal rows is U V^T, and the best common
  // scale for it is the mean singular value.
  const Eigen::Matrix<double, 2, 3> q = svd.matrixU() * svd.matrixV().leftCols<2>().transpose();
  Eigen::Matrix3d R;
  R.row(0) = q.row(0);
  R.row(1) = q.row(1);
  R.row(2) = q.row(0).cross(q.row(1));
  const double s = 0.5 * (svd.singularValues()(0) + svd.singularValues()(1));
  return ScaledRotation{s, R, mirrorTilt(R)};
}

}  // namespace umanip::calib
