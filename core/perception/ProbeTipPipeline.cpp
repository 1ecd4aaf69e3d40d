// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/perception/ProbeTipPipeline.h"

#include <algorithm>
#include <cmath>

namespace umanip {

namespace {

Eigen::Matrix<double, 2, 3> threeColumns(const ImageJacobian& j) {
  Eigen::Matrix<double, 2, 3> j3 = Eigen::Matrix<double, 2, 3>::Zero();
  for (Eigen::Index c = 0; c < std::min<Eigen::Index>(3, j.cols()); ++c) {
    j3.col(c) = j.col(c);
  }
  return j3;
}

bool sameJacobian(const std::optional<ImageJacobian>& a, const ImageJacobian* b) {
  if (!a || !b) {
    return !a && !b;
  }
  return a->cols() == b->cols() && (*a - *b).norm() <= 1e-12 * (1.0 + b->norm());
}

}  // namespace

ProbeTipPipeline::ProbeTipPipeline(ProbeTipPipelineConfig config) : m_config(std::move(config)) {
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

void ProbeTipPipeline::startTracking(const vision::ProbeFound& found) {
  m_params = found.params;
  m_roi_half = std::max(m_config.min_roi_half_px,
                        static_cast<int>(std::lround(m_config.roi_widths * found.tip.width_px)));
  vision::TrackerConfig tc;
  if (m_j) {
    tc.motion = vision::ImageMotion::fromJacobian(threeColumns(*m_j));
  }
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
  m_offset.reset();
  m_rejected_in_row = 0;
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
  if (m_search_requested.exchange(false)) {
    m_params.reset();
    m_tracker.reset();
    m_search.reset();
    m_next_search.reset();
    m_offset.reset();
    m_last = FeatureState{};
    m_last.name = m_config.feature;
    m_last.camera = m_config.camera;
  }
  // The Jacobian the engine holds now; a new one re-anchors the fusion.
  const ImageJacobian* j = nullptr;
  if (in.jacobians) {
    auto it = in.jacobians->find({m_config.camera, m_config.stage});
    if (it != in.jacobians->end()) {
      j = &it->second;
    }
  }
  if (!sameJacobian(m_j, j)) {
    m_j = j ? std::optional<ImageJacobian>(*j) : std::nullopt;
    m_offset.reset();
    m_rejected_in_row = 0;
    if (m_tracker) {
      m_tracker->setMotion(m_j ? vision::ImageMotion::fromJacobian(threeColumns(*m_j))
                               : vision::ImageMotion{});
    }
  }
  auto it = in.new_frames.find(m_config.camera);
  const FramePtr frame = it == in.new_frames.end() ? nullptr : it->second;
  if (frame) {
    if (!m_tracker) {
      searchStep(in, frame, out);
    }
    if (m_tracker) {
      Eigen::Vector3d v = Eigen::Vector3d::Zero();
      if (in.commanded_v_um_s) {
        auto cv = in.commanded_v_um_s->find(m_config.stage);
        if (cv != in.commanded_v_um_s->end()) {
          for (std::size_t i = 0; i < 3 && i < cv->second.size(); ++i) {
            v(static_cast<Eigen::Index>(i)) = cv->second[i];
          }
        }
      }
      const Timestamp tf = frame->timestamp;
      const double dt = m_last_frame_t ? std::max(0.0, toSeconds(tf - *m_last_frame_t)) : 0.0;
      m_last_frame_t = tf;
      auto f = m_tracker->step(frame->image, dt, v);
      FeatureState st;
      st.name = m_config.feature;
      st.camera = m_config.camera;
      st.frame_t_s = toSeconds(tf);
      std::optional<Eigen::Vector2d> jp;
      if (m_j && in.stages) {
        auto p = in.stages->positionAt(m_config.stage, tf);
        if (p && static_cast<Eigen::Index>(p->size()) >= m_j->cols()) {
          jp = *m_j * Eigen::Map<const Eigen::VectorXd>(p->data(), m_j->cols());
        }
      }
      if (f && f->detected) {
        st.detected = true;
        st.measured = {f->measured_px.x(), f->measured_px.y()};
        if (jp) {
          const Eigen::Vector2d det = f->measured_px;
          if (!m_offset) {
            m_offset = det - *jp;
          } else {
            const Eigen::Vector2d r = det - (*m_offset + *jp);
            if (r.norm() <= m_config.fusion.gate_px) {
              *m_offset += m_config.fusion.offset_gain * r;
              m_rejected_in_row = 0;
            } else {
              ++m_rejected_total;
              if (++m_rejected_in_row >= m_config.fusion.max_rejected) {
                m_offset = det - *jp;  // re-acquire
                m_rejected_in_row = 0;
              }
            }
          }
        }
      }
      if (m_offset && jp) {
        const Eigen::Vector2d sp = *m_offset + *jp;
        st.valid = true;
        st.position = {sp.x(), sp.y()};
      } else if (st.detected) {
        st.valid = true;  // no Jacobian (or no encoders) yet: the raw detection
        st.position = st.measured;
      }
      m_last = st;
      if (f) {
        const cv::Rect& r = f->roi;
        out.overlays.push_back(
            {Overlay::Shape::Rectangle,
             m_config.camera,
             {{double(r.x), double(r.y)}, {double(r.x + r.width), double(r.y + r.height)}},
             0.0,
             1.0,
             {255, 200, 0, 255},
             "roi"});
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
