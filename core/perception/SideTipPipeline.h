// SPDX-License-Identifier: GPL-3.0-or-later
// The probe tip in the side camera (thesis 3.1.1, template matching): a ZNCC template of the
// probe's end (vision::matchProbeTemplate) tracked in a window around the Kalman prediction of
// vision::FeatureTracker (the commanded probe-stage velocity through the engine's Jacobian of
// (side camera, probe stage) when it holds one), the full image when the track is lost.
// The template is cut from a frame around the tip, found there without any truth: either by
// vision::findProbeSide (the dark bar entering the view, its end located on the half-level
// contour; automatic unless turned off), or at a point the operator gives (setTemplateAt). The
// cut follows the detect experiment: the box of the tip, template_ahead_px beyond it and
// template_behind_px back along the probe, plus template_pad_px (an operator's point has no
// direction: a square of template_half_px around it).
// A tip the search found only with the slide flattened out (the probe's end in the slide's blurred
// edge) gets its template cut from, and matched in, the flattened image, so that the slide's ramp
// inside the template does not decide the match as the probe moves over it.
// A track lost for research_after_s on a searched template: the probe is searched for again.
// The feature's position is the tracker's filtered tip, its measurement the match.
// Engine thread only, except setTemplateAt and requestSearch (any thread).
#pragma once

#include <atomic>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "core/perception/Perception.h"
#include "core/vision/Probe.h"
#include "core/vision/ProbeSideSearch.h"
#include "core/vision/Tracking.h"

namespace umanip {

struct SideTipPipelineConfig {
  std::string camera = "side";
  std::string stage = "probe";
  std::string feature = "probe_tip_side";
  vision::ProbeSideSearchOptions search;
  /// Find the probe in the image by itself; false: wait for setTemplateAt.
  bool search_automatically = true;
  /// While the probe is not found, the search runs on a fresh frame this often (s).
  double search_retry_s = 1.0;
  double template_ahead_px = 20.0;
  double template_behind_px = 60.0;
  double template_pad_px = 12.0;
  int template_half_px = 40;  ///< the square template of an operator's point
  /// A match scoring below this (TM_CCOEFF_NORMED) is no detection.
  double min_score = 0.8;
  /// Tracking window: the tip searched within this of the prediction (plus 3 sigma of it).
  int search_margin_px = 16;
  /// While the track is lost, the full image is matched at most this often (s).
  double reacquire_s = 0.5;
  /// A track lost this long (s) on a template the search cut: the probe is searched for again
  /// (entering from the same border, at most 1.5 times as wide), and its new template replaces
  /// the old one, which is kept until then (a probe that only left the view is matched by it on
  /// its return). A template cut where the probe's end overlapped the slide's blurred edge or a
  /// sphere's ring no longer matches the probe once it is clear of them. An operator's template
  /// is kept. 0: never.
  double research_after_s = 2.0;
};

/// Checks a side-tip config: InvalidArgument naming the field and value.
Status checkSideTipPipelineConfig(const SideTipPipelineConfig& c);

class SideTipPipeline final : public Perception {
 public:
  static Expected<std::unique_ptr<SideTipPipeline>> create(SideTipPipelineConfig config);
  explicit SideTipPipeline(SideTipPipelineConfig config);

  void perceive(const PerceptionInput& in, PerceptionOutput& out) override;

  /// The operator marks the tip at (u, v) px in the side image: the template is cut there from the
  /// next frame, replacing any (a wrong automatic find, a changed probe). Any thread.
  void setTemplateAt(double u_px, double v_px);
  /// Forget the template and find the probe again (automatic search). Any thread.
  void requestSearch() noexcept { m_search_requested.store(true); }

  /// Locates the tip in an image by the template (searching roi, grown by the template's patch;
  /// empty: the whole image): the locator of a virtual-pattern calibration of the side camera.
  /// InvalidState before a template was cut. Engine thread.
  Expected<Eigen::Vector2d> locate(const cv::Mat& image, const cv::Rect& roi) const;
  /// The template in use (engine thread); nullopt before one was cut.
  const std::optional<vision::ProbeTemplate>& probeTemplate() const noexcept { return m_template; }
  /// Where the template was cut: the tip in that frame (engine thread).
  std::optional<PointPx> templateTip() const noexcept { return m_template_tip; }
  /// The last accepted match (engine thread).
  std::optional<vision::TemplateMatch> lastMatch() const noexcept { return *m_last_match; }
  const SideTipPipelineConfig& config() const noexcept { return m_config; }

 private:
  struct Request {
    double u_px = 0.0;
    double v_px = 0.0;
  };
  /// `flat_kernel_px` > 0: the template is cut from, and matched in, the image flattened over
  /// that kernel (vision::flattenBackground), for a tip the search found against the slide.
  Status cutTemplate(const cv::Mat& image, const cv::Rect& patch, double tip_u, double tip_v,
                     int flat_kernel_px = 0);
  void acquire(const PerceptionInput& in, const FramePtr& frame, PerceptionOutput& out);
  void forget();

  SideTipPipelineConfig m_config;
  std::atomic<bool> m_search_requested{false};
  std::mutex m_request_mutex;
  std::optional<Request> m_request;  ///< guarded by m_request_mutex
  std::optional<vision::ProbeTemplate> m_template;
  std::optional<PointPx> m_template_tip;
  /// Written by the tracker's detector: the last accepted match.
  std::shared_ptr<std::optional<vision::TemplateMatch>> m_last_match =
      std::make_shared<std::optional<vision::TemplateMatch>>();
  std::unique_ptr<vision::FeatureTracker> m_tracker;
  std::optional<Timestamp> m_next_search;
  std::optional<Timestamp> m_next_reacquire;
  std::optional<Timestamp> m_lost_since;  ///< the track lost since (the search's template)
  bool m_template_searched = false;       ///< the template was cut where the search found the tip
  bool m_searching_again = false;  ///< lost too long: the search runs beside the kept template
  vision::ImageBorder m_found_border = vision::ImageBorder::Any;  ///< where the probe entered
  double m_found_width_px = 0.0;                                  ///< its width when found
  int m_flat_kernel_px = 0;  ///< > 0: the template lives in the flattened image (see cutTemplate)
  std::optional<Timestamp> m_last_frame_t;
  std::string m_last_error;
  FeatureState m_last;
};

}  // namespace umanip
