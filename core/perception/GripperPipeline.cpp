// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/perception/GripperPipeline.h"

#include <algorithm>
#include <cmath>

#include "core/perception/PipelineSupport.h"
#include "devices/api/Checks.h"

namespace umanip {

Status checkGripperPipelineConfig(const GripperPipelineConfig& c) {
  auto bad = [](const std::string& field, double value, const std::string& want) {
    return makeError(ErrorCode::InvalidArgument, "gripper pipeline: " + field + "=" +
                                                     formatNumber(value) + ": expected " + want);
  };
  if (c.camera.empty() || c.stage.empty() || c.feature.empty()) {
    return makeError(ErrorCode::InvalidArgument, "gripper pipeline: camera='" + c.camera +
                                                     "', stage='" + c.stage + "', feature='" +
                                                     c.feature + "': all three are needed");
  }
  if (Status s = checkFusionParams(c.fusion, "gripper pipeline"); !s) {
    return s;
  }
  if (!(c.search_retry_s > 0.0) || !std::isfinite(c.search_retry_s)) {
    return bad("search_retry_s", c.search_retry_s, "> 0 s");
  }
  if (!(c.reacquire_s >= 0.0) || !std::isfinite(c.reacquire_s)) {
    return bad("reacquire_s", c.reacquire_s, ">= 0 s");
  }
  const vision::GripperTopParams& d = c.search.detector;
  if (!(d.min_jaw_width_px > 0.0) || !std::isfinite(d.min_jaw_width_px)) {
    return bad("search.detector.min_jaw_width_px", d.min_jaw_width_px, "> 0 px");
  }
  if (!(d.min_opening_px > 0.0) || !std::isfinite(d.min_opening_px)) {
    return bad("search.detector.min_opening_px", d.min_opening_px, "> 0 px");
  }
  if (!(d.max_opening_px > d.min_opening_px) || !std::isfinite(d.max_opening_px)) {
    return bad("search.detector.max_opening_px", d.max_opening_px,
               "> search.detector.min_opening_px=" + formatNumber(d.min_opening_px));
  }
  if (c.min_roi_half_px < 8) {
    return bad("min_roi_half_px", c.min_roi_half_px, ">= 8 px");
  }
  if (!(c.roi_openings > 0.5) || !std::isfinite(c.roi_openings)) {
    return bad("roi_openings", c.roi_openings, "> 0.5 (the window must hold both jaws)");
  }
  return {};
}

Expected<std::unique_ptr<GripperPipeline>> GripperPipeline::create(GripperPipelineConfig config) {
  if (Status s = checkGripperPipelineConfig(config); !s) {
    return s;
  }
  return std::make_unique<GripperPipeline>(std::move(config));
}

GripperPipeline::GripperPipeline(GripperPipelineConfig config)
    : m_config(std::move(config)), m_roi_half(m_config.min_roi_half_px), m_fusion(m_config.fusion) {
  m_last.name = m_config.feature;
  m_last.camera = m_config.camera;
}

Expected<Eigen::Vector2d> GripperPipeline::locate(const cv::Mat& image, const cv::Rect& roi) const {
  if (!m_params) {
    return makeError(ErrorCode::InvalidState,
                     "gripper: the gripper has not been found in camera '" + m_config.camera + "'");
  }
  auto c = vision::detectGripperCentreTop(image, *m_params, roi);
  if (!c) {
    return c.error();
  }
  return Eigen::Vector2d(c->u_px, c->v_px);
}

void GripperPipeline::setRoiFromOpening(double opening_px) {
  m_roi_half = std::max(m_config.min_roi_half_px,
                        static_cast<int>(std::lround(m_config.roi_openings * opening_px)));
  if (m_tracker) {
    m_tracker->setRoiHalf(m_roi_half);
  }
}

void GripperPipeline::startTracking(const vision::GripperFound& found) {
  m_params = found.params;
  vision::TrackerConfig tc;
  const auto& j = m_fusion.jacobian();
  tc.motion = perception_detail::motionFor(j ? &*j : nullptr);
  const vision::GripperTopParams params = *m_params;
  std::shared_ptr<double> opening = m_opening_px;
  m_tracker = std::make_unique<vision::FeatureTracker>(
      m_config.feature,
      [params, opening](const cv::Mat& img, const cv::Rect& roi) -> Expected<Eigen::Vector2d> {
        auto c = vision::detectGripperCentreTop(img, params, roi);
        if (!c) {
          return c.error();
        }
        *opening = c->opening_px;
        return Eigen::Vector2d(c->u_px, c->v_px);
      },
      tc, m_roi_half);
  setRoiFromOpening(found.centre.opening_px);
  m_next_reacquire.reset();
  m_fusion.reset();
}

void GripperPipeline::searchStep(const PerceptionInput& in, const FramePtr& frame,
                                 PerceptionOutput& out) {
  auto notFound = [&](const std::string& why) {
    m_next_search = in.now + fromSeconds(m_config.search_retry_s);
    if (why != m_last_search_error) {
      m_last_search_error = why;
      out.events.emplace_back(m_config.feature + "_not_found", m_config.camera + ": " + why);
    }
  };
  if (!m_search) {
    if (m_next_search && in.now < *m_next_search) {
      return;
    }
    auto s = vision::GripperSearch::create(frame->image, m_config.search);
    if (!s) {
      notFound(s.error().message());
      return;
    }
    m_search = std::move(*s);
  }
  if (!m_search->step()) {
    return;
  }
  const auto& result = m_search->result();
  if (result) {
    startTracking(*result);
    m_last_search_error.clear();
    out.events.emplace_back(
        m_config.feature + "_found",
        m_config.camera + ": gripper opening at (" +
            std::to_string(std::lround(result->centre.u_px)) + ", " +
            std::to_string(std::lround(result->centre.v_px)) + ") px, " +
            std::to_string(std::lround(result->centre.opening_px)) + " px wide, pointing " +
            std::to_string(std::lround(result->params.axis_angle_rad * 180.0 / M_PI)) + " deg");
  } else {
    notFound(result.error().message() + " (bring the gripper into the view; searching again)");
  }
  m_search.reset();
}

void GripperPipeline::perceive(const PerceptionInput& in, PerceptionOutput& out) {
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
  if (m_fusion.setJacobian(perception_detail::jacobianFor(in, m_config.camera, m_config.stage)) &&
      m_tracker) {
    const auto& j = m_fusion.jacobian();
    m_tracker->setMotion(perception_detail::motionFor(j ? &*j : nullptr));
  }
  const FramePtr frame = perception_detail::newFrame(in, m_config.camera);
  if (frame) {
    if (!m_tracker) {
      searchStep(in, frame, out);
    }
    if (m_tracker) {
      const Timestamp tf = frame->timestamp;
      // A lost track searches the full frame: not every frame.
      const bool lost = m_tracker->feature().state == vision::TrackState::Lost;
      const bool skip = lost && m_next_reacquire && in.now < *m_next_reacquire;
      std::optional<Eigen::Vector2d> det;
      FeatureState st;
      st.name = m_config.feature;
      st.camera = m_config.camera;
      st.frame_t_s = toSeconds(tf);
      if (!skip) {
        const double dt = m_last_frame_t ? std::max(0.0, toSeconds(tf - *m_last_frame_t)) : 0.0;
        const Eigen::Vector3d v =
            perception_detail::frameToFrameVelocity(in, m_config.stage, m_last_frame_t, tf);
        m_last_frame_t = tf;
        auto f = m_tracker->step(frame->image, dt, v);
        if (f && f->detected) {
          st.detected = true;
          st.measured = {f->measured_px.x(), f->measured_px.y()};
          det = f->measured_px;
          setRoiFromOpening(*m_opening_px);
        }
        if (f) {
          const cv::Rect& r = f->roi;
          out.overlays.push_back(perception_detail::roiOverlay(m_config.camera, r.x, r.y, r.width,
                                                               r.height, {120, 255, 120, 255}));
        }
        if (m_tracker->feature().state == vision::TrackState::Lost) {
          m_next_reacquire = in.now + fromSeconds(m_config.reacquire_s);
        }
      }
      std::optional<std::vector<double>> p;
      if (in.stages) {
        p = in.stages->positionAt(m_config.stage, tf);
      }
      const EncoderFusion::Estimate e = m_fusion.update(p, det);
      st.valid = e.valid;
      if (e.valid) {
        st.position = {e.position_px.x(), e.position_px.y()};
      }
      st.play_um = e.play_um;
      st.slide_offset_um = e.slide_offset_um;
      m_last = st;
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
