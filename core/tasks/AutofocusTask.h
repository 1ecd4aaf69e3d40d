// SPDX-License-Identifier: GPL-3.0-or-later
// The autofocus task (thesis 3.1.4): a Fibonacci search over the focus drive for the maximum of a
// focus measure (normalized variance by default, the thesis's choice) on a region of one camera.
// Per probe: command the drive, wait until it has arrived, wait for a frame whose exposure began
// after the arrival, measure. Optionally a coarse scan first (coarse_step_um). When the search is
// done the drive goes to the best position and the task succeeds once it is there. The result holds
// the best focus, the measure there, the number of evaluations, the search's error bound and every
// (focus, measure) pair. Fails (with the reason) on a bad config, a drive that refuses a target, no
// frames, a measure that cannot be taken (a black or saturated region), or a timeout. Engine thread
// only (a Task).
#pragma once

#include <optional>
#include <string>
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
  enum class Phase { Move, Measure, Final, Done };
  TaskStep fail(TaskStep s, const std::string& why);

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
};

}  // namespace umanip
