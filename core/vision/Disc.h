// SPDX-License-Identifier: GPL-3.0-or-later
// A large disc in an image: the chorion of an embryo, seen from the top or the side (a sphere's
// outline is a circle in both views). The chorion is a thin dark ring around clear perivitelline
// fluid; the yolk inside it is a darker disc that is not concentric with it, so the ring, not the
// darkest blob, gives the embryo's centre (thesis 5.2.3: the probe pushes along the line through
// the centre). The search: a Hough transform for circles (OpenCV's gradient method) on the image
// reduced to a few hundred pixels, with radii in the expected range (which keeps the yolk out),
// then the ring refined at full resolution along rays from that centre (the darkest point of the
// smoothed profile near the coarse radius, to a sub-pixel parabola) and a circle fitted to those
// points by least squares with outliers (the probe, the gripper's jaws, the glass crossing the
// ring) rejected at 3 robust sigmas. Free function; any thread.
#pragma once

#include <opencv2/core/mat.hpp>

#include "devices/api/Status.h"

namespace umanip::vision {

struct DiscOptions {
  double min_radius_px = 0.0;  ///< required: the expected radius range (> 0)
  double max_radius_px = 0.0;
  int rays = 360;                ///< rays of the refinement
  double search_fraction = 0.1;  ///< each ray searched within +- this fraction of the coarse radius
  double min_dip = 0.04;         ///< the ring's minimum below the ray's median, as a fraction
  double min_coverage = 0.35;    ///< fraction of the rays that must keep a ring point
  int coarse_size_px = 320;      ///< the Hough's image: its larger side reduced to this
};

struct DiscDetection {
  double u_px = 0.0;
  double v_px = 0.0;
  double radius_px = 0.0;
  int points = 0;         ///< ring points in the fit
  double rms_px = 0.0;    ///< their rms distance to the circle
  double sigma_px = 0.0;  ///< the centre's standard error (each coordinate), from the residuals
};

Status checkDiscOptions(const DiscOptions& o);

/// Finds the disc (Mono8 or Mono16). NotFound when no circle of that size is seen or too few rays
/// keep a ring point (named, with the counts).
Expected<DiscDetection> detectDisc(const cv::Mat& image, const DiscOptions& options);

}  // namespace umanip::vision
