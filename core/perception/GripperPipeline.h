// SPDX-License-Identifier: GPL-3.0-or-later
// The gripper-opening centre in a top camera (the feature servoed in thesis 5.1.1), the way
// ProbeTipPipeline does the probe tip: found by searching the image (vision::GripperSearch, its
// direction from the image, spread over ticks), tracked by the opening detector (vision/Gripper.h)
// inside a vision::FeatureTracker ROI that follows the commanded gripper-stage velocity through
// the engine's Jacobian, and fused with the gripper stage's encoders (EncoderFusion: s = c + J p,
// outliers gated, c re-acquired after too many and after a new Jacobian).
// The detector scans the whole ROI, so its cost grows with the ROI's area: the window is sized
// from the opening measured at each detection (roi_openings of it around the centre, at least
// min_roi_half_px), and while the gripper is lost the full frame is searched at most every
// reacquire_s, not every frame.
// Engine thread only, except requestSearch (any thread).
#pragma once

#include <atomic>
#include <memory>
#include <optional>
#include <string>

#include "core/perception/EncoderFusion.h"
#include "core/perception/Perception.h"
#include "core/vision/GripperSearch.h"
#include "core/vision/Tracking.h"

namespace umanip {

struct GripperPipelineConfig {
  std::string camera = "fine";
  std::string stage = "gripper";
  std::string feature = "gripper_centre";
  TipFusionParams fusion;
  vision::GripperSearchOptions search;
  /// While the gripper is not found, a new search starts on a fresh frame this often (s).
  double search_retry_s = 2.0;
  /// While the track is lost, the full frame is searched (known direction) at most this often (s).
  double reacquire_s = 0.5;
  /// The window's half size: roi_openings times the opening measured last, at least
  /// min_roi_half_px (it must hold both jaws' inner edges and the background beyond the tips).
  int min_roi_half_px = 40;
  double roi_openings = 0.75;
};

/// Checks a gripper-pipeline config: InvalidArgument naming the field and value.
Status checkGripperPipelineConfig(const GripperPipelineConfig& c);

class GripperPipeline final : public Perception {
 public:
  static Expected<std::unique_ptr<GripperPipeline>> create(GripperPipelineConfig config);
  explicit GripperPipeline(GripperPipelineConfig config);

  void perceive(const PerceptionInput& in, PerceptionOutput& out) override;

  /// Forget the gripper and search the image again (it was swapped or found wrongly). Any thread.
  void requestSearch() noexcept { m_search_requested.store(true); }
  /// Locates the opening's centre in an image (searching roi; empty: the whole image) with the
  /// found parameters: the locator of a virtual-pattern calibration with the gripper. InvalidState
  /// before the gripper was found. Engine thread.
  Expected<Eigen::Vector2d> locate(const cv::Mat& image, const cv::Rect& roi) const;
  /// The detector's parameters once the gripper was found (engine thread).
  const std::optional<vision::GripperTopParams>& params() const noexcept { return m_params; }
  int roiHalfPx() const noexcept { return m_roi_half; }
  int rejected() const noexcept { return m_fusion.rejectedTotal(); }
  const GripperPipelineConfig& config() const noexcept { return m_config; }

 private:
  void searchStep(const PerceptionInput& in, const FramePtr& frame, PerceptionOutput& out);
  void startTracking(const vision::GripperFound& found);
  void setRoiFromOpening(double opening_px);

  GripperPipelineConfig m_config;
  std::atomic<bool> m_search_requested{false};
  std::optional<vision::GripperSearch> m_search;
  std::optional<Timestamp> m_next_search;
  std::optional<vision::GripperTopParams> m_params;
  int m_roi_half = 40;
  /// The opening the detector measured last (written by the tracker's detector).
  std::shared_ptr<double> m_opening_px = std::make_shared<double>(0.0);
  std::unique_ptr<vision::FeatureTracker> m_tracker;
  std::optional<Timestamp> m_next_reacquire;
  EncoderFusion m_fusion;
  std::optional<Timestamp> m_last_frame_t;
  FeatureState m_last;
  std::string m_last_search_error;
};

}  // namespace umanip
