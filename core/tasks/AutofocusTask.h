// SPDX-License-Identifier: GPL-3.0-or-later
// The autofocus task (thesis 3.1.4): the focus drive position where a focus measure (normalized
// variance by default, the thesis's choice) on a region of one camera peaks. Two methods:
//  - SWEEP (default): the drive runs at its own speed to the nearer end of the range and then to
//    the other, and every frame is measured on the way, at the drive's position at the frame's
//    mid-exposure (interpolated between the engine's readings of the drive). The sweep stops as
//    soon as the measure has risen out of its tail to a peak (judged from 12 samples or more) and
//    fallen back below half of it on both sides, or on one side with the other flank running into
//    the range's end. On the first leg the drive turns at once when the measure falls steadily
//    from the start, or when a peak under a tenth of the range wide has been passed (its far flank
//    swept, the near one behind). A narrow peak is centred on the mean of the midpoints of the
//    outermost level crossings on its two flanks (levels at 50-80 % of the rise) and, when its
//    half width is under two frame spacings (the sweep's frames few on the flanks), refined by
//    pairs of still measurements on the two flanks (c - w, c + w, w the half width at 60 %, the
//    nearer flank first): the measure is symmetric about the focus, so the difference of the pair,
//    over the flanks' slope, is the centre's error (one secant step a pair). A peak broad against
//    the range, or not bracketed (low zoom), is centred by a Gaussian on a baseline fitted to
//    every sample. Time: at most the way to the nearer end and one traverse (the peak may lie
//    behind the start, where the measure is flat: high zoom) plus the pairs; less when the peak
//    comes first or the measure shows the way. A sweep with no peak standing out of the noise
//    (the measure's rise under min_prominence times the noise of its samples: an empty field)
//    fails with that reason. The result's sweep.events lists each leg, turn, pair and the final
//    move with its time and the drive's position.
//  - FIBONACCI: the thesis's search. Per probe: command the drive, wait until it has arrived, wait
//    for a frame whose exposure began after the arrival, measure. Optionally a coarse scan first
//    (coarse_step_um).
// When done the drive goes to the best position and the task succeeds once it is there. The
// result holds the best focus, the measure there, the number of evaluations (frames measured), the
// method and every (focus, measure) pair. Fails (with the reason) on a bad config, a drive that
// refuses a target, no frames, a measure that cannot be taken (a black or saturated region), no
// peak, or a timeout. Engine thread only (a Task).
#pragma once

#include <optional>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include <opencv2/core/types.hpp>

#include "core/engine/Task.h"
#include "core/vision/Autofocus.h"
#include "core/vision/Focus.h"

namespace umanip {

struct AutofocusConfig {
  std::string camera = "fine";
  cv::Rect roi;  ///< image px; empty: a 50 x 50 px window at the image centre (thesis 3.1.4)
  vision::FocusMeasure measure = vision::FocusMeasure::NormalizedVariance;
  double min_um = 0.0, max_um = 0.0;  ///< the search range (inside the drive's range)
  double resolution_um = 5.0;         ///< the search's error bound (thesis: 5 um steps)
  /// > 0: first a coarse scan of the range at this step (endpoints included), then the Fibonacci
  /// search between the best scan point's neighbours. Far from focus every measure is a flat,
  /// noisy tail, and a Fibonacci search's first comparisons there are decided by noise; a step of
  /// about ten depths of field keeps a scan point where the measure still rises. 0: the thesis's
  /// plain search over the whole range.
  double coarse_step_um = 0.0;
  double timeout_s = 60.0;
  /// The sweep (true) or the Fibonacci search (false); see the header.
  bool sweep = true;
  /// Sweep: the still measurement pairs that refine the peak's centre (0: the sweep's estimate);
  /// made only for a peak whose half width is under a twentieth of the range (their travel).
  /// (Off by default: the sweep's own frames centre a narrow peak by its flanks' twin levels,
  /// in the logarithm of the measure, within 0.04 depths of field at 8x and 11.25x; the two pairs
  /// cost 0.7 s.)
  int refine_pairs = 0;
  /// Sweep: refine a narrow peak by sweeping back through it (every frame measured) instead of
  /// the still pairs.
  bool refine_by_return = false;
  /// Sweep: the peak's rise above the measure's tail, in units of the noise of the samples, below
  /// which the field is taken as empty (nothing to focus on).
  double min_prominence = 12.0;
};

/// Checks the config on its own (range order, resolution, timeout); the drive's range is checked
/// when the task starts.
Status checkAutofocusConfig(const AutofocusConfig& c);

class AutofocusTask final : public Task {
 public:
  explicit AutofocusTask(AutofocusConfig config);
  std::string name() const override { return "autofocus"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) override;
  TaskStep step(const TaskContext& ctx) override;
  std::vector<std::string> stages() const override { return {}; }
  nlohmann::json result() const override;

