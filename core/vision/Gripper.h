// SPDX-License-Identifier: GPL-3.0-or-later
// The gripper-opening centre in the top view (the feature servoed in thesis 5.1.1): the point
// midway between the tips of the two jaws, on the mid-line of the opening.
//
// Method. The jaws are two dark bars along a known image direction (from the holder towards the
// tips, as for the probe) with a bright gap, the opening, between them. Scan lines across the
// axis, 1 px apart, are sampled on the smoothed image; on each, the dark runs (below 90 % of the
// background, as for the spheres) are found, and a bright gap of an accepted width between two
// dark runs at least a jaw wide gives two inner-edge points, located to sub-pixel at the half level
// between the run's darkest value and the background next to the edge (12 px into the gap: the
// backlight is not flat, and an image-wide level put the edges 0.03-0.06 px into the jaws). The
// pairs that agree with the most common mid-line (a sphere or speck in the gap makes other pairs)
// are kept and each inner edge is fitted with a robust line. Each jaw's end is then found by
// half-level crossings along the axis at a few depths inside the jaw (the background taken beyond
// the end); a line through them (the end face, possibly slanted; least-median-of-squares first, so
// that a sphere touching the end at some depths does not tilt it) meets the inner edge at the
// jaw's tip corner. The centre is the midpoint of the two corners. With level jaws
// (level_tips_tolerance_px), two ends that disagree mean a speck or sphere lengthens one of them:
// the shorter end is taken for both.
// Like the probe tip, this is the corner of the SILHOUETTE: jaws of some height seen by a slightly
// tilted camera show the bottom face's outline swept by the image of the jaw's height, so each
// outline edge moves outwards by a fraction of a pixel or not at all, and with a slanted end face
// the corner is neither the top face's nor the bottom face's (simulator, 4x: 0.23 px along the
// axis from the farther of the two; tests/sim/vision/VisionSimTest.cpp, jawSilhouetteCorner).
//
// Free function, reentrant; any thread.
#pragma once

#include <opencv2/core/mat.hpp>

#include "devices/api/Status.h"

namespace umanip::vision {

struct GripperTopParams {
  /// Direction of the jaws in the image, from the holder towards the tips (rad; u right, v down).
  double axis_angle_rad = 0.0;
  /// Accepted width of the opening between the inner edges.
  double min_opening_px = 5.0;
  double max_opening_px = 400.0;
  /// A dark run narrower than this (and not cut by the ROI) is not a jaw.
  double min_jaw_width_px = 4.0;
  double smoothing_sigma_px = 1.0;
  /// Mirror-image jaws: when the two jaw ends differ along the axis by more than this, something
  /// touches the longer one and the shorter end is used for both (0: jaws not level, no check).
  double level_tips_tolerance_px = 1.0;
};

struct GripperCentre {
  double u_px = 0.0;  ///< midpoint of the two jaw-tip corners
  double v_px = 0.0;
  double opening_px = 0.0;  ///< distance between the fitted inner edges at the tips
  double tip1_u_px = 0.0;   ///< inner tip corner of the jaw on the -normal side
  double tip1_v_px = 0.0;
  double tip2_u_px = 0.0;  ///< inner tip corner of the jaw on the +normal side
  double tip2_v_px = 0.0;
  int edge_points = 0;  ///< inner-edge points kept by the two line fits
  /// Fitted direction of the two inner edges (their mean), towards the tips: what a search that
  /// knows the direction only roughly refines it with (the given axis plus the edges' slope).
  double axis_angle_rad = 0.0;
};

/// The gripper-opening centre in `roi` of a top-view image (empty ROI: the whole image). Errors:
/// bad image or ROI, all-black/saturated/flat image, bad parameters, no pair of jaws with an
/// accepted opening, or jaw tips that are not inside the ROI.
Expected<GripperCentre> detectGripperCentreTop(const cv::Mat& image, const GripperTopParams& params,
                                               const cv::Rect& roi = {});

}  // namespace umanip::vision
