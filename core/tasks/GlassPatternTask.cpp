// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/GlassPatternTask.h"

#include <algorithm>
#include <cmath>

#include "devices/api/Checks.h"

namespace umanip {

namespace {
constexpr std::string_view kWho = "glass pattern";
}

Status checkGlassPatternConfig(const GlassPatternConfig& c) {
  if (c.kind != "circles" && c.kind != "squares") {
    return makeError(ErrorCode::InvalidArgument,
                     "glass pattern: kind = '" + c.kind + "' must be 'circles' or 'squares'");
  }
  for (auto [name, v] : {std::pair{"pitch_um", c.pitch_um}, std::pair{"feature_um", c.feature_um},
                         std::pair{"pixel_um", c.pixel_um}, std::pair{"timeout_s", c.timeout_s}}) {
    if (Status s = checkPositive(kWho, name, v); !s) {
      return s;
    }
  }
  if (!(c.feature_um < c.pitch_um)) {
    return makeError(ErrorCode::InvalidArgument,
                     "glass pattern: feature_um = " + formatNumber(c.feature_um) +
                         " must be smaller than pitch_um = " + formatNumber(c.pitch_um));
  }
  if (c.frames < 1 || c.frames > 50) {
    return makeError(ErrorCode::InvalidArgument,
                     "glass pattern: frames = " + std::to_string(c.frames) + " must be in [1, 50]");
  }
  if (c.heldout_every != 0 && c.heldout_every < 3) {
    return makeError(ErrorCode::InvalidArgument,
                     "glass pattern: heldout_every = " + std::to_string(c.heldout_every) +
                         " must be 0 (none) or >= 3 (at most a third of the features held out)");
  }
  return {};
}

Expected<std::vector<PlannedTarget>> GlassPatternTask::start(const TaskContext& ctx) {
  if (Status s = checkGlassPatternConfig(m_config); !s) {
    return s;
  }
  // Frames exposed after the start count (the glass was in place when the operator started it);
  // a camera that has sent none yet is waited for (timeout_s).
  auto frame = ctx.frames.find(m_config.camera);
  const bool have = frame != ctx.frames.end() && frame->second;
  m_start = ctx.now;
  m_first_sequence = have ? std::optional<std::uint64_t>(frame->second->sequence) : std::nullopt;
  m_last_sequence.reset();
  m_zoom = ctx.optics ? std::optional<double>(ctx.optics->zoom) : std::nullopt;
  m_acc.clear();
  m_frames_done = 0;
  m_calibration.reset();
  m_result = nlohmann::json::object();
  return std::vector<PlannedTarget>{};
}

TaskStep GlassPatternTask::fail(TaskStep s, const std::string& why) {
  s.phase = TaskPhase::Failed;
  s.message = "glass pattern: " + why;
  m_result = {{"error", s.message}};
  return s;
}

TaskStep GlassPatternTask::step(const TaskContext& ctx) {
  TaskStep s;
  const double t_s = toSeconds(ctx.now - m_start);
  s.progress = 0.8 * m_frames_done / m_config.frames;
  for (const Acc& a : m_acc) {
    const Eigen::Vector2d p = a.sum / a.n;
    s.overlays.push_back({Overlay::Shape::Circle,
                          m_config.camera,
                          {{p.x(), p.y()}},
                          3.0,
                          1.0,
                          {80, 230, 120, 255},
                          "pattern"});
  }
  if (t_s > m_config.timeout_s) {
    return fail(s, "no " + std::to_string(m_config.frames) + " frames from camera '" +
                       m_config.camera + "' in " + formatNumber(m_config.timeout_s) + " s");
  }
  auto it = ctx.frames.find(m_config.camera);
  if (it == ctx.frames.end() || !it->second) {
    return s;
  }
  const Frame& f = *it->second;
  // Frames exposed after the start (the glass was in place when the operator started it).
  if ((m_first_sequence && f.sequence <= *m_first_sequence) ||
      (m_last_sequence && f.sequence <= *m_last_sequence)) {
    return s;
  }
  m_image_size = f.image.size();
  m_last_sequence = f.sequence;
  cv::Mat gray = f.image;
  if (gray.type() != CV_8UC1) {
    gray.convertTo(gray, CV_32F, 1.0 / 65535.0);
  }
  calib::PatternOptions po;
  po.pitch_um = m_config.pitch_um;
  po.feature_um = m_config.feature_um;
  auto det = m_config.kind == "circles" ? calib::detectCircleGrid(gray, po)
                                        : calib::detectSquareGrid(gray, po);
  if (!det) {
    return fail(s, "the " + m_config.kind + " grid (" + formatNumber(m_config.pitch_um) +
                       " um pitch, " + formatNumber(m_config.feature_um) +
                       " um features) was not found in camera '" + m_config.camera +
                       "': " + det.error().message());
  }
  m_lattice_rms_px = det->lattice_rms_px;
  for (const calib::PatternFeature& pf : det->features) {
    auto same = std::find_if(m_acc.begin(), m_acc.end(), [&](const Acc& a) {
      return a.f.i == pf.i && a.f.j == pf.j && (a.f.pattern_um - pf.pattern_um).norm() < 1e-9;
    });
    if (same == m_acc.end()) {
      m_acc.push_back({pf, pf.image_px, 1});
    } else {
      same->sum += pf.image_px;
      ++same->n;
    }
  }
  ++m_frames_done;
  if (m_frames_done < m_config.frames) {
    s.message = "detected " + std::to_string(det->features.size()) + " features in frame " +
                std::to_string(m_frames_done) + " of " + std::to_string(m_config.frames);
    return s;
  }
  return finish(s, t_s);
}

TaskStep GlassPatternTask::finish(TaskStep s, double t_s) {
  // A feature seen in fewer than all frames (at the view's border, flickering in and out) is left
  // out: its mean would rest on fewer frames than its neighbours'.
  std::vector<calib::Correspondence> fit, held;
  std::size_t k = 0;
  for (const Acc& a : m_acc) {
    if (a.n < m_config.frames) {
      continue;
    }
    calib::Correspondence c{a.f.pattern_um, a.sum / a.n};
    const bool out =
        m_config.heldout_every > 0 && k % static_cast<std::size_t>(m_config.heldout_every) ==
                                          static_cast<std::size_t>(m_config.heldout_every / 2);
    (out ? held : fit).push_back(c);
    ++k;
  }
  calib::CalibrationOptions o;
  o.pixel_um = m_config.pixel_um;
  o.cx_px = 0.5 * (m_image_size.width - 1);
  o.cy_px = 0.5 * (m_image_size.height - 1);
  o.estimate_distortion = m_config.estimate_distortion;
  auto robust = calib::calibrateRejectingOutliers(fit, o, m_config.outliers);
  if (!robust) {
    return fail(s, "calibration from " + std::to_string(fit.size()) +
                       " features: " + robust.error().message());
  }
  const calib::CalibrationResult& cal = robust->result;
  m_calibration = cal;
  const nlohmann::json corr = calib::correspondencesJson(*robust, fit, held);
  const calib::ReprojectionStats h = calib::reprojectionErrors(cal.model, held);
  m_result = {{"calibration", cal.toJson()},
              {"jacobian_px_per_um", nullptr},
              {"points", fit.size()},
              {"dropped", robust->outliers.size()},
              {"heldout_points", held.size()},
              {"heldout_rms_px", held.empty() ? nlohmann::json() : nlohmann::json(h.rms_px)},
              {"heldout_max_px", held.empty() ? nlohmann::json() : nlohmann::json(h.max_px)},
              {"outlier_rule", m_config.outliers.describe()},
              {"zoom", m_zoom ? nlohmann::json(*m_zoom) : nlohmann::json()},
              {"correspondences", corr},
              {"camera", m_config.camera},
              {"stage", "glass"},
              {"method", "glass-" + m_config.kind},
              {"pitch_um", m_config.pitch_um},
              {"feature_um", m_config.feature_um},
              {"lattice_rms_px", m_lattice_rms_px},
              {"frames", m_frames_done},
              {"time_s", t_s}};
  if (m_config.accept) {
    auto saved = m_config.accept(cal, m_zoom, m_result);
    if (saved) {
      m_result["saved_to"] = *saved;
      s.events.push_back({"calibration_saved", *saved, {{"file", *saved}}});
    } else {
      m_result["not_saved"] = saved.error().message();
      s.events.push_back({"calibration_not_saved", saved.error().message(), {}});
    }
  }
  s.phase = TaskPhase::Succeeded;
  s.progress = 1.0;
  s.message = "calibrated on the " + m_config.kind +
              " glass: M = " + formatNumber(std::round(cal.model.M * 1e4) / 1e4) +
              ", reprojection " + formatNumber(std::round(cal.reprojection.mean_px * 1e3) / 1e3) +
              " px mean";
  return s;
}

}  // namespace umanip
