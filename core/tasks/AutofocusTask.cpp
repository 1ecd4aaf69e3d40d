// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/AutofocusTask.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>

#include <Eigen/Dense>

#include "core/vision/Sampling.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

/// The sweep's samples before its noise, and so a peak, is judged.
constexpr std::size_t kMinSamples = 12;
/// A broad peak's flank counts as swept once it has fallen this many times the noise below the
/// top; the first leg turns once the measure has fallen that far from the start.
constexpr double kBroadFall = 10.0;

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

/// The centre of symmetry of a peak broad against the range (low zoom), where the flanks are not
/// both swept to half and the top is flat to the noise: a Gaussian on a baseline, y = a + b
/// exp(-(z - c)^2 / 2 s^2) with b > 0, fitted by least squares to every sample (the top and both
/// flanks as far as they were swept; the long flank pins the shape). a and b are linear; c and s
/// on a grid (c over the swept span, s from 3 % to 1.7 times it), then a parabola through the
/// best c's neighbours. An even quartic over the samples above 30 % of the rise erred by up to
/// 0.11 depths of field at 0.75x (its shape is not the measure's over a long flank); the
/// Gaussian 0.07 on the same samples. Samples sorted by focus; nullopt when nothing fits.
std::optional<double> centreOfSymmetry(const std::vector<std::pair<double, double>>& v) {
  if (v.size() < 6) {
    return std::nullopt;
  }
  const double zmin = v.front().first;
  const double span = v.back().first - zmin;
  if (!(span > 0.0)) {
    return std::nullopt;
  }
  const auto ssrAt = [&](double c) {
    double best = std::numeric_limits<double>::infinity();
    for (int j = 0; j < 30; ++j) {
      const double sd = span * 0.03 * std::pow(1.15, j);
      double n = 0.0, sf = 0.0, sy = 0.0, sff = 0.0, sfy = 0.0, syy = 0.0;
      for (const auto& [z, y] : v) {
        const double u = (z - c) / sd;
        const double f = std::exp(-0.5 * u * u);
        n += 1.0;
        sf += f;
        sy += y;
        sff += f * f;
        sfy += f * y;
        syy += y * y;
      }
      const double det = n * sff - sf * sf;
      if (!(det > 1e-12 * n * n)) {
        continue;
      }
      const double b = (n * sfy - sf * sy) / det;
      const double a = (sy - b * sf) / n;
      if (!(b > 0.0)) {
        continue;  // a dip, not a peak
      }
      // The residual sum of squares of y - a - b f.
      const double r =
          syy - 2.0 * a * sy - 2.0 * b * sfy + a * a * n + 2.0 * a * b * sf + b * b * sff;
      best = std::min(best, r);
    }
    return best;
  };
  constexpr int kGrid = 160;
  std::vector<double> r(kGrid + 1);
  int best_i = -1;
  for (int i = 0; i <= kGrid; ++i) {
    r[static_cast<std::size_t>(i)] = ssrAt(zmin + span * i / kGrid);
    if (std::isfinite(r[static_cast<std::size_t>(i)]) &&
        (best_i < 0 || r[static_cast<std::size_t>(i)] < r[static_cast<std::size_t>(best_i)])) {
      best_i = i;
    }
  }
  if (best_i < 0) {
    return std::nullopt;
  }
  double c = zmin + span * best_i / kGrid;
  const auto bi = static_cast<std::size_t>(best_i);
  if (best_i > 0 && best_i < kGrid && std::isfinite(r[bi - 1]) && std::isfinite(r[bi + 1])) {
    c += std::clamp(vision::detail::parabolaPeak(-r[bi - 1], -r[bi], -r[bi + 1]), -0.5, 0.5) *
         span / kGrid;
  }
  return c;
}

/// The highest sample's index and the lowest measure (v not empty).
std::pair<std::size_t, double> peakAndFloor(const std::vector<std::pair<double, double>>& v) {
  std::size_t m = 0;
  double lo = v[0].second;
  for (std::size_t i = 0; i < v.size(); ++i) {
    if (v[i].second > v[m].second) {
      m = i;
    }
    lo = std::min(lo, v[i].second);
  }
  return {m, lo};
}

