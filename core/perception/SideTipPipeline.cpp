// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/perception/SideTipPipeline.h"

#include <algorithm>
#include <cmath>

#include "core/perception/PipelineSupport.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

/// Found again, the probe is no wider than this many times its first width plus the slack (the
/// same needle seen against another background; a gripper's jaws are several times wider).
constexpr double kSameToolWidth = 1.5;
constexpr double kSameToolSlackPx = 2.0;

/// The flattened image's background grey (ZNCC is blind to the level; 8 bits keep the detail).
constexpr double kFlatLevel = 200.0;

/// matchProbeTemplate; with flat_kernel_px > 0, in the search region flattened (padded by half the
/// kernel, so that the closing sees the same neighbourhood as over the whole image).
Expected<vision::TemplateMatch> matchTemplate(const cv::Mat& image,
                                              const vision::ProbeTemplate& tmpl,
                                              const cv::Rect& search, double min_score,
                                              int flat_kernel_px) {
  if (flat_kernel_px <= 0) {
    return vision::matchProbeTemplate(image, tmpl, search, min_score);
  }
  const cv::Rect full(0, 0, image.cols, image.rows);
  const cv::Rect s = search.area() > 0 ? search & full : full;
  const int pad = flat_kernel_px / 2 + 1;
  const cv::Rect region =
      cv::Rect(s.x - pad, s.y - pad, s.width + 2 * pad, s.height + 2 * pad) & full;
  const cv::Mat flat = vision::flattenBackground(image(region), flat_kernel_px, kFlatLevel);
  auto m = vision::matchProbeTemplate(flat, tmpl, s - region.tl(), min_score);
  if (m) {
    m->tip_u_px += region.x;
    m->tip_v_px += region.y;
  }
  return m;
}

}  // namespace

Status checkSideTipPipelineConfig(const SideTipPipelineConfig& c) {
  auto bad = [](const std::string& field, double value, const std::string& want) {
    return makeError(ErrorCode::InvalidArgument,
                     "side tip: " + field + "=" + formatNumber(value) + ": expected " + want);
  };
  if (c.camera.empty() || c.stage.empty() || c.feature.empty()) {
    return makeError(ErrorCode::InvalidArgument, "side tip: camera='" + c.camera + "', stage='" +
                                                     c.stage + "', feature='" + c.feature +
                                                     "': all three are needed");
  }
  if (!(c.search_retry_s > 0.0) || !std::isfinite(c.search_retry_s)) {
    return bad("search_retry_s", c.search_retry_s, "> 0 s");
  }
  if (!(c.template_ahead_px >= 0.0) || !std::isfinite(c.template_ahead_px)) {
    return bad("template_ahead_px", c.template_ahead_px, ">= 0 px");
  }
  if (!(c.template_behind_px >= 8.0) || !std::isfinite(c.template_behind_px)) {
    return bad("template_behind_px", c.template_behind_px, ">= 8 px");
  }
  if (!(c.template_pad_px >= 4.0) || !std::isfinite(c.template_pad_px)) {
    return bad("template_pad_px", c.template_pad_px, ">= 4 px");
  }
  if (c.template_half_px < 8) {
    return bad("template_half_px", c.template_half_px, ">= 8 px");
  }
  if (!(c.min_score > 0.0 && c.min_score < 1.0)) {
    return bad("min_score", c.min_score, "in (0, 1)");
  }
  if (c.search_margin_px < 4) {
    return bad("search_margin_px", c.search_margin_px, ">= 4 px");
  }
  if (!(c.reacquire_s >= 0.0) || !std::isfinite(c.reacquire_s)) {
    return bad("reacquire_s", c.reacquire_s, ">= 0 s");
  }
  if (!(c.research_after_s >= 0.0) || !std::isfinite(c.research_after_s)) {
    return bad("research_after_s", c.research_after_s, ">= 0 s");
  }
  return {};
}

Expected<std::unique_ptr<SideTipPipeline>> SideTipPipeline::create(SideTipPipelineConfig config) {
  if (Status s = checkSideTipPipelineConfig(config); !s) {
    return s;
  }
  return std::make_unique<SideTipPipeline>(std::move(config));
}

SideTipPipeline::SideTipPipeline(SideTipPipelineConfig config) : m_config(std::move(config)) {
  m_last.name = m_config.feature;
  m_last.camera = m_config.camera;
}

void SideTipPipeline::setTemplateAt(double u_px, double v_px) {
  std::lock_guard lock(m_request_mutex);
  m_request = Request{u_px, v_px};
}

void SideTipPipeline::forget() {
  m_template.reset();
  m_template_tip.reset();
  m_tracker.reset();
  m_last_match->reset();
  m_next_search.reset();
  m_next_reacquire.reset();
  m_lost_since.reset();
  m_searching_again = false;
  m_template_searched = false;
  m_flat_kernel_px = 0;
  m_last = FeatureState{};
  m_last.name = m_config.feature;
  m_last.camera = m_config.camera;
}

