// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/AutofocusTask.h"

#include <algorithm>
#include <cmath>

#include "devices/api/Checks.h"

namespace umanip {

namespace {

std::string measureName(vision::FocusMeasure m) {
  switch (m) {
    case vision::FocusMeasure::Tenengrad:
      return "tenengrad";
    case vision::FocusMeasure::EnergyOfLaplacian:
      return "energy_of_laplacian";
    case vision::FocusMeasure::NormalizedVariance:
      return "normalized_variance";
  }
  return "?";
}

}  // namespace

Status checkAutofocusConfig(const AutofocusConfig& c) {
  constexpr std::string_view who = "autofocus";
  if (!std::isfinite(c.min_um) || !std::isfinite(c.max_um) || c.min_um >= c.max_um) {
    return makeError(ErrorCode::InvalidArgument, "autofocus: the range [" + formatNumber(c.min_um) +
                                                     ", " + formatNumber(c.max_um) +
                                                     "] um is empty or not finite");
  }
  if (Status s = checkPositive(who, "resolution_um", c.resolution_um); !s) {
    return s;
  }
  if (Status s = checkPositive(who, "timeout_s", c.timeout_s); !s) {
    return s;
  }
  if (Status s = checkNonNegative(who, "coarse_step_um", c.coarse_step_um); !s) {
    return s;
  }
  if (c.roi.width < 0 || c.roi.height < 0) {
    return makeError(ErrorCode::InvalidArgument, "autofocus: the ROI has a negative size");
  }
  return {};
}

AutofocusTask::AutofocusTask(AutofocusConfig config) : m_config(std::move(config)) {}

Expected<std::vector<PlannedTarget>> AutofocusTask::start(const TaskContext& ctx) {
  if (Status s = checkAutofocusConfig(m_config); !s) {
    return s;
  }
  if (!ctx.optics) {
    return makeError(ErrorCode::InvalidState, "autofocus: no focus drive (or it cannot be read)");
  }
  if (m_config.min_um < ctx.optics->focus_min_um || m_config.max_um > ctx.optics->focus_max_um) {
    return makeError(ErrorCode::InvalidArgument,
                     "autofocus: the range [" + formatNumber(m_config.min_um) + ", " +
                         formatNumber(m_config.max_um) + "] um is outside the focus drive's [" +
                         formatNumber(ctx.optics->focus_min_um) + ", " +
                         formatNumber(ctx.optics->focus_max_um) + "] um");
  }
  auto frame = ctx.frames.find(m_config.camera);
  if (frame == ctx.frames.end() || !frame->second) {
    return makeError(ErrorCode::InvalidState,
                     "autofocus: no frame from camera '" + m_config.camera + "' yet");
  }
  const cv::Size size = frame->second->image.size();
  m_roi = m_config.roi;
  if (m_roi.empty()) {
    m_roi = cv::Rect(size.width / 2 - 25, size.height / 2 - 25, 50, 50);
  }
  if ((m_roi & cv::Rect(0, 0, size.width, size.height)) != m_roi) {
    return makeError(ErrorCode::InvalidArgument,
                     "autofocus: the ROI (" + std::to_string(m_roi.x) + ", " +
                         std::to_string(m_roi.y) + ", " + std::to_string(m_roi.width) + " x " +
                         std::to_string(m_roi.height) + ") is not inside the " +
                         std::to_string(size.width) + " x " + std::to_string(size.height) +
                         " frame");
  }
  m_scan_points.clear();
  m_scan.clear();
  m_search.reset();
  const double span = m_config.max_um - m_config.min_um;
  if (m_config.coarse_step_um > 0.0 && span > 2.0 * m_config.coarse_step_um) {
    const int n = static_cast<int>(std::ceil(span / m_config.coarse_step_um)) + 1;
    for (int i = 0; i < n; ++i) {
      m_scan_points.push_back(m_config.min_um + span * i / (n - 1));
    }
    // The search's bracket: two scan steps.
    auto fine = vision::FibonacciSearch::create(0.0, 2.0 * span / (n - 1), m_config.resolution_um);
    if (!fine) {
      return fine.error().withContext("autofocus");
    }
    m_planned = n + fine->plannedEvaluations();
    m_target_um = m_scan_points.front();
  } else {
    auto search =
        vision::FibonacciSearch::create(m_config.min_um, m_config.max_um, m_config.resolution_um);
    if (!search) {
      return search.error().withContext("autofocus");
    }
    m_search = std::move(*search);
    m_planned = m_search->plannedEvaluations();
    m_target_um = *m_search->nextProbe();
  }
  m_phase = Phase::Move;
  m_commanded = false;
  m_start = ctx.now;
  return std::vector<PlannedTarget>{};
}

TaskStep AutofocusTask::fail(TaskStep s, const std::string& why) {
  s.phase = TaskPhase::Failed;
  s.message = "autofocus: " + why;
  m_result["error"] = s.message;
  return s;
}

TaskStep AutofocusTask::step(const TaskContext& ctx) {
  TaskStep s;
  const double t_s = toSeconds(ctx.now - m_start);
  s.overlays.push_back({Overlay::Shape::Rectangle,
                        m_config.camera,
                        {{double(m_roi.x), double(m_roi.y)},
                         {double(m_roi.x + m_roi.width), double(m_roi.y + m_roi.height)}},
                        0.0,
                        1.0,
                        {120, 220, 255, 255},
                        "autofocus"});
  const int planned = std::max(1, m_planned);
  const int done = static_cast<int>(m_scan.size()) + (m_search ? m_search->evaluations() : 0);
  s.progress = std::min(1.0, 0.95 * done / planned);
  if (t_s > m_config.timeout_s) {
    return fail(s, "not done after " + formatNumber(m_config.timeout_s) + " s (" +
                       std::to_string(done) + " of " + std::to_string(planned) + " measurements)");
  }
  if (!ctx.optics) {
    return fail(s, "the focus drive cannot be read");
  }
  // The drive has arrived when it is still and within a quarter of the resolution.
  const double tolerance = 0.25 * m_config.resolution_um;
  const bool there =
      !ctx.optics->focus_moving && std::abs(ctx.optics->focus_um - m_target_um) <= tolerance;
  switch (m_phase) {
    case Phase::Move:
    case Phase::Final:
      if (!m_commanded) {
        s.focus_um = m_target_um;
        m_commanded = true;
        m_arrived.reset();
        s.message = "focus to " + formatNumber(std::round(m_target_um * 10) / 10) + " um";
        return s;
      }
      if (!there) {
        s.message = "focusing";
        return s;
      }
      if (m_phase == Phase::Final) {
        m_phase = Phase::Done;
        s.phase = TaskPhase::Succeeded;
        s.progress = 1.0;
        m_result = {{"best_focus_um", m_search->best()},
                    {"best_value", m_search->bestValue()},
                    {"evaluations", done},
                    {"planned_evaluations", m_planned},
                    {"coarse_scan_points", m_scan.size()},
                    {"error_bound_um", m_search->stepSize()},
                    {"measure", measureName(m_config.measure)},
                    {"camera", m_config.camera},
                    {"time_s", t_s}};
        nlohmann::json h = nlohmann::json::array();
        for (const auto& [x, v] : m_scan) {
          h.push_back({x, v});
        }
        for (const auto& [x, v] : m_search->history()) {
          h.push_back({x, v});
        }
        m_result["history"] = std::move(h);
        s.message = "in focus at " + formatNumber(std::round(m_search->best() * 10) / 10) + " um";
        return s;
      }
      m_arrived = ctx.now;
      m_phase = Phase::Measure;
      [[fallthrough]];
    case Phase::Measure: {
      auto it = ctx.frames.find(m_config.camera);
      const FramePtr frame = it == ctx.frames.end() ? nullptr : it->second;
      // A frame whose exposure began after the drive was seen still at the target.
      if (!frame || frame->timestamp - fromSeconds(0.5e-6 * frame->exposure_us) < *m_arrived) {
        s.message =
            "waiting for a frame at " + formatNumber(std::round(m_target_um * 10) / 10) + " um";
        return s;
      }
      auto value = vision::focusMeasure(frame->image, m_config.measure, m_roi);
      if (!value) {
        return fail(s,
                    "measure at " + formatNumber(m_target_um) + " um: " + value.error().message());
      }
      if (!m_search) {
        // The coarse scan: the next point, or the search between the best one's neighbours.
        m_scan.emplace_back(m_target_um, *value);
        m_commanded = false;
        m_phase = Phase::Move;
        if (m_scan.size() < m_scan_points.size()) {
          m_target_um = m_scan_points[m_scan.size()];
          s.message = "coarse scan " + std::to_string(m_scan.size()) + " of " +
                      std::to_string(m_scan_points.size());
          return s;
        }
        const auto best =
            std::max_element(m_scan.begin(), m_scan.end(),
                             [](const auto& x, const auto& y) { return x.second < y.second; });
        const std::size_t i = static_cast<std::size_t>(best - m_scan.begin());
        const double lo = m_scan_points[i == 0 ? 0 : i - 1];
        const double hi = m_scan_points[std::min(i + 1, m_scan_points.size() - 1)];
        auto search = vision::FibonacciSearch::create(lo, hi, m_config.resolution_um);
        if (!search) {
          return fail(s, search.error().message());
        }
        m_search = std::move(*search);
        m_target_um = *m_search->nextProbe();
        s.message = "coarse scan done: best near " + formatNumber(std::round(best->first)) + " um";
        return s;
      }
      if (Status r = m_search->report(m_target_um, *value); !r) {
        return fail(s, r.message());
      }
      m_target_um = m_search->done() ? m_search->best() : *m_search->nextProbe();
      m_phase = m_search->done() ? Phase::Final : Phase::Move;
      m_commanded = false;
      s.message = std::to_string(static_cast<int>(m_scan.size()) + m_search->evaluations()) +
                  " of " + std::to_string(planned) + " measurements";
      return s;
    }
    case Phase::Done:
      s.phase = TaskPhase::Succeeded;
      s.progress = 1.0;
      return s;
  }
  return s;
}

nlohmann::json AutofocusTask::result() const {
  return m_result;
}

}  // namespace umanip
