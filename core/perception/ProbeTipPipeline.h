// SPDX-License-Identifier: GPL-3.0-or-later
// The probe-tip pipeline of the top views (thesis 3.1.1-3.1.2): it finds the probe by searching
// the image (vision::ProbeSearch, spread over a few ticks; nothing is known at start), then tracks
// the tip with the top-view detector inside a Kalman ROI whose prediction uses the commanded stage
// velocity through the image-to-stage Jacobian the engine holds, and fuses it with the stage's
// encoders (EncoderFusion: s = c + J p, the offset c gated against outliers, re-acquired after
// too many of them and after a new Jacobian).
// Without a Jacobian (none calibrated yet) the feature is the raw detection. The feature is stamped
// with the frame's mid-exposure time; the servo task compensates the frame's age itself.
// Engine thread only, except requestSearch (any thread).
#pragma once

#include <atomic>
#include <memory>
#include <optional>
#include <string>

#include <Eigen/Core>

#include "core/perception/EncoderFusion.h"
#include "core/perception/Perception.h"
#include "core/vision/ProbeSearch.h"
#include "core/vision/Tracking.h"

namespace umanip {

struct ProbeTipPipelineConfig {
  std::string camera = "fine";
  std::string stage = "probe";
  std::string feature = "probe_tip";
  TipFusionParams fusion;
  vision::ProbeSearchOptions search;
  /// While the probe is not found, a new search starts on a fresh frame this often.
  double search_retry_s = 1.0;
  /// The tracking window's half size: at least this, and at least roi_widths probe widths (it must
  /// hold a stretch of the probe's edges, so it grows with the magnification).
  int min_roi_half_px = 46;
  double roi_widths = 2.4;
  /// A lost track is searched for on the whole frame at most this often (s).
  double lost_rescan_s = 0.25;
};

class ProbeTipPipeline final : public Perception {
 public:
  explicit ProbeTipPipeline(ProbeTipPipelineConfig config = {});

  void perceive(const PerceptionInput& in, PerceptionOutput& out) override;

  /// Forget the probe and search the image again at the next frame (the probe was moved by hand,
  /// swapped, or found wrongly). Any thread.
  void requestSearch() noexcept { m_search_requested.store(true); }

  /// The detector's parameters once the probe was found (engine thread).
  const std::optional<vision::ProbeTopParams>& params() const noexcept { return m_params; }
  /// Locates the tip in an image (searching roi; empty: the whole image) with the found
  /// parameters: the locator of the virtual-pattern calibration and the Jacobian bootstrap.
  /// InvalidState before the probe was found. Engine thread.
  Expected<Eigen::Vector2d> locate(const cv::Mat& image, const cv::Rect& roi) const;
  int roiHalfPx() const noexcept { return m_roi_half; }
  /// Detections rejected as outliers so far (diagnostics).
  int rejected() const noexcept { return m_fusion.rejectedTotal(); }
  /// Whole-frame searches made for a lost track so far (diagnostics).
  int lostScans() const noexcept { return m_lost_scans; }
  const ProbeTipPipelineConfig& config() const noexcept { return m_config; }

 private:
  void searchStep(const PerceptionInput& in, const FramePtr& frame, PerceptionOutput& out);
  void startTracking(const vision::ProbeFound& found);

  ProbeTipPipelineConfig m_config;
  std::atomic<bool> m_search_requested{false};
  std::optional<vision::ProbeSearch> m_search;
  std::optional<Timestamp> m_next_search;
  std::optional<vision::ProbeTopParams> m_params;
  int m_roi_half = 46;
  std::unique_ptr<vision::FeatureTracker> m_tracker;
  EncoderFusion m_fusion;  ///< holds the Jacobian the fusion uses (the engine's, as of now)
  std::optional<Timestamp> m_last_frame_t;
  std::optional<Timestamp> m_last_lost_scan;
  int m_lost_scans = 0;
  FeatureState m_last;
  std::string m_last_search_error;
};

}  // namespace umanip
