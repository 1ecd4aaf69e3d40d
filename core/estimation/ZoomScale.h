// SPDX-License-Identifier: GPL-3.0-or-later
// Online recalibration through a zoom change (thesis 4.3, 5.2.2), the form the engine runs in the
// background on a tracked tool and its stage's encoders.
//
// Why not the full projection (OnlineCalibration.h): in the engine the tool moves only when a task
// moves it, mostly along one line (a servo step) or not at all, so the eight entries of P are not
// excited and the full RLS drifts in the directions the data leave free. But a zoom changes one
// thing: the magnification. Under the project's camera model (and the thesis's (4.39), the image
// centre known) P = (M / pixel_um) [R[0:2, :] | T] with R and T fixed by the mounting, so the image
// point of a stage position p at magnification M is, relative to the image centre o,
//   u - o = k (J0 p + b0 - o),   k = M / M0,
// where u = J0 p + b0 is the image model at the reference magnification M0 (the Jacobian the engine
// holds and the tool's image offset b0). One parameter k, observed by every frame in which the tool
// is away from the image centre (|J0 p + b0 - o| is the lever) even when nothing moves, and along
// any direction of motion. It is estimated by the RLS of Rls.h (n = 1 parameter, m = 2 outputs,
// regressor phi = J0 p + b0 - o, y = u - o) with the prior k = the last estimate (weight delta).
//
// Life cycle:
//   Anchoring  a new reference Jacobian J0 (a calibration, a bootstrap): b0 is the mean of
//              u - J0 p over anchor_frames frames with the optics still; k = 1. A zoom motion
//              that starts earlier ends it on the frames seen so far (their fewer frames count in
//              sd(k)); one that starts before any frame leaves it anchoring after the stop, on a
//              reference that no longer holds (not detected: the next Jacobian installed fixes it).
//   Tracking   k by the RLS: lambda while the optics are still, lambda_moving while the zoom turns
//              and for hold_updates updates after it stopped (frames exposed while it turned are
//              still arriving); the state is Converging from the first zoom motion until the
//              convergence rule holds, then Converged.
// Convergence rule (after a zoom motion): the zoom is still; at least min_frames updates were made
// on frames exposed after it stopped; the a-priori prediction error |u - u_hat| (4.26) of each of
// the last min_frames of them is at most error_max_px times max(1, k) (the reference model's own
// error, that of J0 and b0 measured at M0, is magnified by k with the image); and the standard
// deviation of k (kSd(): the RLS's detector_sd_px / sqrt(R + delta) and the anchored offset's) is
// at most rel_sd_max * k. Then rebase() makes k J0 and o + k (b0 - o) the new reference (k = 1):
// the caller installs k J0 as the Jacobian.
//
// Refinement (refine = true): k J0 carries J0's own error (a bootstrap's 0.1-0.2 %: the lead
// screw's periodic error over its small steps, the detector's noise), which the tool's travel
// after the stop shows as a prediction error growing with the way it went (0.48 px after 300 px
// at 1x). So once converged the full affine model at this magnification, u = J (p - p_r) + c
// (2 (n + 1) parameters, p_r the position at the convergence frame), is estimated by a second
// RLS on the same frames with the prior J = k J0 (weight detector_sd_px^2 / (jacobian_rel_sd
// sigma_max(J0))^2 per entry: J0 known to jacobian_rel_sd) and c = the scale model's prediction
// at p_r (weight ~0: the first frame sets it), forgetting at refine_lambda. The motion the tasks
// make excites J along it; the directions they leave alone keep k J0. Its a-priori error is then
// the one reported (prediction_error_px), and rebaseRefined() installs its J (and makes it the
// reference) when the refined-install rule holds: the tool travelled at least refine_travel_px
// in the image since the last install, then stood still (under refine_still_px between frames)
// for min_frames frames, each predicted within error_max_px, and some entry of J moved from the
// installed one by more than refine_sd_factor of its standard deviation (detector_sd_px^2 (R +
// D)^-1 of the refinement). A zoom motion ends the refinement (k is estimated against the
// refined J from there).
//
// Outliers: with the optics still and the estimate converged, a frame whose a-priori error is
// above outlier_px is not used (after max_rejected in a row the offset is anchored again).
// Assumptions (stated, not checked): the zoom is paracentric (it scales about the image centre o)
// and changes neither the rotation nor the tool's place; lens distortion is neglected. A zoom
// whose centre is off by d px biases k by about (k - 1) d / lever.
// Thread: one thread; not synchronised.
#pragma once

