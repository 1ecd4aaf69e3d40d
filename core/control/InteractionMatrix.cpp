// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/control/InteractionMatrix.h"

#include <cmath>

#include <Eigen/SVD>

#include "devices/api/Checks.h"

namespace umanip {

Expected<InteractionMatrix> pointInteractionMatrix(const WeakPerspectiveOptics& optics, double u_px,
                                                   double v_px, double z_um) {
  constexpr std::string_view who = "interaction matrix";
  if (Status s = checkPositive(who, "magnification", optics.magnification); !s) {
    return s;
  }
  if (Status s = checkPositive(who, "pixel_x_um", optics.pixel_x_um); !s) {
    return s;
  }
  if (Status s = checkPositive(who, "pixel_y_um", optics.pixel_y_um); !s) {
    return s;
  }
  for (auto [name, v] :
       {std::pair{"u_px", u_px}, std::pair{"v_px", v_px}, std::pair{"z_um", z_um}}) {
    if (Status s = checkFinite(who, name, v); !s) {
      return s;
    }
  }
  const double mx = optics.magnification / optics.pixel_x_um;
  const double my = optics.magnification / optics.pixel_y_um;
  const double sx = optics.pixel_x_um;
  const double sy = optics.pixel_y_um;
  InteractionMatrix l;
  //      V_x  V_y  V_z  w_x         w_y        w_z
  l << mx, 0.0, 0.0, 0.0, mx * z_um, -(sy / sx) * v_px,  //
      0.0, my, 0.0, -my * z_um, 0.0, (sx / sy) * u_px;
  return l;
}

ImageJacobian imageStageJacobian(
    const InteractionMatrix& ls,
    const Eigen::Matrix<double, 3, Eigen::Dynamic>& objective_R_stage) {
  return ls.leftCols<3>() * objective_R_stage;
}

Eigen::Matrix<double, Eigen::Dynamic, 2> pseudoInverse(const ImageJacobian& j, double tolerance) {
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(j, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const auto& sv = svd.singularValues();
  Eigen::VectorXd inv = Eigen::VectorXd::Zero(sv.size());
  for (Eigen::Index i = 0; i < sv.size(); ++i) {
    if (sv(i) > tolerance) {
      inv(i) = 1.0 / sv(i);
    }
  }
  return svd.matrixV() * inv.asDiagonal() * svd.matrixU().transpose();
}

Status checkJacobian(const ImageJacobian& j) {
  if (j.cols() < 1) {
    return makeError(ErrorCode::InvalidArgument, "image jacobian: needs at least one stage axis");
  }
  for (Eigen::Index r = 0; r < j.rows(); ++r) {
    for (Eigen::Index c = 0; c < j.cols(); ++c) {
      if (!std::isfinite(j(r, c))) {
        return makeError(ErrorCode::InvalidArgument,
                         "image jacobian: J(" + std::to_string(r) + "," + std::to_string(c) +
                             ")=" + formatNumber(j(r, c)) + " is not finite");
      }
    }
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(j);
  const auto& sv = svd.singularValues();
  if (sv.size() < 2 || sv(1) <= 1e-9 * std::max(1.0, sv(0))) {
    return makeError(ErrorCode::InvalidArgument,
                     "image jacobian: rank < 2 (smallest singular value " +
                         formatNumber(sv.size() < 2 ? 0.0 : sv(1)) +
                         "): the stage axes cannot move the feature in both image directions");
  }
  return {};
}

}  // namespace umanip
