// SPDX-License-Identifier: GPL-3.0-or-later
// Calibration from a static lithographic glass (thesis 4.2.1) as an engine task: the operator has
// put a glass of dark discs or squares of a known pitch under the camera and focused on it; the
// task waits for frames_per_point fresh frames, detects the grid in each (PatternFeatures.h),
// averages the feature positions, holds every heldout_every-th feature out of the fit, solves the
// weak-perspective model with the outlier rule (WeakPerspective.h) and reports the held-out error.
// The model maps the glass's own frame (origin at the feature nearest the image centre): it is
// stored for stage "glass" and gives no stage Jacobian. No stage moves. Engine thread only.
#pragma once

#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "core/calibration/PatternFeatures.h"
#include "core/calibration/WeakPerspective.h"
#include "core/engine/Task.h"

namespace umanip {

struct GlassPatternConfig {
  std::string camera = "fine";
  std::string kind = "circles";  ///< "circles" | "squares"
  double pitch_um = 0.0;         ///< required: the glass's feature pitch
  double feature_um = 0.0;       ///< required: disc diameter or square side, < pitch_um
  double pixel_um = 0.0;         ///< the camera's sensor cell, required
  int frames = 3;                ///< frames whose detections are averaged (>= 1)
  int heldout_every = 5;         ///< every n-th feature held out of the fit (0: none; else >= 3)
  calib::OutlierRule outliers;
  bool estimate_distortion = true;
  double timeout_s = 10.0;
  /// As VirtualPatternConfig::accept (the Jacobian is empty: the glass is no stage).
  std::function<Expected<std::string>(const calib::CalibrationResult&, std::optional<double> zoom,
                                      const nlohmann::json& result)>
      accept;
};

Status checkGlassPatternConfig(const GlassPatternConfig& c);

class GlassPatternTask final : public Task {
 public:
  explicit GlassPatternTask(GlassPatternConfig config) : m_config(std::move(config)) {}
  std::string name() const override { return "glass-pattern"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) override;
  TaskStep step(const TaskContext& ctx) override;
  std::vector<std::string> stages() const override { return {}; }
  /// The virtual pattern's result shape (VirtualPatternTask::result) with "stage": "glass",
  /// "method": "glass-circles" | "glass-squares", "jacobian_px_per_um": null, "pitch_um",
  /// "feature_um", "lattice_rms_px".
  nlohmann::json result() const override { return m_result; }
  const std::optional<calib::CalibrationResult>& calibration() const { return m_calibration; }

 private:
  TaskStep fail(TaskStep s, const std::string& why);
  TaskStep finish(TaskStep s, double t_s);

  GlassPatternConfig m_config;
  Timestamp m_start{0};
  std::optional<std::uint64_t> m_first_sequence;
  std::optional<std::uint64_t> m_last_sequence;
  std::optional<double> m_zoom;
  cv::Size m_image_size;
  /// Per lattice feature (i, j, corner x, y): the sum of its image positions and how many.
  struct Acc {
    calib::PatternFeature f;
    Eigen::Vector2d sum = Eigen::Vector2d::Zero();
    int n = 0;
  };
  std::vector<Acc> m_acc;
  int m_frames_done = 0;
  double m_lattice_rms_px = 0.0;
  std::optional<calib::CalibrationResult> m_calibration;
  nlohmann::json m_result = nlohmann::json::object();
};

}  // namespace umanip
