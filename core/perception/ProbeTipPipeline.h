// SPDX-License-Identifier: GPL-3.0-or-later
// The probe-tip pipeline of the top views (thesis 3.1.1-3.1.2): it finds the probe by searching
// the image (vision::ProbeSearch, spread over a few ticks; nothing is known at start), then tracks
// the tip with the top-view detector inside a Kalman ROI whose prediction uses the commanded stage
// velocity through the image-to-stage Jacobian the engine holds, and fuses it with the stage's
// encoders (EncoderFusion: s = c + J p, the offset c gated against outliers, re-acquired after
// too many of them and after a new Jacobian).
// Through a zoom change (ProbeTipPipelineConfig::zoom, the zoom drive's reading, logged every tick
// and interpolated at each frame's exposure) the tracker follows the image: the zoom magnifies the
// image about its centre by the ratio of the zooms (a paracentric zoom whose magnification is
// proportional to its setting, as the calibration keeper assumes), so before each frame the Kalman
// prediction (position and velocity) is scaled about the image centre by the ratio since the last
// frame, the window's half size by the ratio to the zoom at which the probe was found, and the
// commanded motion's Jacobian by the ratio to the zoom at which that Jacobian was installed. The
// ratio's error (zoom_ratio_rel_sd of the change) widens the window through the prediction's
// uncertainty; the detection then corrects the prediction as at any frame. The encoder fusion is
// not scaled: it keeps the engine's Jacobian until a new one is installed (the online
// recalibration's, a few frames after the stop, or the calibration keeper's). Until then, while
// the zoom turns and for zoom_hold_s after it stopped, the detections (still published raw, for
// the online recalibration) are kept from the fusion: it would reject them (the old Jacobian's
// picture of the tip) and after max_rejected re-anchor on them with the old Jacobian, and a servo
// would then steer with a Jacobian off by the zoom ratio (4x: unstable).
// Without a Jacobian (none calibrated yet) the feature is the raw detection. The feature is stamped
// with the frame's mid-exposure time; the servo task compensates the frame's age itself.
// Engine thread only, except requestSearch (any thread).
#pragma once

#include <atomic>
#include <deque>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <utility>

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
  /// The zoom drive's reading now (nullopt: none, or not readable), called once per perceive()
  /// on the engine thread: the camera's magnification is proportional to it (a top camera). Unset:
  /// the image geometry is taken as fixed.
  std::function<std::optional<double>()> zoom;
  /// Relative error of the zoom ratio as the image's scale, as a fraction of the change (|r - 1|).
  double zoom_ratio_rel_sd = 0.05;
  /// After a zoom change, detections reach the fusion again this long after the zoom stopped even
  /// when no Jacobian for the new zoom was installed (s).
  double zoom_hold_s = 1.0;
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
  /// The zoom at t from the drive's readings of the last ticks (nullopt: none, or not followed).
  std::optional<double> zoomAt(Timestamp t) const;
  /// Scales the tracker's prediction, window and motion to the zoom at the frame (see above).
  void followZoom(const cv::Mat& image, std::optional<double> frame_zoom);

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
  std::deque<std::pair<Timestamp, double>> m_zoom_log;  ///< (tick, the zoom drive's reading)
  std::optional<Timestamp> m_zoom_changed_t;            ///< the last tick the zoom reading changed
  std::optional<double> m_search_zoom;                  ///< at the frame the search runs on
  std::optional<double> m_found_zoom;  ///< at the frame the probe was found in (window size)
  double m_found_width_px = 0.0;
  std::optional<double> m_track_zoom;     ///< the zoom the tracker's state is expressed at
  std::optional<double> m_jacobian_zoom;  ///< at the tick the fusion's Jacobian was installed
  double m_motion_scale = 1.0;            ///< the commanded motion's Jacobian scale now
  FeatureState m_last;
  std::string m_last_search_error;
};

}  // namespace umanip