/// The centre of a narrow peak from its flanks' samples (high zoom, where the sweep's frames are
/// 33 um apart on a peak some 30 um wide): the measure is symmetric about the focus, so each
/// sample on one flank at a level between kLevelLow and kLevelHigh of the rise above the lowest
/// sample has its twin on the other flank at the same level, found between the two samples
/// there that bracket the level (the outermost such pair), and the centre is the mean of the
/// midpoints. The twin is interpolated in the logarithm of the measure above the lowest sample:
/// the flanks fall exponentially over a decade or more (8x: ln of the measure falls 0.6-0.66 a
/// frame from 42 to 275 um off focus), where a straight line between two samples 33 um apart cuts
/// the curve's corner. Within ~40 % of the top the top's rounding bends the logarithm, so the
/// levels stop below it. On the sweeps' samples at 8x and 11.25x (the worst starts) this put the
/// centre within 0.033 depths of field with no still measurement, where the linear crossings
/// erred by 0.225 at 11.25x. Samples sorted by focus; nullopt when no level has a twin.
std::optional<double> centreByLogLevels(const std::vector<std::pair<double, double>>& v) {
  constexpr double kLevelLow = 0.05, kLevelHigh = 0.6;
  const std::size_t n = v.size();
  if (n < 5) {
    return std::nullopt;
  }
  const auto [m, lo] = peakAndFloor(v);
  const double rise = v[m].second - lo;
  if (!(rise > 0.0)) {
    return std::nullopt;
  }
  const auto lg = [&](double y) { return std::log(std::max(y - lo, 1e-9 * rise)); };
  // The outermost crossing of the level on the side dir (-1 below the peak, +1 above).
  const auto twin = [&](double level, int dir) -> std::optional<double> {
    const long mm = static_cast<long>(m);
    const long end = dir < 0 ? 0L : static_cast<long>(n) - 1;
    long i = end;
    for (; dir < 0 ? i < mm : i > mm; i -= dir) {
      if (v[static_cast<std::size_t>(i)].second >= level) {
        break;
      }
    }
    if (i == end) {
      return std::nullopt;  // the flank does not fall to the level within the samples
    }
    const auto& b = v[static_cast<std::size_t>(i)];        // at or above the level
    const auto& a = v[static_cast<std::size_t>(i + dir)];  // below it, outside
    const double la = lg(a.second), lb = lg(b.second);
    if (!(lb > la)) {
      return std::nullopt;
    }
    return a.first + (lg(level) - la) / (lb - la) * (b.first - a.first);
  };
  double sum = 0.0;
  int count = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double y = v[i].second;
    if (i == m || y < lo + kLevelLow * rise || y > lo + kLevelHigh * rise) {
      continue;
    }
    if (auto t = twin(y, i < m ? 1 : -1)) {
      sum += 0.5 * (v[i].first + *t);
      ++count;
    }
  }
  if (count == 0) {
    return std::nullopt;
  }
  return sum / count;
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
  if (c.refine_pairs < 0 || c.refine_pairs > 10) {
    return makeError(
        ErrorCode::InvalidArgument,
        "autofocus: refine_pairs=" + std::to_string(c.refine_pairs) + " is outside [0, 10]");
  }
  if (Status s = checkPositive(who, "min_prominence", c.min_prominence); !s) {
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
  m_start = ctx.now;
  m_commanded = false;
  if (m_config.sweep) {
    // The nearer end first: the way there and one traverse cover the range.
    const double f = ctx.optics->focus_um;
    m_legs = f - m_config.min_um <= m_config.max_um - f
                 ? std::vector<double>{m_config.min_um, m_config.max_um}
                 : std::vector<double>{m_config.max_um, m_config.min_um};
    m_leg = 0;
    m_reversed = false;
    m_returning = false;
    m_samples.clear();
    m_events.clear();
    m_focus_log = {{ctx.now, f}};
    m_last_frame = frame->second->timestamp;
    m_pairs_done = 0;
    m_pair_side = 1;
    m_pair_measured = 0;
    m_peak = {};
    m_arrived.reset();
    m_planned = 1;
    m_phase = Phase::Sweep;
    return std::vector<PlannedTarget>{};
  }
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
  recordMeasurements();  // what it measured, for the reason to be checked
  return s;
}

