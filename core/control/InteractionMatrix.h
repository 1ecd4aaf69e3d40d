// SPDX-License-Identifier: GPL-3.0-or-later
// The point-feature interaction matrix of thesis appendix A under weak perspective (A.0.5), and
// the image-to-stage Jacobian built from it. Erratum (DESIGN.md): A.0.5 lists five velocity
// components for a 2x6 matrix; the V_z column is zero under weak perspective, and we keep the 2x6
// form with that zero column, ordered (V_x, V_y, V_z, w_x, w_y, w_z).
#pragma once

#include <Eigen/Core>

#include "devices/api/Status.h"

namespace umanip {

using InteractionMatrix = Eigen::Matrix<double, 2, 6>;
/// Image velocity (px/s) per stage axis velocity (um/s): 2 x number of stage axes.
using ImageJacobian = Eigen::Matrix<double, 2, Eigen::Dynamic>;

/// Weak-perspective optics of one camera: total magnification M and effective pixel size of the
/// sensor cells (s_x, s_y in um), as in (A.0.2).
struct WeakPerspectiveOptics {
  double magnification = 1.0;
  double pixel_x_um = 1.0;
  double pixel_y_um = 1.0;
};

/// L_s of (A.0.5) for a point at image coordinates (u, v) in px relative to the image centre and
/// depth z_um in the objective frame. Refuses a non-finite or non-positive M or pixel size.
Expected<InteractionMatrix> pointInteractionMatrix(const WeakPerspectiveOptics& optics, double u_px,
                                                   double v_px, double z_um);

/// The image-to-stage Jacobian for a Cartesian (translation-only) stage: the translational
/// columns of L_s times the rotation objective_R_stage (columns: stage axes expressed in the
/// objective frame; 3 x n, n = stage axes used). The zero V_z column makes the stage z axis
/// invisible to a top camera unless the stage is tilted.
ImageJacobian imageStageJacobian(const InteractionMatrix& ls,
                                 const Eigen::Matrix<double, 3, Eigen::Dynamic>& objective_R_stage);

/// Moore-Penrose pseudo-inverse (n x 2) by SVD; singular values below tolerance count as zero.
Eigen::Matrix<double, Eigen::Dynamic, 2> pseudoInverse(const ImageJacobian& j,
                                                       double tolerance = 1e-9);

/// Checks a Jacobian: finite entries, at least one column, rank 2 (the feature can be moved in
/// both image directions). The error names the field and value.
Status checkJacobian(const ImageJacobian& j);

}  // namespace umanip
