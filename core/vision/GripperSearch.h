// SPDX-License-Identifier: GPL-3.0-or-later
// Finding the gripper in a top-view image without knowing where it is or which way its jaws point
// (the start of a session, as ProbeSearch does for the probe). The opening detector (Gripper.h)
// needs the jaws' direction:
//  1. A cheap test first: the jaws come from a holder outside the view, so two dark runs (below 90
//  %
//     of the background, each at least a jaw wide) with a bright gap of at least an opening between
//     them must cross a line just inside the image border; without them there is no gripper and
//     nothing else is done (the usual case when the gripper is elsewhere).
//  2. The directions over the full turn, a few per step() on an image reduced by `scale`, each by
//     the detector; the one whose opening gathers the most inner-edge points wins (the scan lines
//     of a wrong direction cross the opening obliquely and few agree on one mid-line). The detector
//     locates a jaw's end at four depths at least, from 2 sigma + 2 px to 0.6 of the jaw's width
//     inside it: jaws narrower than kMinScanJawPx in the reduced image go unseen, so the automatic
//     scale keeps detector.min_jaw_width_px at least that.
//  3. The direction refined on the full image in a window around the scan's opening, from the
//  fitted
//     inner edges (GripperCentre::axis_angle_rad), until it settles.
//  4. The jaws' inner edges must be seen over at least half an opening behind the tips, and the
//     jaws must run out of the image (dark along them to the border), which pairs of spheres, dust
//     or the probe's edges with a gap between do not; the direction's sense needs no test of
//     its own: turned around, the detector finds no ends (the jaws run out of the image).
// A value type; any thread, one at a time.
#pragma once

#include <optional>

#include <opencv2/core/mat.hpp>

#include "core/vision/Gripper.h"
#include "devices/api/Status.h"

namespace umanip::vision {

/// The narrowest jaw (px, in the scanned image) whose end the detector locates (see above).
inline constexpr double kMinScanJawPx = 12.0;

struct GripperSearchOptions {
  int directions = 36;  ///< over the full turn
  /// Of the scan, per step() (each a detection on the reduced image; then one refinement per step).
  int directions_per_step = 1;
  /// Image reduction for the scan; 0: the largest (at most 4) keeping detector.min_jaw_width_px at
  /// least kMinScanJawPx, and when that is 1, half size first and the full size only if the
  /// half-size scan finds nothing.
  int scale = 0;
  GripperTopParams detector;  ///< axis_angle_rad is set by the search
  int refine_iterations = 4;  ///< full-image refinements of the direction, at most
  /// The refinement's window: this many openings (of the scan's) around the scan's centre.
  double refine_roi_openings = 1.0;
};

struct GripperFound {
  GripperTopParams params;  ///< the detector's parameters for this gripper (direction included)
  GripperCentre centre;     ///< the opening in the searched image
};

class GripperSearch {
 public:
  /// Refuses a bad image or options (InvalidArgument naming the field and value). The image is
  /// kept (a shallow cv::Mat copy of an immutable frame is enough).
  static Expected<GripperSearch> create(const cv::Mat& image, GripperSearchOptions options = {});

  /// One step of the search; true once done (then result() holds the outcome).
  bool step();
  bool done() const noexcept { return m_done; }
  /// The gripper, or why it was not found (NotSupported: no gripper opening in the image).
  const Expected<GripperFound>& result() const noexcept { return m_result; }
  double fractionDone() const noexcept;
  /// The reduction the scan uses.
  int scale() const noexcept { return m_opt.scale; }

 private:
  GripperSearch() = default;
  void reduce();
  void startRefinement();
  void refineStep();
  Expected<GripperFound> verdict() const;
  void finish();

  cv::Mat m_image;
  cv::Mat m_small;
  GripperSearchOptions m_opt;
  int m_next = 0;
  bool m_fallback_full_size = false;
  int m_pass = 0;
  double m_background = 0.0;
  int m_best_points = 0;
  std::optional<GripperCentre> m_best;  ///< the scan's best, in the reduced image
  // The refinement: its window, the parameters of the next iteration, the last result.
  bool m_refining = false;
  int m_refine_it = 0;
  cv::Rect m_refine_roi;
  GripperTopParams m_refine_params;
  std::optional<GripperFound> m_found;
  bool m_done = false;
  Expected<GripperFound> m_result{makeError(ErrorCode::InvalidState, "gripper search not done")};
};

}  // namespace umanip::vision