void AutofocusTask::recordMeasurements() {
  nlohmann::json h = nlohmann::json::array();
  for (const auto& [x, v] : m_scan) {
    h.push_back({x, v});
  }
  if (m_search) {
    for (const auto& [x, v] : m_search->history()) {
      h.push_back({x, v});
    }
  }
  for (const auto& [x, v] : m_samples) {
    h.push_back({x, v});
  }
  m_result["history"] = std::move(h);
  if (m_config.sweep) {
    m_result["sweep"] = {{"legs_done", m_leg},
                         {"peak_prominence", m_peak.prominence},
                         {"peak_half_width_um", m_peak.half_width},
                         {"refine_pairs", m_pairs_done},
                         {"first_leg_um", m_legs.empty() ? 0.0 : m_legs.front()}};
    nlohmann::json ev = nlohmann::json::array();
    for (const auto& [what, t, f] : m_events) {
      ev.push_back({{"event", what}, {"t_s", t}, {"focus_um", f}});
    }
    m_result["sweep"]["events"] = std::move(ev);
  }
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
  const int done = static_cast<int>(m_scan.size()) + (m_search ? m_search->evaluations() : 0) +
                   static_cast<int>(m_samples.size());
  s.progress = std::min(1.0, 0.95 * done / planned);
  if (t_s > m_config.timeout_s) {
    return fail(s, "not done after " + formatNumber(m_config.timeout_s) + " s (" +
                       std::to_string(done) + " of " + std::to_string(planned) + " measurements)");
  }
  if (!ctx.optics) {
    return fail(s, "the focus drive cannot be read");
  }
  if (m_phase == Phase::Sweep || m_phase == Phase::Refine ||
      (m_config.sweep && m_phase == Phase::Final)) {
    return sweepStep(ctx, s, t_s);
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
        return succeed(s, t_s, m_search->best(), m_search->bestValue(), done);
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
    case Phase::Sweep:
    case Phase::Refine:
      return sweepStep(ctx, s, t_s);
    case Phase::Done:
      s.phase = TaskPhase::Succeeded;
      s.progress = 1.0;
      return s;
  }
  return s;
}

void AutofocusTask::event(const TaskContext& ctx, std::string what) {
  m_events.emplace_back(std::move(what), toSeconds(ctx.now - m_start),
                        ctx.optics ? ctx.optics->focus_um : 0.0);
}

std::optional<double> AutofocusTask::focusAt(Timestamp t) const {
  if (m_focus_log.empty() || t < m_focus_log.front().first) {
    return std::nullopt;
  }
  for (std::size_t i = 1; i < m_focus_log.size(); ++i) {
    const auto& [t1, f1] = m_focus_log[i];
    if (t <= t1) {
      const auto& [t0, f0] = m_focus_log[i - 1];
      const double span = toSeconds(t1 - t0);
      return span > 0.0 ? f0 + (f1 - f0) * toSeconds(t - t0) / span : f1;
    }
  }
  return std::nullopt;  // after the last reading: wait for the next tick
}

