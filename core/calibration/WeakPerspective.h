// SPDX-License-Identifier: GPL-3.0-or-later
// The weak-perspective microscope model of thesis 4.2 and its calibration from point
// correspondences (static glass patterns 4.2.1, or a virtual pattern traced by an end effector
// 4.2.2).
//
// Model, in the project's one convention (devices/sim/SimWorld.h):
//   objective frame   (x_o, y_o) = R[0:2, :] p_w + (t_x, t_y)        R: core/calibration/Rotation.h
//   weak perspective  (u', v') = M (x_o, y_o)   undistorted sensor coordinates in um, relative to
//                                               the image centre
//   radial distortion u' = u (1 + kappa1 r^2), v' = v (1 + kappa1 r^2), r^2 = u^2 + v^2, with
//                     (u, v) the distorted (observed) sensor coordinates in um (DESIGN errata)
//   pixels            u_px = cx + u / pixel_um,  v_px = cy + v / pixel_um
//
// Calibration (calibrateWeakPerspective):
//   1. Radial alignment constraint (4.13): (u, v) is parallel to (m, n) = R[0:2,:] p + t whatever
//      M and kappa1 are. Solved as a homogeneous system (null vector by SVD), so a world origin
//      near the optical axis (t_y ~ 0, where (4.13)'s division by t_y blows up) is fine.
//      Coplanar points (a glass pattern, or a virtual pattern at one height): solved in the
//      plane's own frame, then the rotation follows from scaledRotationFromBlock, with the tilt's
//      sign ambiguity of a plane under weak perspective (resolved by the prior, if given, else by
//      the thesis's r13 >= 0). Non-coplanar points (a virtual pattern on two or more heights):
//      scaledRotationFromRows, and the tilt's sign is observed.
//   2. M and kappa1 by linear least squares, two equations per point (the corrected (4.17)):
//      M m - kappa1 u r^2 = u and M n - kappa1 v r^2 = v.
//   3. Refinement: Levenberg-Marquardt on the reprojection error in pixels over all parameters
//      (M, kappa1, the three angles, t_x, t_y), started from steps 1-2. The rotation is updated
//      as R <- exp([w]x) R (the same three degrees of freedom as the angles, without their gimbal
//      lock); coplanar points keep the tilt branch chosen in step 1.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "devices/api/Status.h"

namespace umanip::calib {

struct WeakPerspectiveModel {
  double M = 1.0;                                   ///< total magnification
  double kappa1_per_um2 = 0.0;                      ///< radial distortion (sensor um^-2)
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();  ///< world -> objective rotation
  double tx_um = 0.0, ty_um = 0.0;                  ///< world origin in the objective frame
  double pixel_um = 1.0;                            ///< sensor cell size (square cells)
  double cx_px = 0.0, cy_px = 0.0;                  ///< image centre: (width-1)/2, (height-1)/2

