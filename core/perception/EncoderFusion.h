// SPDX-License-Identifier: GPL-3.0-or-later
// Fusion of an end-effector's image feature (the probe tip, the gripper-opening centre) with the
// encoders of the stage it is rigid on, shared by the pipelines that track one:
//   its image position is s = c + J p (p: the encoders at the frame's exposure, J: the image-to-
//   stage Jacobian the engine holds) with one unknown offset c. c is set from the first detection
//   and then follows the detections that agree with it within gate_px through a low-pass
//   (averaging the detector's noise and its position-dependent bias); a detection further off is an
//   outlier (a sphere or dust against the tool corrupts the edge fit) and is not used. After
//   max_rejected outliers in a row c is re-acquired from the detections. A new Jacobian (a
//   bootstrap, a calibration, a zoom change) re-acquires c too.
// Backlash (issue 11): an M-111's encoder sits on the motor, so after an axis reverses the tool
//   lags the encoder by the play b of that axis (2 um on the datasheet: 2 px at 4x, beyond the
//   gate). So p is taken through a play model, slide = clamp(slide, p - b/2, p + b/2) per axis (an
//   axis reverses when its encoder goes back by more than reversal_um), s = c + J slide, and c and
//   b are one Kalman state: c a random walk (its steady gain is offset_gain, as the low-pass was),
//   b constant with a prior of [0, backlash_max_um]. While an axis keeps its direction the image
//   cannot tell c from b; at a reversal the prediction's uncertainty along that axis's image
//   direction grows by J b, so the gate (Mahalanobis, gate_px plus the state's uncertainty) lets
//   the lost motion in and the update puts it into b, which the next reversals then predict.
//   Before the first Jacobian (a servo's bootstrap moves each axis back and forth then) the play
//   cannot be learnt, so the frames seen without one (encoders and detection, the last
//   replay_frames) are kept, and replayed through the fusion when the first Jacobian arrives: the
//   bootstrap's own reversals teach b before any task commands the stage with it.
// Without a Jacobian or encoders there is no fusion: the estimate is the raw detection.
// A value type; one thread (the engine thread).
#pragma once

#include <deque>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "core/control/InteractionMatrix.h"
#include "core/perception/Perception.h"
#include "core/perception/PipelineSupport.h"

namespace umanip {

struct TipFusionParams {
  double gate_px = 1.5;
  double offset_gain = 0.1;
  int max_rejected = 60;
  bool learn_backlash = true;     ///< the play model above; false: s = c + J p
  double backlash_max_um = 10.0;  ///< the prior's range of b (estimates are kept in [0, max])
  double reversal_um = 0.05;      ///< an encoder this far back from its extreme has reversed
  double detector_sd_px = 0.1;    ///< the detections' noise (sets how the gate widens)
  /// Frames kept while there is no Jacobian, replayed when the first one arrives (0: none).
  int replay_frames = 300;
};

/// Checks the fusion parameters: InvalidArgument naming the field and value.
Status checkFusionParams(const TipFusionParams& p, const std::string& who);

class EncoderFusion {
 public:
  explicit EncoderFusion(TipFusionParams params = {}) : m_params(params) {}

  /// The Jacobian the engine holds now (nullptr: none). A different one than before forgets the
  /// offset (the next detection re-anchors it); true when it changed.
  bool setJacobian(const ImageJacobian* j);
  const std::optional<ImageJacobian>& jacobian() const noexcept { return m_j; }

  struct Estimate {
    bool valid = false;
    Eigen::Vector2d position_px = Eigen::Vector2d::Zero();
    bool fused = false;     ///< c + J p (else: the raw detection)
    bool rejected = false;  ///< this frame's detection was an outlier
    /// The play model at this frame, per stage axis (empty without encoders or learn_backlash):
    /// the play learnt (um) and where the slide sits in it, slide - encoder (um, in
    /// [-play/2, +play/2]: -play/2 pressed while moving up). A task that commands the stage uses
    /// them to take the play up at a reversal (ServoTask) and to predict the tool.
    std::vector<double> play_um;
    std::vector<double> slide_offset_um;
  };
  /// One frame: the encoders at its exposure (nullopt: unknown) and the raw detection in it
  /// (nullopt: none).
  Estimate update(const std::optional<std::vector<double>>& stage_um,
                  const std::optional<Eigen::Vector2d>& detection_px);

  /// Forget the offset (the tool was found again); the Jacobian stays.
  void reset();
  const std::optional<Eigen::Vector2d>& offsetPx() const noexcept { return m_offset; }
  /// The play learnt per stage axis (um; 0 until an axis has reversed in view).
  const Eigen::VectorXd& backlashUm() const noexcept { return m_b; }
  /// Detections rejected as outliers so far (diagnostics).
  int rejectedTotal() const noexcept { return m_rejected_total; }

 private:
  TipFusionParams m_params;
  std::optional<ImageJacobian> m_j;
  /// The play model's step for one encoder reading: directions, extremes, slides; returns the
  /// sensitivities g (d slide / d b per axis: -1/2 pressed while moving up, +1/2 moving down, 0
  /// inside the play or before the first move).
  Eigen::VectorXd trackPlay(const std::vector<double>& stage_um);
  void anchor(const Eigen::Vector2d& det, const Eigen::VectorXd& slide, const Eigen::VectorXd& g);

  /// Replays the frames kept without a Jacobian through the fusion with the one just set.
  void replay();

  /// The frames seen without a Jacobian (encoders at exposure, detection), oldest first.
  std::deque<std::pair<std::vector<double>, Eigen::Vector2d>> m_history;
  std::optional<Eigen::Vector2d> m_offset;
  int m_rejected_in_row = 0;
  int m_rejected_total = 0;
  // The play model and the Kalman state [c, b] (c: 2, b: one per stage axis).
  Eigen::VectorXd m_slide, m_extreme, m_b;
  Eigen::VectorXi m_dir;
  Eigen::MatrixXd m_P;  ///< covariance of [c, b]
};

}  // namespace umanip
