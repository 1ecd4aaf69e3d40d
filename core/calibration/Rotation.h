// SPDX-License-Identifier: GPL-3.0-or-later
// Rotations of the weak-perspective camera model (thesis 4.7), in the project's one convention
// (devices/sim/SimWorld.h): R = Rz(alpha) * Ry(beta) * Rx(gamma), the matrix printed under (4.7);
// alpha turns about the optical axis, beta and gamma tilt it.
//
// Under weak perspective a camera sees only the first two rows of R, scaled by the magnification.
// scaledRotationFromBlock() recovers the scale and the whole R from such a block, which is what
// (4.14)-(4.15) do: the thesis's closed form for T_y^2 is the inverse of the largest eigenvalue of
// A^T A, so the scale is the largest singular value of A (computed here by SVD, which keeps every
// row of A / scale inside the unit ball, so the square roots of (4.15) are always real).
#pragma once

#include <Eigen/Core>

#include "devices/api/Status.h"

namespace umanip::calib {

/// R = Rz(alpha) * Ry(beta) * Rx(gamma), angles in radians.
Eigen::Matrix3d rotationFromAngles(double alpha_rad, double beta_rad, double gamma_rad);

/// (alpha, beta, gamma) in radians of a rotation matrix, beta in [-pi/2, pi/2]. At |beta| = pi/2
/// (gimbal lock, a camera looking along the world's x axis) gamma is set to 0.
Eigen::Vector3d anglesFromRotation(const Eigen::Matrix3d& R);

struct ScaledRotation {
  double scale = 0;   ///< s > 0 with block = s * R.topLeftCorner<2, 2>()
  Eigen::Matrix3d R;  ///< a proper rotation (det +1)
  /// The other solution: the same block with the tilt mirrored (r13, r23 and hence r31, r32
  /// negated). Weak perspective of a plane cannot tell the two apart.
  Eigen::Matrix3d R_mirrored;
};

/// The same rotation with the tilt mirrored: r13 and r23 negated, the third row their rows' cross
/// product. Both give the same 2x2 block, so weak perspective of a plane cannot tell them apart.
Eigen::Matrix3d mirrorTilt(const Eigen::Matrix3d& R);

/// Scale and rotation from a 2x2 block A = s * R[0:2, 0:2] (for example M * r_ij of (4.12), or
/// r_ij / T_y of (4.13)). The third column takes the thesis's sign convention, r13 >= 0 and
/// r23 = -sgn(r11 r21 + r12 r22) |r23| (4.15); the third row is the cross product of the first two.
/// Refuses a non-finite or rank-deficient block (the points were collinear or the pattern is seen
/// edge-on), naming the singular values.
Expected<ScaledRotation> scaledRotationFromBlock(const Eigen::Matrix2d& A);

/// Scale and rotation from a 2x3 block B = s * R[0:2, :] (non-coplanar points: the tilt's sign is
/// observable). B is first replaced by the nearest s * (two orthonormal rows) in the Frobenius
/// norm (an orthogonal Procrustes fit), then completed with the cross product. Refuses a
/// non-finite or rank-deficient block.
Expected<ScaledRotation> scaledRotationFromRows(const Eigen::Matrix<double, 2, 3>& B);

}  // namespace umanip::calib