  /// Where a world point appears, in pixels (distortion applied by solving (4.11) for (u, v)).
  /// NaN when (4.11) has no solution (kappa1 < 0 and the point beyond the distortion's fold).
  Eigen::Vector2d projectPx(const Eigen::Vector3d& world_um) const;
  /// Undistorted sensor coordinates (u', v') in um of an observed pixel.
  Eigen::Vector2d undistortUm(const Eigen::Vector2d& image_px) const;
  /// d(u_px, v_px) / d(world x, y, z) at a world point (distortion included): the image-to-stage
  /// Jacobian when the world frame is a stage's frame (px per um, 2x3).
  Eigen::Matrix<double, 2, 3> jacobianPxPerUm(const Eigen::Vector3d& world_um) const;
  /// um in the object per px at the image centre: pixel_um / M.
  double umPerPx() const { return pixel_um / M; }
  /// (alpha, beta, gamma) in degrees (Rotation.h's convention).
  Eigen::Vector3d anglesDeg() const;
  /// {"M", "kappa1_per_um2", "alpha_deg", "beta_deg", "gamma_deg", "tx_um", "ty_um", "pixel_um",
  ///  "cx_px", "cy_px", "R": [[...],[...],[...]]}
  nlohmann::json toJson() const;
  /// The inverse of toJson (R from "R" when present, else from the angles). Names a missing or
  /// non-finite field, or a non-positive M or pixel_um.
  static Expected<WeakPerspectiveModel> fromJson(const nlohmann::json& j);
};

/// One correspondence: a world point (um) and where it was observed (px).
struct Correspondence {
  Eigen::Vector3d world_um = Eigen::Vector3d::Zero();
  Eigen::Vector2d image_px = Eigen::Vector2d::Zero();
};

struct CalibrationOptions {
  double pixel_um = 0.0;  ///< required, > 0
  double cx_px = 0.0, cy_px = 0.0;
  bool estimate_distortion = true;  ///< false: kappa1 = 0 (few points, or a narrow field)
  bool refine = true;               ///< step 3
  /// Resolves the tilt-sign ambiguity of coplanar points: the solution whose rotation is nearer
  /// this one is taken (for example the camera's nominal mounting). Without it: r13 >= 0.
  std::optional<Eigen::Matrix3d> prior_R;
  /// Points whose distance to the best-fit plane is below this count as coplanar (um).
  double coplanar_tolerance_um = 0.5;
};

/// Reprojection error (5.1): distances between observed and reprojected points.
struct ReprojectionStats {
  /// std is the population one (rms^2 = mean^2 + std^2).
  double mean_px = 0, std_px = 0, max_px = 0, rms_px = 0;
  std::vector<double> errors_px;  ///< per correspondence, in input order
};

/// One standard deviation of each parameter, from the refined fit's covariance
/// sigma^2 (J^T J)^-1 (J: the pixel residuals' Jacobian at the solution, sigma^2 = the sum of
/// squared residuals / (2n - p), p the parameters estimated), propagated to the reported parameters
/// (angles in the world frame, t of the world origin) by their derivatives. A parameter the points
/// do not observe (the tilt of a coplanar pattern seen face-on) gets +inf.
struct ParameterUncertainty {
  double M = 0, kappa1_per_um2 = 0, alpha_deg = 0, beta_deg = 0, gamma_deg = 0, tx_um = 0,
         ty_um = 0;
  double sigma_px = 0;  ///< the residuals' standard deviation per image coordinate
  /// {"M": ..., ...}; +inf as null ("not observed").
  nlohmann::json toJson() const;
};

struct CalibrationResult {
  WeakPerspectiveModel model;
  ReprojectionStats reprojection;
  /// With refine and more equations than parameters (2n > p).
  std::optional<ParameterUncertainty> uncertainty;
  bool coplanar = false;          ///< the points lie on one plane (tilt sign not observed)
  int iterations = 0;             ///< of the refinement
  double condition_number = 0;    ///< of the RAC system (large: a poorly spread pattern)
  nlohmann::json toJson() const;  ///< {"model": ..., "reprojection": {mean_px,...}, ...}
};

/// Calibrates from at least 6 correspondences (5 unknowns of (4.13) plus one, and two more for
/// M and kappa1); points off one plane need at least 7 (the 3-D RAC has 8 unknowns up to scale).
/// Refuses: fewer points; non-finite values; collinear points; a bad pixel size or image centre;
/// all points on one line through the image centre (the RAC is then degenerate); two
/// correspondences of one world point (a repeated point); a prior_R that is not a rotation. Each
/// error names the problem and the numbers (ErrorCode::InvalidArgument). The plane's frame of
/// coplanar points has its normal oriented so that its largest component is positive (a glass
/// pattern in the world x-y plane: the plane's frame is the world's, and r13 >= 0 is the thesis's
/// rule).
Expected<CalibrationResult> calibrateWeakPerspective(const std::vector<Correspondence>& points,
                                                     const CalibrationOptions& options);

ReprojectionStats reprojectionErrors(const WeakPerspectiveModel& model,
                                     const std::vector<Correspondence>& points);

/// The one outlier rule of every calibration (virtual patterns and glass grids alike). The limit is
/// max(min_px, factor x the median reprojection error). First the model is fitted to the better
/// half of the points (three concentration steps, as least trimmed squares does: a least-squares
/// fit to every point is pulled by the outliers themselves), the points it misses by more than the
/// limit are set aside, the model is solved on the rest, and those it predicts within the limit
/// come back. Then, on that fit, the point with the largest error over the limit is dropped and the
/// model solved again, one point at a time, until none is over. More than max_fraction of the
/// points dropped is a failure: the feature was mislocated, not a few points disturbed.
struct OutlierRule {
  double factor = 5.0;
  double min_px = 0.5;
  double max_fraction = 0.2;
  /// The rule in words, with its numbers (shown to the operator and kept in the record).
  std::string describe() const;
};

struct RobustCalibration {
  CalibrationResult result;               ///< the fit on `used` (its errors_px in used's order)
  std::vector<std::size_t> used;          ///< indices into the points given, in order
  std::vector<std::size_t> outliers;      ///< dropped by the rule, in the order dropped
  std::vector<double> outlier_errors_px;  ///< each outlier's error when it was dropped
};

/// calibrateWeakPerspective, then the outlier rule. Errors: those of the solver (named), an invalid
/// rule, or too many outliers (naming how many, the limit and the rule).
Expected<RobustCalibration> calibrateRejectingOutliers(const std::vector<Correspondence>& points,
                                                       const CalibrationOptions& options,
                                                       const OutlierRule& rule = {});

/// Every point of a robust calibration for the record: world_um, image_px, the model's
/// predicted_px and its role, "used" or "outlier" for the points given to the fit (in their order)
/// and "heldout" for the points kept out of it.
nlohmann::json correspondencesJson(const RobustCalibration& robust,
                                   const std::vector<Correspondence>& fitted,
                                   const std::vector<Correspondence>& heldout);

}  // namespace umanip::calib