 private:
  enum class Phase { Move, Measure, Final, Done, Sweep, Refine };
  TaskStep fail(TaskStep s, const std::string& why);
  /// The result's record of what was measured: every evaluation (the coarse scan, the search, the
  /// sweep's frames) in order, and the sweep's figures; on success and on failure alike.
  void recordMeasurements();
  TaskStep sweepStep(const TaskContext& ctx, TaskStep s, double t_s);
  TaskStep succeed(TaskStep s, double t_s, double best, double value, int evaluations);
  /// The drive's position at time t from the readings of the last ticks (nullopt before them).
  std::optional<double> focusAt(Timestamp t) const;
  /// The sweep's analysis of the samples: whether the peak is bracketed, its centre, half width.
  struct Peak {
    bool bracketed = false;  ///< both flanks fall to half of the rise within the samples
    bool complete = false;   ///< bracketed, or a flank not at half runs to the range's end
    bool low_flank = false, high_flank = false;  ///< that flank falls to half within the samples
    bool prominent = false;
    bool broad_rise = false;  ///< the measure varies by under half its top (low zoom)
    double centre = 0.0, half_width = 0.0, slope = 0.0, top = 0.0, prominence = 0.0;
    double sigma = 0.0;  ///< the noise of a sample
  };
  Peak analyse() const;
  /// Sweep, first leg: the measure falls steadily away from the start (the peak is behind).
  bool fallingFromStart() const;

  AutofocusConfig m_config;
  std::optional<vision::FibonacciSearch> m_search;  ///< after the scan, if any
  std::vector<double> m_scan_points;                ///< the coarse scan, in order
  std::vector<std::pair<double, double>> m_scan;    ///< (focus, measure) scanned so far
  int m_planned = 1;                                ///< scan points + search evaluations
  Phase m_phase = Phase::Move;
  double m_target_um = 0.0;
  bool m_commanded = false;
  Timestamp m_start{0};
  std::optional<Timestamp> m_arrived;
  cv::Rect m_roi;
  nlohmann::json m_result = nlohmann::json::object();
  // The sweep.
  std::vector<std::pair<Timestamp, double>> m_focus_log;  ///< (tick time, drive position)
  std::vector<std::pair<double, double>> m_samples;       ///< (focus at mid-exposure, measure)
  std::vector<double> m_legs;                             ///< sweep ends, in order
  std::size_t m_leg = 0;
  bool m_reversed = false;   ///< turned back on the first leg
  bool m_returning = false;  ///< sweeping back through a narrow peak (refine_by_return)
  Timestamp m_last_frame{0};
  Peak m_peak;
  int m_pairs_done = 0;
  int m_pair_side = 1;      ///< the flank measured next: -1 the low one (c - w), +1 the high one
  int m_pair_measured = 0;  ///< flanks of the current pair measured
  double m_pair_value[2] = {0.0, 0.0};  ///< the current pair's measures (low, high flank)
  /// The sweep's events (what, time since the start, drive position), in the result: where the
  /// time went.
  std::vector<std::tuple<std::string, double, double>> m_events;
  void event(const TaskContext& ctx, std::string what);
};

}  // namespace umanip
