// SPDX-License-Identifier: GPL-3.0-or-later
// Finding the probe in a top-view image without knowing where it is or which way it points (the
// start of a session: nothing but the image). The top-view tip detector (Probe.h) needs the probe's
// direction; this scans the directions, keeps the one whose two parallel edges gather the most edge
// points, refines it on the full image, and picks the end with the dark probe behind it and the
// bright background ahead of it (the two edges alone do not say which way the probe points).
// The scan runs on an image reduced by `scale` (the direction needs no fine detail), a few
// directions per step(), so a caller that must keep a loop going (the engine at 30 Hz) spreads it
// over ticks, as FibonacciSearch spreads autofocus. A value type; any thread, one at a time.
#pragma once

#include <optional>

#include <opencv2/core/mat.hpp>

#include "core/vision/Probe.h"
#include "devices/api/Status.h"

namespace umanip::vision {

struct ProbeSearchOptions {
  int directions = 36;          ///< over the full turn
  int directions_per_step = 9;  ///< of the scan, per step()
  int scale = 0;                ///< image reduction for the scan; 0: 2 for images wider than 800 px
  ProbeTopParams detector;      ///< axis_angle_rad and angle_tolerance_rad are set by the search
  double refined_tolerance_rad = 0.06;  ///< the tolerance of the result's params
};

struct ProbeFound {
  ProbeTopParams params;  ///< the detector's parameters for this probe (direction included)
  ProbeTip tip;           ///< the tip in the searched image
};

class ProbeSearch {
 public:
  /// Refuses a bad image or options (InvalidArgument). The image is kept (a shallow cv::Mat copy
  /// of an immutable frame is enough).
  static Expected<ProbeSearch> create(const cv::Mat& image, ProbeSearchOptions options = {});

  /// One step of the search; true once done (then result() holds the outcome).
  bool step();
  bool done() const noexcept { return m_done; }
  /// The probe, or why it was not found (NotSupported: no probe in the image).
  const Expected<ProbeFound>& result() const noexcept { return m_result; }
  double fractionDone() const noexcept;

 private:
  ProbeSearch() = default;
  void finish();

  cv::Mat m_image;
  cv::Mat m_small;
  ProbeSearchOptions m_opt;
  int m_next = 0;
  int m_best_points = 0;
  std::optional<double> m_best_angle_rad;
  bool m_done = false;
  Expected<ProbeFound> m_result{makeError(ErrorCode::InvalidState, "probe search not done")};
};

}  // namespace umanip::vision
