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
// Without a Jacobian or encoders there is no fusion: the estimate is the raw detection.
// A value type; one thread (the engine thread).
#pragma once

#include <optional>
#include <string>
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
  };
  /// One frame: the encoders at its exposure (nullopt: unknown) and the raw detection in it
  /// (nullopt: none).
  Estimate update(const std::optional<std::vector<double>>& stage_um,
                  const std::optional<Eigen::Vector2d>& detection_px);

  /// Forget the offset (the tool was found again); the Jacobian stays.
  void reset();
  const std::optional<Eigen::Vector2d>& offsetPx() const noexcept { return m_offset; }
  /// Detections rejected as outliers so far (diagnostics).
  int rejectedTotal() const noexcept { return m_rejected_total; }

 private:
  TipFusionParams m_params;
  std::optional<ImageJacobian> m_j;
  std::optional<Eigen::Vector2d> m_offset;
  int m_rejected_in_row = 0;
  int m_rejected_total = 0;
};

}  // namespace umanip
