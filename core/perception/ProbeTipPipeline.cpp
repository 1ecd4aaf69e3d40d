// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/perception/ProbeTipPipeline.h"

#include <algorithm>
#include <cmath>

namespace umanip {

ProbeTipPipeline::ProbeTipPipeline(ProbeTipPipelineConfig config)
    : m_config(std::move(config)), m_fusion(m_config.fusion) {
  m_last.name = m_config.feature;
  m_last.camera = m_config.camera;
  m_roi_half = m_config.min_roi_half_px;
}

Expected<Eigen::Vector2d> ProbeTipPipeline::locate(const cv::Mat& image,
                                                   const cv::Rect& roi) const {
  if (!m_params) {
    return makeError(ErrorCode::InvalidState,
                     "probe tip: the probe has not been found in camera '" + m_config.camera + "'");
  }
  auto tip = vision::detectProbeTipTop(image, *m_params, roi);
  if (!tip) {
    return tip.error();
  }
  return Eigen::Vector2d(tip->u_px, tip->v_px);
}

std::optional<double> ProbeTipPipeline::zoomAt(Timestamp t) const {
  if (m_zoom_log.empty()) {
    return std::nullopt;
  }
  if (t <= m_zoom_log.front().first) {
    return m_zoom_log.front().second;
  }
  for (std::size_t i = 1; i < m_zoom_log.size(); ++i) {
    const auto& [t1, z1] = m_zoom_log[i];
    if (t <= t1) {
      const auto& [t0, z0] = m_zoom_log[i - 1];
      const double span = toSeconds(t1 - t0);
      const double a = span > 0.0 ? toSeconds(t - t0) / span : 1.0;
      return z0 + a * (z1 - z0);
    }
  }
  return m_zoom_log.back().second;
}

void ProbeTipPipeline::followZoom(const cv::Mat& image, std::optional<double> frame_zoom) {
  if (!frame_zoom || !(*frame_zoom > 0.0) || !m_tracker) {
    return;
  }
  if (!m_track_zoom) {
    m_track_zoom = frame_zoom;
  }
  const double ratio = *frame_zoom / *m_track_zoom;
  if (ratio != 1.0) {
    const Eigen::Vector2d centre(0.5 * (image.cols - 1), 0.5 * (image.rows - 1));
    m_tracker->rescale(centre, ratio, m_config.zoom_ratio_rel_sd * std::abs(ratio - 1.0));
    m_track_zoom = frame_zoom;
  }
  if (m_found_zoom) {
    const int half = std::max(m_config.min_roi_half_px,
                              static_cast<int>(std::lround(m_config.roi_widths * m_found_width_px *
                                                           *frame_zoom / *m_found_zoom)));
    if (half != m_roi_half) {
      m_roi_half = half;
      m_tracker->setRoiHalf(half);
    }
  }
  const auto& j = m_fusion.jacobian();
  const double scale = j && m_jacobian_zoom ? *frame_zoom / *m_jacobian_zoom : 1.0;
  if (j && scale != m_motion_scale) {
    m_motion_scale = scale;
    const ImageJacobian js = scale * *j;
    m_tracker->setMotion(perception_detail::motionFor(&js));
  }
}

void ProbeTipPipeline::startTracking(const vision::ProbeFound& found) {
  m_params = found.params;
  m_found_zoom = m_search_zoom;
  m_track_zoom = m_search_zoom;
  m_found_width_px = found.tip.width_px;
  m_roi_half = std::max(m_config.min_roi_half_px,
                        static_cast<int>(std::lround(m_config.roi_widths * found.tip.width_px)));
  vision::TrackerConfig tc;
  const auto& j = m_fusion.jacobian();
  tc.motion = perception_detail::motionFor(j ? &*j : nullptr);
  m_motion_scale = 1.0;
  const vision::ProbeTopParams params = *m_params;
  m_tracker = std::make_unique<vision::FeatureTracker>(
      m_config.feature,
      [params](const cv::Mat& img, const cv::Rect& roi) -> Expected<Eigen::Vector2d> {
        auto tip = vision::detectProbeTipTop(img, params, roi);
        if (!tip) {
          return tip.error();
        }
        return Eigen::Vector2d(tip->u_px, tip->v_px);
      },
      tc, m_roi_half);
  m_fusion.reset();
}

void ProbeTipPipeline::searchStep(const PerceptionInput& in, const FramePtr& frame,
                                  PerceptionOutput& out) {
  if (!m_search) {
    if (m_next_search && in.now < *m_next_search) {
      return;
    }
    auto s = vision::ProbeSearch::create(frame->image, m_config.search);
    if (!s) {
      m_next_search = in.now + fromSeconds(m_config.search_retry_s);
      if (s.error().message() != m_last_search_error) {
        m_last_search_error = s.error().message();
        out.events.emplace_back("probe_tip_not_found",
                                m_config.camera + ": " + m_last_search_error);
      }
      return;
    }
    m_search = std::move(*s);
    m_search_zoom = zoomAt(frame->timestamp);
  }
  if (!m_search->step()) {
    return;
  }
  const auto& result = m_search->result();
  if (result) {
    startTracking(*result);
    m_last_search_error.clear();
    out.events.emplace_back(
        "probe_tip_found",
        m_config.camera + ": probe tip at (" + std::to_string(std::lround(result->tip.u_px)) +
            ", " + std::to_string(std::lround(result->tip.v_px)) + ") px, pointing " +
            std::to_string(std::lround(result->params.axis_angle_rad * 180.0 / M_PI)) + " deg");
  } else {
    m_next_search = in.now + fromSeconds(m_config.search_retry_s);
    if (result.error().message() != m_last_search_error) {
      m_last_search_error = result.error().message();
      out.events.emplace_back("probe_tip_not_found",
                              m_config.camera + ": " + m_last_search_error +
                                  " (bring the probe into the view; searching again)");
    }
  }
  m_search.reset();
}

void ProbeTipPipeline::perceive(const PerceptionInput& in, PerceptionOutput& out) {
  const std::optional<double> zoom_now = m_config.zoom ? m_config.zoom() : std::nullopt;
  if (zoom_now && std::isfinite(*zoom_now) && *zoom_now > 0.0) {
    if (!m_zoom_log.empty() && m_zoom_log.back().second != *zoom_now) {
      m_zoom_changed_t = in.now;
    }
    m_zoom_log.emplace_back(in.now, *zoom_now);
    while (m_zoom_log.size() > 64) {
      m_zoom_log.pop_front();
    }
  }
  if (m_search_requested.exchange(false)) {
    m_params.reset();
    m_tracker.reset();
    m_search.reset();
    m_next_search.reset();
    m_fusion.reset();
    m_last = FeatureState{};
    m_last.name = m_config.feature;
    m_last.camera = m_config.camera;
  }
  // The Jacobian the engine holds now; a new one re-anchors the fusion.
  if (m_fusion.setJacobian(perception_detail::jacobianFor(in, m_config.camera, m_config.stage))) {
    m_jacobian_zoom =
        m_zoom_log.empty() ? std::nullopt : std::optional<double>(m_zoom_log.back().second);
    m_motion_scale = 1.0;
    if (m_tracker) {
      const auto& j = m_fusion.jacobian();
      m_tracker->setMotion(perception_detail::motionFor(j ? &*j : nullptr));
    }
  }
  const FramePtr frame = perception_detail::newFrame(in, m_config.camera);
  if (frame) {
    if (!m_tracker) {
      searchStep(in, frame, out);
    }
    if (m_tracker) {
      const Timestamp tf = frame->timestamp;
      followZoom(frame->image, zoomAt(tf));  // (zoomAt: the frame's exposure)
      const Eigen::Vector3d v =
          perception_detail::frameToFrameVelocity(in, m_config.stage, m_last_frame_t, tf);
      const double dt = m_last_frame_t ? std::max(0.0, toSeconds(tf - *m_last_frame_t)) : 0.0;
      m_last_frame_t = tf;
      // A lost track is looked for on the whole frame (35 ms at 1024 x 768): not every frame, or
      // the loop would overrun at 30 Hz while the probe is out of view.
      const bool lost = m_tracker->feature().state == vision::TrackState::Lost;
      const bool rescan =
          !lost || !m_last_lost_scan || toSeconds(tf - *m_last_lost_scan) >= m_config.lost_rescan_s;
      Expected<vision::TrackedFeature> f =
          makeError(ErrorCode::NotSupported, "probe tip: lost, not searched this frame");
      if (rescan) {
        if (lost) {
          m_last_lost_scan = tf;
          ++m_lost_scans;
        }
        f = m_tracker->step(frame->image, dt, v);
      }
      FeatureState st;
      st.name = m_config.feature;
      st.camera = m_config.camera;
      st.frame_t_s = toSeconds(tf);
      std::optional<Eigen::Vector2d> det;
      if (f && f->detected) {
        st.detected = true;
        st.measured = {f->measured_px.x(), f->measured_px.y()};
        det = f->measured_px;
      }
      std::optional<std::vector<double>> p;
      if (in.stages) {
        p = in.stages->positionAt(m_config.stage, tf);
      }
      // A zoom change the held Jacobian does not know of yet: the detections wait (see the header).
      const std::optional<double> zf = zoomAt(tf);
      const bool zoom_hold = det && zf && m_jacobian_zoom &&
                             std::abs(*zf / *m_jacobian_zoom - 1.0) > 1e-3 && m_zoom_changed_t &&
                             toSeconds(in.now - *m_zoom_changed_t) < m_config.zoom_hold_s;
      const EncoderFusion::Estimate e =
          m_fusion.update(p, zoom_hold ? std::optional<Eigen::Vector2d>() : det);
      st.valid = e.valid;
      if (e.valid) {
        st.position = {e.position_px.x(), e.position_px.y()};
      }
      st.play_um = e.play_um;
      st.slide_offset_um = e.slide_offset_um;
      m_last = st;
      if (f) {
        const cv::Rect& r = f->roi;
        out.overlays.push_back(perception_detail::roiOverlay(m_config.camera, r.x, r.y, r.width,
                                                             r.height, {255, 200, 0, 255}));
      }
    }
  }
  if (m_tracker || m_last.valid) {
    FeatureState pub = m_last;
    if (!frame) {
      pub.detected = false;  // a detection belongs to the tick of its frame
    }
    out.features[m_config.feature] = pub;
  }
}

}  // namespace umanip
