// SPDX-License-Identifier: GPL-3.0-or-later
// Online calibration of the top microscope (thesis 4.3): the weak-perspective projection matrix
// estimated by recursive least squares (core/estimation/Rls.h) from one correspondence per tick,
// a world point (the stage encoders, um) and where the tracked feature appears (px), then split
// into magnification, rotation and translation (4.39).
//
// Model (2x4, the thesis's 2x3 (4.22) plus a Z column):
//   u - cx = p1 . (X, Y, Z, 1),  v - cy = p2 . (X, Y, Z, 1)
// with (u, v) ABSOLUTE pixels as the detector gives them and (cx, cy) the image centre of the
// options, so P maps world um to pixels RELATIVE TO THE IMAGE CENTRE, px per um in its first three
// columns. Under the project's camera model (core/calibration/WeakPerspective.h, distortion
// neglected) P = (M / pixel_um) [R[0:2, :] | (tx, ty)]. Internally the world points are taken
// relative to an origin (the first sample's, unless set), which keeps the offset column well
// conditioned; projection() is expressed in the caller's world frame.
//
// Planar motion (a sample stage moving in x-y, as in 5.2.2) leaves the Z column unobservable (it is
// then the offset column times a constant). The RLS prior keeps every column regularised toward the
// prior P, the Z column with a much larger weight (delta_z), so it stays at its prior unless the
// data move in Z by more than the prior's weight; the decomposition then uses the 2x2 block
// (calib::scaledRotationFromBlock) when the weighted spread of Z in memory is below
// min_z_spread_um, else the full 2x3 (calib::scaledRotationFromRows), and reports which.
//
// Backlash (issue 11): a stage's encoders sit on its motors, so after an axis reverses the slide
// that carries the feature lags them by half the axis's play b: slide = encoder - (b / 2) d, with d
// the direction the axis last moved (+1, -1; 0 before it moved). With play_axes > 0 the model has
// one more column per axis for d, u - cx = p1 . (X, Y, Z, 1) + q1 . d (and v), estimated with P:
// q = -(1/2) P[:, axis] b, so P is the slide's projection, not one tilted by the play (on a circle
// the play is a lag of b / 2 along the path, a rotation of about b / (2 r) if it is not modelled),
// and playUm() recovers b. The caller tracks d (AxisDirections).
//
// Forgetting: lambda while the optics are still, lambda_moving while setZoomMoving(true) and for
// hold_updates updates after it turns false (frames exposed while the motor turned are still being
// delivered), the thesis's faster forgetting while the zoom motor turns.
//
// Thread: one estimator is used by one thread (the engine thread); not synchronised.
#pragma once

#include <optional>

#include <Eigen/Core>

#include "core/estimation/Rls.h"
#include "devices/api/Status.h"

namespace umanip::est {

struct OnlineCalibrationOptions {
  double pixel_um = 0.0;  ///< sensor cell size, required > 0
  double cx_px = 0.0;     ///< image centre: (width - 1) / 2 for the project's pixel convention
  double cy_px = 0.0;
  double lambda = 0.95;         ///< forgetting factor while the optics are still, (0, 1]
  double lambda_moving = 0.55;  ///< while the zoom moves, (0, 1]
  int hold_updates = 2;         ///< updates at lambda_moving after the zoom stopped, >= 0
  /// Prior weights in the units of R's diagonal: um^2 for the X, Y (delta) and Z (delta_z)
  /// columns, samples for the offset column (delta). Each >= 0; delta > 0 keeps R + D invertible
  /// before the data excite every direction.
  double delta = 1e-6;
  double delta_z = 1e4;
  /// The prior P (theta0) of the X, Y, Z columns (px per um; zero by default). The offset
  /// column's prior is taken from the first observation (the offset that puts the first sample
  /// where it was seen under the prior's other columns), so prior_P's own column 3 is not used.
  Eigen::Matrix<double, 2, 4> prior_P = Eigen::Matrix<double, 2, 4>::Zero();
  /// The origin of the internal world coordinates; unset: the first sample's world point.
  std::optional<Eigen::Vector3d> world_origin_um;
  /// Weighted standard deviation of Z in memory above which the Z column is decomposed too.
  double min_z_spread_um = 1.0;
  /// Stage axes (X, Y, Z in order, 0..3) whose play is estimated with P (above); 0: none.
  int play_axes = 0;
  /// Picks between the two tilt solutions of a planar fit (weak perspective cannot tell them).
  Eigen::Matrix3d prior_R = Eigen::Matrix3d::Identity();
};

/// The direction each stage axis last moved (+1, -1; 0 before it has moved by more than
/// reversal_um), from its encoders: an axis reverses once it has gone back by more than
/// reversal_um from the extreme it reached.
class AxisDirections {
 public:
  explicit AxisDirections(double reversal_um = 0.05) : m_reversal_um(reversal_um) {}
  /// One encoder reading (um per axis, up to 3); returns the directions (zeros beyond its size).
  Eigen::Vector3d update(const Eigen::Vector3d& encoders_um, int axes);

