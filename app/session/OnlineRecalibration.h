// SPDX-License-Identifier: GPL-3.0-or-later
// Online recalibration inside the engine (thesis 4.3): an engine estimator (core/engine/
// Estimator.h) that keeps the image Jacobian of one camera and tool stage (the probe in the fine
// view: the one servo tasks use) right through a zoom change, with no recalibration.
//
// Every tick with a new frame it takes the tool feature's raw detection (FeatureState::measured,
// what the image alone says) and the stage's encoders at that frame's exposure (the engine's
// stage history) carried to the slide through the perception's play model (FeatureState::
// slide_offset_um: after an axis reverses, the tool lags its encoder by the play, 2 um on an
// M-111, a bias k cannot absorb off the lever), and feeds them to core/estimation/ZoomScale.h's RLS
// of the magnification ratio k against the reference Jacobian J0 (the one the engine held when the
// zoom started to turn). It reads the zoom drive's motion from the optics (devices/api ZoomFocus
// through the engine): while the motor turns it forgets fast; a frame counts toward convergence
// only when it was exposed after the tick that saw the motor stopped. As soon as the convergence
// rule holds (ZoomScale.h) it installs k J0 for (camera, stage), through the same path as
// TaskStep::jacobians (the engine checks it; the perception's encoder fusion re-anchors, a running
// servo picks it up at its next step), with an event "online_calibration_converged" naming M, its
// standard deviation and the frames it took.
//
// A Jacobian installed by someone else becomes the new reference (anchored over a few still
// frames), except one that is a scalar multiple of the reference: that is the calibration keeper's
// zoom-ratio scaling of it, an approximation the online estimate then replaces.
// Telemetry ("online.<key>" in the snapshot and samples.csv): M and M_sd (the magnification from
// the Jacobian's x-y block and the camera's pixel size, and its standard deviation from the RLS),
// k, state (0 anchoring, 1 converging, 2 converged), prediction_error_px (a priori, 4.26), lambda,
// frames_after_stop. Engine thread only.
#pragma once

#include <optional>
#include <string>

#include "core/engine/Estimator.h"
#include "core/estimation/ZoomScale.h"

namespace umanip {

struct OnlineRecalibrationConfig {
  std::string camera = "fine";
  std::string stage = "probe";
  std::string feature = "probe_tip";
  double pixel_um = 0.0;  ///< the camera's cell size (> 0; for M only)
  int width_px = 0, height_px = 0;
  est::ZoomScaleOptions scale;
};

class OnlineRecalibration final : public Estimator {
 public:
  static Expected<std::shared_ptr<OnlineRecalibration>> create(OnlineRecalibrationConfig config);

  std::string name() const override { return "online"; }
  EstimatorStep update(const TaskContext& ctx) override;

  const est::ZoomScaleEstimator& estimator() const noexcept { return m_est; }

 private:
  OnlineRecalibration(OnlineRecalibrationConfig c, est::ZoomScaleEstimator e)
      : m_config(std::move(c)), m_est(std::move(e)) {}
  double magnification(const ImageJacobian& j) const;

  OnlineRecalibrationConfig m_config;
  est::ZoomScaleEstimator m_est;
  std::optional<ImageJacobian> m_installed;  ///< the engine's Jacobian as this estimator last saw
  std::optional<double> m_stop_t_s;          ///< the tick that saw the zoom stopped
  bool m_was_moving = false;
  double m_last_frame_t_s = -1.0;
  int m_frames_since_stop = 0;  ///< frames (any) after the stop, for the event
  double m_last_error_px = 0.0;
  double m_last_lambda = 1.0;
};

}  // namespace umanip