AutofocusTask::Peak AutofocusTask::analyse() const {
  Peak p;
  if (m_samples.size() < 5) {
    return p;
  }
  std::vector<std::pair<double, double>> v = m_samples;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  const auto [m, lo] = peakAndFloor(v);
  const double top = v[m].second;
  p.top = top;
  // The noise of a sample: the robust spread of the second differences along the focus (a smooth
  // curve has almost none; samples of the two legs at nearly the same focus differ by noise).
  std::vector<double> d2;
  for (std::size_t i = 1; i + 1 < n; ++i) {
    d2.push_back(std::abs(v[i + 1].second - 2.0 * v[i].second + v[i - 1].second));
  }
  std::nth_element(d2.begin(), d2.begin() + static_cast<long>(d2.size() / 2), d2.end());
  const double sigma = std::max(1.4826 * d2[d2.size() / 2] / std::sqrt(6.0), 1e-12 * std::abs(top));
  p.prominence = (top - lo) / sigma;
  // The noise from at least ten second differences: from fewer, one lucky median makes a flat top
  // look like a peak (0.75x: seven samples on a top flat to the noise passed as bracketed).
  p.prominent = n >= kMinSamples && p.prominence >= m_config.min_prominence;
  double low_l = top;
  double low_r = top;
  for (std::size_t i = 0; i < n; ++i) {
    (i < m ? low_l : low_r) = std::min(i < m ? low_l : low_r, v[i].second);
  }
  const double half = lo + 0.5 * (top - lo);
  p.bracketed = m > 0 && m + 1 < n && low_l <= half && low_r <= half;
  p.low_flank = m > 0 && low_l <= half;
  p.high_flank = m + 1 < n && low_r <= half;
  // A flank that does not fall to half is complete when the samples reach the range's end on that
  // side: nothing more of it is to be had (a peak broad against the range, or near an end of it).
  // (The leg ends there and a frame exposed after the arrival is measured.)
  const double tol =
      std::min(0.25 * m_config.resolution_um, 0.01 * (m_config.max_um - m_config.min_um));
  const bool left = low_l <= half || (m > 0 && v.front().first <= m_config.min_um + tol);
  const bool right = low_r <= half || (m + 1 < n && v.back().first >= m_config.max_um - tol);
  p.complete = p.bracketed || ((low_l <= half || low_r <= half) && left && right);
  // A peak broad against the range (low zoom: the measure varies by under half its top over the
  // range, the top flat to the noise over hundreds of um) rarely falls to half within it: it is
  // complete once both flanks, or one flank and the range's end, have fallen clearly below the
  // top (kBroadFall times the noise), and is then centred by its shape (centreOfSymmetry). The
  // sweep then stops near the symmetric point instead of running on to the range's ends (0.75x:
  // 5.1 s with three legs).
  // The noise along the sweep: second differences of consecutive frames on one leg (equally
  // spaced at the drive's speed). Sorted by focus across legs the differences also hold the
  // legs' offset at one focus (the backlight's flicker between the passes: 0.013 against 0.0045
  // at 0.75x), which is right for the prominence (a slow drift is not a peak) but made a broad
  // flank's 10-sigma fall take 1000 um.
  {
    std::vector<double> e;
    for (std::size_t i = 1; i + 1 < m_samples.size(); ++i) {
      const double a = m_samples[i].first - m_samples[i - 1].first;
      const double b = m_samples[i + 1].first - m_samples[i].first;
      if (a * b > 0.0 && std::abs(a - b) <= 0.25 * std::max(std::abs(a), std::abs(b))) {
        e.push_back(std::abs(m_samples[i + 1].second - 2.0 * m_samples[i].second +
                             m_samples[i - 1].second));
      }
    }
    if (e.size() >= 4) {
      std::nth_element(e.begin(), e.begin() + static_cast<long>(e.size() / 2), e.end());
      p.sigma = std::max(1.4826 * e[e.size() / 2] / std::sqrt(6.0), 1e-12 * std::abs(top));
    }
  }
  if (p.sigma > 0.0) {
    // The prominence against the noise along the sweep (an empty field: 4.4 at 1x and 11.25x; the
    // noise across the legs gave 4.1 there, and held a 0.75x peak to 12 of it until the sweep had
    // gone 1000 um past the focus).
    p.prominence = (top - lo) / p.sigma;
    p.prominent = n >= kMinSamples && p.prominence >= m_config.min_prominence;
  }
  p.broad_rise = top > 0.0 && top - lo < 0.5 * top;
  if (p.broad_rise) {
    // Judged on the samples smoothed over five neighbours in focus (the extremes of raw samples
    // stand ~2.5 sigma out each: a flat top's noise passed for falls to half of a small rise).
    p.complete = false;
    p.bracketed = false;
    if (p.sigma > 0.0 && n >= 5) {
      std::vector<double> sm(n);
      for (std::size_t i = 0; i < n; ++i) {
        const std::size_t a = i < 2 ? 0 : i - 2, b = std::min(n - 1, i + 2);
        double sum = 0.0;
        for (std::size_t j = a; j <= b; ++j) {
          sum += v[j].second;
        }
        sm[i] = sum / static_cast<double>(b - a + 1);
      }
      const std::size_t ms =
          static_cast<std::size_t>(std::max_element(sm.begin(), sm.end()) - sm.begin());
      const double fall = sm[ms] - kBroadFall * p.sigma;
      const double sl = *std::min_element(sm.begin(), sm.begin() + static_cast<long>(ms) + 1);
      const double sr = *std::min_element(sm.begin() + static_cast<long>(ms), sm.end());
      const bool at_min = v.front().first <= m_config.min_um + tol;
      const bool at_max = v.back().first >= m_config.max_um - tol;
      p.bracketed = sl <= fall && sr <= fall;
      // With one side swept to the range's end, the other flank needs only half the fall: the
      // top runs into the end, and the fit has the end's samples (0.75x, the focus 500-600 um
      // from the start on the first leg's way: 0.07 depths of field from that leg alone, where
      // the sweep back to the far flank's 10-sigma fall and the move back cost 1.6 s).
      const double fall_end = sm[ms] - 0.5 * kBroadFall * p.sigma;
      p.complete = p.bracketed || (at_max && sl <= fall_end) || (at_min && sr <= fall_end);
    }
  }
  // Level crossings on the two flanks (the outermost), between the higher flank's foot and
  // the top.
  const double base = std::max(low_l, low_r);
  // The outermost crossing on each side: from the end inward, the first sample at the level and
  // the one outside it. (From the peak outward, a noise dip on a flat top passed for the flank:
  // a half width of 32 um on a 0.75x peak some 500 um wide, refined by pairs on the noise.)
  const auto crossing = [&](double level, int dir) -> std::optional<double> {
    const long mm = static_cast<long>(m);
    long i = dir < 0 ? 0 : static_cast<long>(n) - 1;
    for (; dir < 0 ? i < mm : i > mm; i -= dir) {
      if (v[static_cast<std::size_t>(i)].second >= level) {
        break;
      }
    }
    if (i == (dir < 0 ? 0L : static_cast<long>(n) - 1) &&
        v[static_cast<std::size_t>(i)].second >= level) {
      return std::nullopt;  // the flank does not fall to the level within the samples
    }
    const auto& b = v[static_cast<std::size_t>(i)];        // at or above the level
    const auto& a = v[static_cast<std::size_t>(i + dir)];  // below it, outside
    const double dv = b.second - a.second;
    return dv > 0.0 ? a.first + (level - a.second) / dv * (b.first - a.first) : a.first;
  };
  double sum = 0.0;
  int levels = 0;
  for (double f : {0.5, 0.6, 0.7, 0.8}) {
    const double level = base + f * (top - base);
    auto l = crossing(level, -1);
    auto r = crossing(level, 1);
    if (l && r) {
      sum += 0.5 * (*l + *r);
      ++levels;
    }
  }
  p.centre = levels > 0 ? sum / levels : v[m].first;
  const auto l4 = crossing(base + 0.4 * (top - base), -1);
  const auto r4 = crossing(base + 0.4 * (top - base), 1);
  const auto l6 = crossing(base + 0.6 * (top - base), -1);
  const auto r6 = crossing(base + 0.6 * (top - base), 1);
  const auto l8 = crossing(base + 0.8 * (top - base), -1);
  const auto r8 = crossing(base + 0.8 * (top - base), 1);
  if (l6 && r6) {
    p.half_width = 0.5 * (*r6 - *l6);
  }
  if (l4 && r4 && l8 && r8 && *l8 > *l4 && *r4 > *r8) {
    // The flanks' mean slope between 40 and 80 % of the rise.
    p.slope = 0.5 * (0.4 * (top - base) / (*l8 - *l4) + 0.4 * (top - base) / (*r4 - *r8));
  }
  return p;
}