Status SideTipPipeline::cutTemplate(const cv::Mat& image, const cv::Rect& patch, double tip_u,
                                    double tip_v, int flat_kernel_px) {
  auto t = flat_kernel_px > 0 ? vision::makeProbeTemplate(
                                    vision::flattenBackground(image, flat_kernel_px, kFlatLevel),
                                    patch, tip_u, tip_v)
                              : vision::makeProbeTemplate(image, patch, tip_u, tip_v);
  if (!t) {
    return t.error();
  }
  forget();
  m_flat_kernel_px = flat_kernel_px;
  m_template = std::move(*t);
  m_template_tip = PointPx{tip_u, tip_v};
  // The detector: the template's tip anywhere in the tracker's window means its patch anywhere in
  // the window grown by the patch around the tip.
  auto tmpl = std::make_shared<const vision::ProbeTemplate>(*m_template);
  auto last = m_last_match;
  const double min_score = m_config.min_score;
  m_tracker = std::make_unique<vision::FeatureTracker>(
      m_config.feature,
      [tmpl, last, min_score, flat_kernel_px](const cv::Mat& img,
                                              const cv::Rect& roi) -> Expected<Eigen::Vector2d> {
        cv::Rect search;
        if (roi.area() > 0) {
          const int tu = static_cast<int>(std::ceil(tmpl->tip_u_px));
          const int tv = static_cast<int>(std::ceil(tmpl->tip_v_px));
          search = cv::Rect(roi.x - tu, roi.y - tv, roi.width + tmpl->patch.cols + 1,
                            roi.height + tmpl->patch.rows + 1) &
                   cv::Rect(0, 0, img.cols, img.rows);
        }
        auto m = matchTemplate(img, *tmpl, search, min_score, flat_kernel_px);
        if (!m) {
          return m.error();
        }
        *last = *m;
        return Eigen::Vector2d(m->tip_u_px, m->tip_v_px);
      },
      vision::TrackerConfig{}, m_config.search_margin_px);
  return {};
}

Expected<Eigen::Vector2d> SideTipPipeline::locate(const cv::Mat& image, const cv::Rect& roi) const {
  if (!m_template) {
    return makeError(
        ErrorCode::InvalidState,
        "side tip: no template of the probe's tip in camera '" + m_config.camera + "' yet");
  }
  const vision::ProbeTemplate& tmpl = *m_template;
  cv::Rect search;
  if (roi.area() > 0) {
    const int tu = static_cast<int>(std::ceil(tmpl.tip_u_px));
    const int tv = static_cast<int>(std::ceil(tmpl.tip_v_px));
    search = cv::Rect(roi.x - tu, roi.y - tv, roi.width + tmpl.patch.cols + 1,
                      roi.height + tmpl.patch.rows + 1) &
             cv::Rect(0, 0, image.cols, image.rows);
  }
  auto m = matchTemplate(image, tmpl, search, m_config.min_score, m_flat_kernel_px);
  if (!m) {
    return m.error();
  }
  return Eigen::Vector2d(m->tip_u_px, m->tip_v_px);
}