#include <deque>
#include <optional>

#include <Eigen/Core>

#include "core/estimation/Rls.h"
#include "devices/api/Status.h"

namespace umanip::est {

struct ZoomScaleOptions {
  double detector_sd_px = 0.1;  ///< the tool detector's noise per coordinate (px), > 0
  double lambda = 0.98;         ///< forgetting while the optics are still, (0, 1]
  double lambda_moving = 0.1;   ///< while the zoom turns, (0, 1]
  int hold_updates = 2;         ///< updates at lambda_moving after the zoom stopped, >= 0
  double delta = 1e-3;          ///< prior weight on k (px^2 of lever), >= 0
  int anchor_frames = 20;       ///< frames averaged for b0, >= 1
  int min_frames = 2;           ///< frames after the stop in the convergence rule, >= 1
  double error_max_px = 0.4;    ///< a-priori prediction error bound of the rule (x max(1, k)), > 0
  double rel_sd_max = 2e-3;     ///< sd(k) / k bound of the rule, > 0
  /// With the optics still and the estimate converged, a frame predicted worse than this (px) is
  /// an outlier (a sphere against the tool corrupts its detection) and not used; after
  /// max_rejected of them in a row the offset is anchored again (the tool moved on its own).
  double outlier_px = 1.5;
  int max_rejected = 30;
  /// The full affine model refined after convergence (see the life cycle above).
  bool refine = true;
  double jacobian_rel_sd = 3e-3;   ///< J0's relative uncertainty (its prior's weight), > 0
  double refine_lambda = 0.995;    ///< forgetting of the refinement, (0, 1]
  double refine_travel_px = 50.0;  ///< image travel since the last install before another, > 0
  double refine_still_px = 0.5;    ///< still: moved less than this between frames (px), > 0
  double refine_sd_factor = 3.0;   ///< an install needs a change of this many sd, > 0
};

enum class ZoomScaleState : int { Anchoring = 0, Converging = 1, Converged = 2 };

struct ZoomScaleStep {
  bool used = false;                 ///< this frame updated the estimate
  double prediction_error_px = 0.0;  ///< a priori |u - u_hat| (4.26); 0 when not used
  double lambda = 1.0;               ///< the forgetting factor this update used
  bool converged_now = false;        ///< the convergence rule became true at this frame
  bool rejected = false;             ///< an outlier (outlier_px), not used
  /// The refined-install rule became true at this frame: call rebaseRefined() and install it.
  bool refined_now = false;
};

class ZoomScaleEstimator {
 public:
  /// Refuses an option outside its range, naming it.
  static Expected<ZoomScaleEstimator> create(const ZoomScaleOptions& options);

  /// A new reference: the Jacobian J0 (2 x n, px per um) and the image centre o (px). Starts
  /// Anchoring (k = 1). Refuses a non-finite or mis-shaped J0.
  Status setReference(const Eigen::MatrixXd& j0, const Eigen::Vector2d& centre_px);
  /// The zoom motor turning (true) or stopped (false); a motion starts Converging.
  void setZoomMoving(bool moving);
  /// One frame: the stage encoders at its exposure (n entries) and the tool's detection (px);
  /// after_stop: the frame was exposed after the zoom stopped (or no zoom motion happened).
  /// Refuses a wrong size or a non-finite value (the state is then unchanged).
  Expected<ZoomScaleStep> update(const Eigen::VectorXd& p_um, const Eigen::Vector2d& u_px,
                                 bool after_stop = true);
  /// After convergence: k J0 and o + k (b0 - o) become the reference, k = 1 (state stays
  /// Converged). Returns the new J0.
  Eigen::MatrixXd rebase();
  /// After refined_now: the refined J becomes the reference J0 (and its offset b0), k = 1 and the
  /// refinement goes on from it. Returns the new J0.
  Eigen::MatrixXd rebaseRefined();
  /// The refinement is running (converged, zoom still).
  bool refining() const noexcept { return m_full.has_value(); }
  /// The Jacobian in use now: the refined J while refining, else k J0.
  Eigen::MatrixXd currentJacobian() const;