bool AutofocusTask::fallingFromStart() const {
  // The last four samples each below the one before, the last under 80 % of the first sample
  // (the one nearest the start): a fall far beyond the measure's noise.
  const std::size_t n = m_samples.size();
  if (n < 4) {
    return false;
  }
  for (std::size_t i = n - 3; i < n; ++i) {
    if (!(m_samples[i].second < m_samples[i - 1].second)) {
      return false;
    }
  }
  const double first = m_samples.front().second;
  if (first > 0.0 && m_samples.back().second < 0.8 * first &&
      std::all_of(m_samples.begin(), m_samples.end(),
                  [&](const auto& x) { return x.second <= first; })) {
    return true;
  }
  // On a broad peak (low zoom) the measure falls by a few percent over the range: a fall of
  // kBroadFall times the noise (m_peak.sigma, from seven samples or more) from the start, the last
  // three samples all well below it and none above it by more than the noise (0.75x: the 80 %
  // rule turned only after 600 um).
  if (n < 7 || !(m_peak.sigma > 0.0)) {
    return false;
  }
  // The start's level and every later one as means of three frames (a single frame's noise on a
  // flat top passed for a rise and kept the first leg running to the range's end).
  const double sigma = m_peak.sigma;
  const auto mean3 = [&](std::size_t i) {
    return (m_samples[i].second + m_samples[i + 1].second + m_samples[i + 2].second) / 3.0;
  };
  const double start = mean3(0);
  double last = -std::numeric_limits<double>::infinity();
  for (std::size_t i = n - 3; i < n; ++i) {
    last = std::max(last, m_samples[i].second);
  }
  for (std::size_t i = 0; i + 3 <= n; ++i) {
    if (mean3(i) > start + 3.0 * sigma) {
      return false;  // it rose on the way: the peak is ahead or passed
    }
  }
  return last <= start - 0.5 * kBroadFall * sigma && mean3(n - 3) <= start - kBroadFall * sigma;
}