 private:
  double m_reversal_um;
  std::optional<Eigen::Vector3d> m_extreme;
  Eigen::Vector3d m_dir = Eigen::Vector3d::Zero();
};

/// (4.39): P = (M / pixel_um) [R[0:2, :] | (tx, ty)].
struct ProjectionDecomposition {
  double M = 0.0;
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  double alpha_deg = 0.0, beta_deg = 0.0, gamma_deg = 0.0;  ///< core/calibration/Rotation.h
  double tx_um = 0.0, ty_um = 0.0;  ///< the world origin in the objective frame
  bool z_observed = false;          ///< the 2x3 block was used (else the 2x2 block)
  double z_spread_um = 0.0;         ///< weighted standard deviation of Z in memory
};

/// What one update saw.
struct OnlineCalibrationStep {
  Eigen::Vector2d predicted_px = Eigen::Vector2d::Zero();  ///< a priori, absolute px
  Eigen::Vector2d error_px = Eigen::Vector2d::Zero();      ///< observed - predicted (4.26)
  double prediction_error_px = 0.0;                        ///< |error_px|
  double posterior_error_px = 0.0;                         ///< |observed - P(t) X| after the update
  double lambda = 1.0;  ///< the forgetting factor this update used
};

class OnlineCalibration {
 public:
  /// Refuses a non-positive or non-finite pixel size, a lambda outside (0, 1], a negative
  /// hold_updates, delta or delta_z, or a non-finite prior, naming the option.
  static Expected<OnlineCalibration> create(const OnlineCalibrationOptions& options);

  /// One correspondence: the world point (um, the encoders) and its observed image point (absolute
  /// px), with the direction each axis last moved (used with play_axes > 0). Refuses a non-finite
  /// coordinate, naming it; the estimator is then unchanged.
  Expected<OnlineCalibrationStep> update(
      const Eigen::Vector3d& world_um, const Eigen::Vector2d& image_px,
      const Eigen::Vector3d& direction = Eigen::Vector3d::Zero());

  /// Signals the zoom motor turning (true) or stopped (false).
  void setZoomMoving(bool moving);
  bool zoomMoving() const noexcept { return m_moving; }
  /// The lambda the next update will use.
  double currentLambda() const noexcept;

  /// The estimate: world um (the caller's frame) -> px relative to the image centre.
  Eigen::Matrix<double, 2, 4> projection() const;
  /// Where the estimate puts a world point reached moving along direction, absolute px.
  Eigen::Vector2d predictPx(const Eigen::Vector3d& world_um,
                            const Eigen::Vector3d& direction = Eigen::Vector3d::Zero()) const;
  /// The play estimated per axis (um, play_axes entries; empty without): b = -2 q . P[:, axis] /
  /// |P[:, axis]|^2.
  Eigen::VectorXd playUm() const;
  /// (4.39) of the current estimate. Errors before the first update, or when the block is
  /// rank-deficient (the data do not determine it yet).
  Expected<ProjectionDecomposition> decompose() const;

  long updates() const noexcept { return m_updates; }
  const OnlineCalibrationOptions& options() const noexcept { return m_opt; }
  /// The underlying estimator (theta = (p11 p12 p13 p14 p21 p22 p23 p24, then q1 and q2 of
  /// play_axes entries each) in the internal world frame), or nullptr before the first update.
  const Rls* rls() const noexcept { return m_rls ? &*m_rls : nullptr; }

 private:
  explicit OnlineCalibration(OnlineCalibrationOptions o) : m_opt(std::move(o)) {}
  Status start(const Eigen::Vector3d& first_world_um, const Eigen::Vector2d& first_centred_px);

  OnlineCalibrationOptions m_opt;
  std::optional<Rls> m_rls;
  Eigen::Vector3d m_origin = Eigen::Vector3d::Zero();
  bool m_moving = false;
  int m_hold_left = 0;
  long m_updates = 0;
};

}  // namespace umanip::est