void SideTipPipeline::acquire(const PerceptionInput& in, const FramePtr& frame,
                              PerceptionOutput& out) {
  const cv::Mat& img = frame->image;
  const cv::Rect frame_rect(0, 0, img.cols, img.rows);
  auto failed = [&](const std::string& why) {
    if (why != m_last_error) {
      m_last_error = why;
      out.events.emplace_back(m_config.feature + "_not_found", m_config.camera + ": " + why);
    }
  };
  std::optional<Request> req;
  {
    std::lock_guard lock(m_request_mutex);
    req.swap(m_request);
  }
  if (req) {
    const int h = m_config.template_half_px;
    const cv::Rect patch =
        cv::Rect(static_cast<int>(std::lround(req->u_px)) - h,
                 static_cast<int>(std::lround(req->v_px)) - h, 2 * h + 1, 2 * h + 1) &
        frame_rect;
    if (Status s = cutTemplate(img, patch, req->u_px, req->v_px); !s) {
      failed("no template at the operator's point (" + formatNumber(req->u_px) + ", " +
             formatNumber(req->v_px) + ") px: " + s.message());
      return;
    }
    m_last_error.clear();
    out.events.emplace_back(m_config.feature + "_found",
                            m_config.camera + ": template cut at the operator's point (" +
                                std::to_string(std::lround(req->u_px)) + ", " +
                                std::to_string(std::lround(req->v_px)) + ") px");
    return;
  }
  if ((m_template && !m_searching_again) || !m_config.search_automatically ||
      (m_next_search && in.now < *m_next_search)) {
    return;
  }
  m_next_search = in.now + fromSeconds(m_config.search_retry_s);
  vision::ProbeSideSearchOptions options = m_config.search;
  if (m_searching_again && options.border == vision::ImageBorder::Any) {
    options.border = m_found_border;  // the probe comes back from where it entered
  }
  auto found = vision::findProbeSide(img, options);
  if (!found) {
    failed(found.error().message());
    return;
  }
  if (m_searching_again && found->width_px > kSameToolWidth * m_found_width_px + kSameToolSlackPx) {
    // With the probe out of the view the search finds what else enters it (a gripper's jaws):
    // not the probe. The old template stays, for the probe's return.
    failed("a tool " + formatNumber(found->width_px) + " px wide, not the probe (" +
           formatNumber(m_found_width_px) + " px)");
    return;
  }
  // The box of the tip, ahead of it and back along the probe, padded (as the detect experiment).
  const double au = std::cos(found->axis_angle_rad);
  const double av = std::sin(found->axis_angle_rad);
  const double tu = found->tip_u_px;
  const double tv = found->tip_v_px;
  const double ahead = m_config.template_ahead_px;
  const double behind = m_config.template_behind_px;
  const double pad = m_config.template_pad_px;
  const double u0 = std::min(tu + ahead * au, tu - behind * au) - pad;
  const double u1 = std::max(tu + ahead * au, tu - behind * au) + pad;
  const double v0 = std::min(tv + ahead * av, tv - behind * av) - pad;
  const double v1 = std::max(tv + ahead * av, tv - behind * av) + pad;
  const cv::Rect patch =
      cv::Rect(static_cast<int>(std::floor(u0)), static_cast<int>(std::floor(v0)),
               static_cast<int>(std::ceil(u1 - u0)), static_cast<int>(std::ceil(v1 - v0))) &
      frame_rect;
  const int flat_kernel_px = found->background_flattened ? m_config.search.flatten_kernel_px : 0;
  if (Status s = cutTemplate(img, patch, tu, tv, flat_kernel_px); !s) {
    failed("the probe's end at (" + formatNumber(tu) + ", " + formatNumber(tv) +
           ") px gives no template: " + s.message());
    return;
  }
  m_template_searched = true;
  m_found_border = found->border;
  m_found_width_px = found->width_px;
  m_last_error.clear();
  out.events.emplace_back(m_config.feature + "_found",
                          m_config.camera + ": probe tip at (" + std::to_string(std::lround(tu)) +
                              ", " + std::to_string(std::lround(tv)) + ") px, entering from the " +
                              std::string(vision::imageBorderName(found->border)) + ", " +
                              std::to_string(std::lround(found->width_px)) + " px wide (" +
                              std::to_string(found->candidates) + " candidate tools" +
                              (flat_kernel_px > 0 ? "; against the slide, matched flattened" : "") +
                              ")");
}

void SideTipPipeline::perceive(const PerceptionInput& in, PerceptionOutput& out) {
  if (m_search_requested.exchange(false)) {
    forget();
  }
  const FramePtr frame = perception_detail::newFrame(in, m_config.camera);
  if (frame) {
    acquire(in, frame, out);
    if (m_tracker) {
      m_tracker->setMotion(perception_detail::motionFor(
          perception_detail::jacobianFor(in, m_config.camera, m_config.stage)));
      const Timestamp tf = frame->timestamp;
      const bool lost = m_tracker->feature().state == vision::TrackState::Lost;
      if (!(lost && m_next_reacquire && in.now < *m_next_reacquire)) {
        const double dt = m_last_frame_t ? std::max(0.0, toSeconds(tf - *m_last_frame_t)) : 0.0;
        const Eigen::Vector3d v =
            perception_detail::frameToFrameVelocity(in, m_config.stage, m_last_frame_t, tf);
        m_last_frame_t = tf;
        auto f = m_tracker->step(frame->image, dt, v);
        FeatureState st;
        st.name = m_config.feature;
        st.camera = m_config.camera;
        st.frame_t_s = toSeconds(tf);
        if (f) {
          st.valid = f->state != vision::TrackState::Lost;
          st.position = {f->u_px, f->v_px};
          if (f->detected) {
            st.detected = true;
            st.measured = {f->measured_px.x(), f->measured_px.y()};
          }
          const cv::Rect& r = f->roi;
          out.overlays.push_back(perception_detail::roiOverlay(m_config.camera, r.x, r.y, r.width,
                                                               r.height, {255, 120, 255, 255}));
          if (f->state == vision::TrackState::Lost) {
            m_next_reacquire = in.now + fromSeconds(m_config.reacquire_s);
          }
        }
        m_last = st;
        if (st.valid) {
          m_lost_since.reset();
          m_searching_again = false;  // the template matches again
        } else if (!m_lost_since) {
          m_lost_since = in.now;
        }
      }
    }
    if (m_lost_since && !m_searching_again && m_template_searched &&
        m_config.search_automatically && m_config.research_after_s > 0.0 &&
        toSeconds(in.now - *m_lost_since) > m_config.research_after_s) {
      // The template is kept until the search finds the probe again (the same border, about
      // the same width), for a probe that only left the view.
      m_searching_again = true;
      m_next_search.reset();
      out.events.emplace_back(m_config.feature + "_search_again",
                              m_config.camera + ": the probe's template lost for " +
                                  formatNumber(toSeconds(in.now - *m_lost_since)) +
                                  " s: finding the probe again");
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