TaskStep AutofocusTask::succeed(TaskStep s, double t_s, double best, double value,
                                int evaluations) {
  m_phase = Phase::Done;
  s.phase = TaskPhase::Succeeded;
  s.progress = 1.0;
  m_result = {{"best_focus_um", best},
              {"best_value", value},
              {"evaluations", evaluations},
              {"planned_evaluations", m_planned},
              {"coarse_scan_points", m_scan.size()},
              {"measure", measureName(m_config.measure)},
              {"method", m_config.sweep ? "sweep" : "fibonacci"},
              {"camera", m_config.camera},
              {"time_s", t_s}};
  if (m_search) {
    m_result["error_bound_um"] = m_search->stepSize();
  }
  recordMeasurements();
  s.message = "in focus at " + formatNumber(std::round(best * 10) / 10) + " um";
  return s;
}

TaskStep AutofocusTask::sweepStep(const TaskContext& ctx, TaskStep s, double t_s) {
  const double f_now = ctx.optics->focus_um;
  m_focus_log.emplace_back(ctx.now, f_now);
  // Two seconds of readings: more than a frame's latency.
  while (m_focus_log.size() > 2 && ctx.now - m_focus_log[1].first > fromSeconds(2.0)) {
    m_focus_log.erase(m_focus_log.begin());
  }
  const double tolerance = 0.25 * m_config.resolution_um;
  auto it = ctx.frames.find(m_config.camera);
  const FramePtr frame = it == ctx.frames.end() ? nullptr : it->second;
  const auto measure = [&](const Frame& f) {
    return vision::focusMeasure(f.image, m_config.measure, m_roi);
  };

  // Commands the current leg (in the tick that decided it: a tick's wait is 33 um the wrong way
  // and back at 1000 um/s and 30 Hz).
  const auto commandLeg = [&](TaskStep& st) {
    st.focus_um = m_legs[m_leg];
    m_commanded = true;
    event(ctx, "leg " + std::to_string(m_leg) + " to " + formatNumber(std::round(m_legs[m_leg])));
    m_arrived.reset();
    st.message = "sweeping the focus to " + formatNumber(std::round(m_legs[m_leg])) + " um";
  };
  if (m_phase == Phase::Sweep) {
    if (!m_commanded) {
      commandLeg(s);
      return s;
    }
    if (frame && frame->timestamp > m_last_frame) {
      if (auto z = focusAt(frame->timestamp)) {
        m_last_frame = frame->timestamp;
        auto v = measure(*frame);
        if (!v) {
          return fail(s, "measure at " + formatNumber(*z) + " um: " + v.error().message());
        }
        m_samples.emplace_back(*z, *v);
        m_peak = analyse();
      }
    }
    const bool at_end = !ctx.optics->focus_moving && std::abs(f_now - m_legs[m_leg]) <= tolerance;
    if (at_end && !m_arrived) {
      m_arrived = ctx.now;
    }
    // The leg is done once a frame exposed after the arrival has been measured (the samples reach
    // the range's end, which may complete a peak running into it); a leg with more to come and no
    // peak in sight turns on the arrival, and the frames still in flight are measured on the way
    // back at their own positions (a turn in the flat tail costs no frame wait).
    const bool last_leg = m_returning || m_leg + 1 >= m_legs.size();
    const bool leg_done =
        m_arrived &&
        ((!last_leg && !m_peak.prominent) ||
         (frame && frame->timestamp - fromSeconds(0.5e-6 * frame->exposure_us) >= *m_arrived &&
          m_last_frame == frame->timestamp));
    if (m_returning) {
      // The return through a narrow peak: every frame on the way, then the centre from both
      // passes (their lags, of opposite sign, cancel in the crossings' midpoints).
      if (!leg_done) {
        s.message = "sweeping back through the peak";
        return s;
      }
      m_returning = false;
      const Peak again = analyse();
      if (again.bracketed && again.prominent) {
        m_peak = again;
      }
      m_target_um = std::clamp(m_peak.centre, m_config.min_um, m_config.max_um);
      m_commanded = false;
      m_arrived.reset();
      m_phase = Phase::Final;
      event(ctx, "back through the peak: " + formatNumber(std::round(m_target_um * 10) / 10));
      return s;
    }
    const bool found = m_peak.complete && m_peak.prominent;
    // The peak passed on the first leg, its far flank swept to half but not its near one (the
    // focus near the start): the near flank lies behind, so turn rather than run to the end.
    // Only for a peak under a tenth of the range wide: on a broader top (0.75x, 1x) the noise
    // makes such a fall (at 0.75x it turned on one and erred by 0.15 depths of field).
    const bool down = !m_samples.empty() && m_legs[0] < m_samples.front().first;
    const bool passed =
        m_peak.prominent && !m_peak.broad_rise && m_peak.half_width > 0.0 &&
        m_peak.half_width <= (m_config.max_um - m_config.min_um) / 10.0 &&
        (down ? m_peak.low_flank && !m_peak.high_flank : m_peak.high_flank && !m_peak.low_flank);
    if (!found && m_leg == 0 && !m_reversed && (passed || fallingFromStart())) {
      // The measure falls steadily from the start: the peak lies behind. Turn now (and come back
      // to this end last, should that be wrong).
      m_legs.push_back(m_legs[0]);
      m_leg = 1;
      m_reversed = true;
      event(ctx, passed ? "turn: the peak is passed" : "turn: the measure falls");
      commandLeg(s);
      s.message = "the measure falls this way: turning";
      return s;
    }
    s.progress = std::min(0.9, 0.9 * (static_cast<double>(m_leg) + (leg_done ? 1.0 : 0.5)) /
                                   static_cast<double>(m_legs.size()));
    if (!found && !leg_done) {
      s.message = "sweeping: " + std::to_string(m_samples.size()) + " frames measured";
      return s;
    }
    if (!found) {
      event(ctx, "leg " + std::to_string(m_leg) + " done");
      ++m_leg;
      // After a turn the way not taken is where the measure fell: it is swept last only when the
      // rest of the range held no peak (the turn was wrong).
      const bool turned_and_found = m_reversed && m_leg == 2 && m_peak.prominent;
      if (m_leg < m_legs.size() && !turned_and_found) {
        commandLeg(s);
        s.message = "sweep leg " + std::to_string(m_leg) + " done, no peak yet";
        return s;
      }
      if (!m_peak.prominent) {
        return fail(s, "no focus peak in [" + formatNumber(m_config.min_um) + ", " +
                           formatNumber(m_config.max_um) + "] um: the measure rose by only " +
                           formatNumber(std::round(m_peak.prominence * 10) / 10) +
                           " times its noise over the sweep (at least " +
                           formatNumber(m_config.min_prominence) +
                           " needed); is there anything in the window to focus on?");
      }
      // A peak that does not fall to half on both sides within the range (low zoom: the range is
      // under a few depths of field): its flanks' crossings as far as they go.
    }
    // The peak: refine it on its flanks, or go there. The pairs travel about four half widths
    // each: worth it for a narrow peak (high zoom, where the sweep's frames are few on its
    // flanks), not for one a good part of the range wide, which is centred by its shape instead.
    const bool broad =
        m_peak.broad_rise || m_peak.half_width > (m_config.max_um - m_config.min_um) / 20.0;
    {
      std::vector<std::pair<double, double>> v = m_samples;
      std::sort(v.begin(), v.end());
      if (!m_peak.bracketed || broad) {
        // The fit on the samples above 30 % of the rise (the far tail's shape is not the top's:
        // 0.75x from the worst starts, 0.093 depths of field at worst against 0.102 on every
        // sample, ten starts; 0.039 against 0.058 over ten random ones), unless too few are.
        double lo_v = v.front().second, top_v = v.front().second;
        for (const auto& x : v) {
          lo_v = std::min(lo_v, x.second);
          top_v = std::max(top_v, x.second);
        }
        std::vector<std::pair<double, double>> upper;
        for (const auto& x : v) {
          if (x.second >= lo_v + 0.3 * (top_v - lo_v)) {
            upper.push_back(x);
          }
        }
        if (auto c = centreOfSymmetry(upper.size() >= kMinSamples ? upper : v)) {
          m_peak.centre = *c;
        }
      } else if (auto c = centreByLogLevels(v)) {
        m_peak.centre = *c;  // a narrow peak: its flanks' twin levels
      }
    }
    event(ctx, std::string(m_peak.bracketed ? "peak bracketed" : "peak not bracketed") + " at " +
                   formatNumber(std::round(m_peak.centre * 10) / 10) + ", half width " +
                   formatNumber(std::round(m_peak.half_width * 10) / 10));
    m_target_um = std::clamp(m_peak.centre, m_config.min_um, m_config.max_um);
    m_commanded = false;
    m_arrived.reset();
    // The pairs only where the sweep's frames are few on the flanks: a half width under two of
    // their spacings (8x and up at 1000 um/s and 30 Hz). Above, the crossings hold a tenth of the
    // depth of field (4x: 0.031 without the pairs, 0.028 with two) and the pairs cost ~1 s.
    std::vector<double> gaps;
    for (std::size_t i = 1; i < m_samples.size(); ++i) {
      gaps.push_back(std::abs(m_samples[i].first - m_samples[i - 1].first));
    }
    std::nth_element(gaps.begin(), gaps.begin() + static_cast<long>(gaps.size() / 2), gaps.end());
    const bool narrow = !broad && !gaps.empty() && m_peak.half_width <= 2.0 * gaps[gaps.size() / 2];
    const bool refine = m_peak.bracketed && narrow && m_peak.half_width > 0.0;
    if (refine && m_config.refine_by_return) {
      // Back through the peak at the drive's speed to three half widths beyond it on the other
      // side, measuring every frame, instead of the still pairs.
      const double side = f_now >= m_target_um ? -1.0 : 1.0;
      m_legs.push_back(std::clamp(m_target_um + side * 3.0 * m_peak.half_width, m_config.min_um,
                                  m_config.max_um));
      m_leg = m_legs.size() - 1;
      m_returning = true;
      return s;
    }
    m_phase =
        (m_config.refine_pairs > 0 && refine && m_peak.slope > 0.0) ? Phase::Refine : Phase::Final;
    // The first pair begins on the flank the drive is nearer (it has just swept past the peak), and
    // each later one on the flank where the one before ended: the least travel.
    m_pair_side = f_now >= m_target_um ? 1 : -1;
    m_pair_measured = 0;
    // On to the first pair or the final move in this tick.
  }

  // Refine (still measurements on the flanks) or Final (the move to the result).
  const double w = m_peak.half_width;
  const double goal = m_phase == Phase::Final ? m_target_um
                                              : std::clamp(m_target_um + m_pair_side * w,
                                                           m_config.min_um, m_config.max_um);
  if (!m_commanded) {
    s.focus_um = goal;
    m_commanded = true;
    m_arrived.reset();
    event(ctx, m_phase == Phase::Final ? "final move" : "pair move");
    s.message = m_phase == Phase::Final
                    ? "focus to " + formatNumber(std::round(goal * 10) / 10) + " um"
                    : "refining on the flanks";
    return s;
  }
  const bool there = !ctx.optics->focus_moving && std::abs(f_now - goal) <= tolerance;
  if (!there) {
    return s;
  }
  if (!m_arrived) {
    m_arrived = ctx.now;
  }
  if (m_phase == Phase::Final) {
    event(ctx, "done");
    return succeed(s, t_s, m_target_um, m_peak.top, static_cast<int>(m_samples.size()));
  }
  if (!frame || frame->timestamp - fromSeconds(0.5e-6 * frame->exposure_us) < *m_arrived) {
    return s;  // a frame exposed here
  }
  auto v = measure(*frame);
  if (!v) {
    return fail(s, "measure at " + formatNumber(goal) + " um: " + v.error().message());
  }
  m_commanded = false;
  event(ctx, "pair measured");
  m_samples.emplace_back(goal, *v);  // in the history (the peak's analysis is done)
  m_pair_value[m_pair_side > 0 ? 1 : 0] = *v;
  if (++m_pair_measured < 2) {
    m_pair_side = -m_pair_side;
    return s;
  }
  m_pair_measured = 0;  // the next pair begins on this flank
  // f(c + w) - f(c - w) = -2 slope (c - c*) near the focus c*: one secant step, at most w / 2.
  const double e = (m_pair_value[1] - m_pair_value[0]) / (2.0 * m_peak.slope);
  m_target_um =
      std::clamp(m_target_um + std::clamp(e, -0.5 * w, 0.5 * w), m_config.min_um, m_config.max_um);
  ++m_pairs_done;
  if (m_pairs_done >= m_config.refine_pairs) {
    m_phase = Phase::Final;
  }
  s.message = "refined to " + formatNumber(std::round(m_target_um * 10) / 10) + " um";
  return s;
}

nlohmann::json AutofocusTask::result() const {
  return m_result;
}

}  // namespace umanip