  ZoomScaleState state() const noexcept { return m_state; }
  bool hasReference() const noexcept { return m_j0.size() > 0; }
  double k() const noexcept;
  /// sd(k): the RLS's (detector_sd_px / sqrt(R + delta)) and the anchored offset's (b0 is the mean
  /// of anchor_frames detections: its error, a fixed bias of the regressor, moves k by about k
  /// sd(b0) / lever, the lever of the last frame) in quadrature; +inf before any tracking update.
  double kSd() const noexcept;
  /// k J0: the Jacobian at the magnification now.
  Eigen::MatrixXd jacobian() const { return k() * m_j0; }
  const Eigen::MatrixXd& referenceJacobian() const noexcept { return m_j0; }
  /// The model's prediction of a stage position's image (absolute px); needs a reference offset.
  std::optional<Eigen::Vector2d> predictPx(const Eigen::VectorXd& p_um) const;
  /// Updates made on frames after the last stop (the rule's count).
  int framesAfterStop() const noexcept { return m_after_stop; }
  bool zoomMoving() const noexcept { return m_moving; }
  const ZoomScaleOptions& options() const noexcept { return m_opt; }

 private:
  explicit ZoomScaleEstimator(ZoomScaleOptions o) : m_opt(o) {}
  void restartRls(double k0);
  void finishAnchor();
  void startRefine(const Eigen::VectorXd& p);
  void restartKeepingInformation();
  Eigen::MatrixXd fullJacobian() const;
  Eigen::MatrixXd fullRegressor(const Eigen::VectorXd& p) const;
  /// One refinement update on a frame the scale model used; fills st (error, refined_now).
  void refineUpdate(const Eigen::VectorXd& p, const Eigen::Vector2d& u, ZoomScaleStep& st);

  ZoomScaleOptions m_opt;
  Eigen::MatrixXd m_j0;
  Eigen::Vector2d m_o = Eigen::Vector2d::Zero();
  Eigen::Vector2d m_b0_sum = Eigen::Vector2d::Zero();
  int m_b0_n = 0;
  std::optional<Eigen::Vector2d> m_b0;
  double m_b0_var = 0.0;  ///< variance of each coordinate of b0 (px^2)
  double m_lever2 = 0.0;  ///< |J0 p + b0 - o|^2 of the last update
  std::optional<Rls> m_rls;
  ZoomScaleState m_state = ZoomScaleState::Anchoring;
  bool m_moving = false;
  bool m_episode = false;  ///< a zoom motion happened since the last convergence
  int m_hold_left = 0;
  int m_after_stop = 0;
  int m_rejected_in_row = 0;
  std::deque<double> m_recent_errors;  ///< a-priori errors of the frames after the stop
  // The refinement.
  std::optional<Rls> m_full;
  bool m_refine_armed = false;              ///< converged after a zoom: refine from the next frame
  Eigen::VectorXd m_pr;                     ///< its reference position p_r
  Eigen::MatrixXd m_j_installed;            ///< the J installed last (k J0 or a refined one)
  std::optional<Eigen::Vector2d> m_last_u;  ///< the last frame's detection
  double m_travel_px = 0.0;                 ///< image travel since the last install
  int m_still = 0;                          ///< frames in a row still and predicted well
};

}  // namespace umanip::est
