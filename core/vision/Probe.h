// SPDX-License-Identifier: GPL-3.0-or-later
// End-effector features (thesis 3.1.1, "End Effector Detection").
//  - Top view: the probe is a dark strip with two parallel edges of known slope (known from the
//    home position). Canny edges whose gradient is normal to the known axis are split by gradient
//    sign into the two sides, each side's edge points are moved to sub-pixel along the gradient
//    (parabola through the gradient magnitude), the two lines are fitted jointly (common
//    direction, two offsets; total least squares with iterative 3-sigma outlier rejection). The
//    first half-level crossing along the mid-line gives the end's position; the end's outline is
//    then sampled by half-level crossings on rays cast from inside the body (local probe and
//    background levels), only the run continuous with the mid-line ray is kept (a sphere or speck
//    touching the probe breaks the run), and its straight pieces are fitted with robust lines:
//    one line across the axis = a flat end (tip = its crossing with the mid-line, the thesis's
//    rule), one slanted line = a chisel (tip = where it meets the side edge), two lines = a point
//    (tip = their intersection; the simulator's end: a symmetric point whose one side is nearly
//    horizontal in the image). The end must join the body: where its fitted outline meets each
//    side edge is where that straight edge stops (up to the blur at the corner); an end that lies
//    on something dark and larger (a gripper jaw) merges with it, the outline found is the other
//    object's, and the tip is refused as hidden rather than put on the jaw's far edge (issue 17:
//    8.8-30.5 px at 1x). The tip is the apex of the SILHOUETTE: for a probe of some
//    thickness in a slightly tilted camera that is the tip of the face nearer the camera
//    (simulator, zoom 4: 0.17 px from the lower face's tip).
//  - Side view: template matching with the zero-mean normalized cross-correlation
//    (TM_CCOEFF_NORMED; the thesis's (3.1) is wrong, DESIGN.md errata), the template cut at the
//    home position with the tip marked in it, the integer peak refined to sub-pixel by maximising
//    the same score over continuous shifts (Gauss-Newton on a bicubic interpolant of both images
//    smoothed by 1 px). Not a quadratic through the 3x3 scores: the side-view probe is a thin bar,
//    its score a narrow ridge along the axis, and such a fit errs by up to 1.2 px along it.
// Free functions, reentrant; any thread.
#pragma once

#include <opencv2/core/mat.hpp>

#include "devices/api/Status.h"

namespace umanip::vision {

struct ProbeTopParams {
  /// Direction of the probe axis in the image, from the holder towards the tip (rad; u right,
  /// v down, so 0 points right and +pi/2 points down).
  double axis_angle_rad = 0.0;
  /// Edge pixels whose edge direction is within this of the axis are kept.
  double angle_tolerance_rad = 0.07;
  /// Accepted distance between the two parallel edges (the probe's width in the image).
  double min_width_px = 3.0;
  double max_width_px = 200.0;
  double canny_low = 20.0;
  double canny_high = 60.0;
  double smoothing_sigma_px = 1.0;
};

struct ProbeTip {
  double u_px = 0.0;
  double v_px = 0.0;
  double axis_angle_rad = 0.0;  ///< fitted direction of the two edges (towards the tip)
  double width_px = 0.0;        ///< fitted distance between the edges
  int edge_points = 0;          ///< inliers of the two-line fit
};

/// The probe tip in a top-view image, searched in `roi` (empty: the whole image). Errors: bad
/// image or ROI, all-black/saturated, no pair of parallel edges of the known slope and an
/// accepted width, no tip (the edges run out of the ROI), or a hidden tip (NotSupported: the end
/// merges with something dark, such as a gripper jaw).
Expected<ProbeTip> detectProbeTipTop(const cv::Mat& image, const ProbeTopParams& params,
                                     const cv::Rect& roi = {});

/// A side-view probe template: the patch cut from the home image and the tip inside it.
struct ProbeTemplate {
  cv::Mat patch;          ///< CV_8UC1, owned copy
  double tip_u_px = 0.0;  ///< tip position relative to the patch's top-left pixel
  double tip_v_px = 0.0;
};

/// Cuts the template `patch` from `home_image` (where the tip is at (tip_u_px, tip_v_px) in
/// image coordinates). Errors: bad image, patch not inside it or smaller than 8x8, a flat patch.
Expected<ProbeTemplate> makeProbeTemplate(const cv::Mat& home_image, const cv::Rect& patch,
                                          double tip_u_px, double tip_v_px);

struct TemplateMatch {
  double tip_u_px = 0.0;  ///< the template's tip at the refined best match, image coordinates
  double tip_v_px = 0.0;
  double score = 0.0;  ///< TM_CCOEFF_NORMED peak in [-1, 1]
};

/// Best match of `tmpl` within `search_roi` (empty: whole image). Errors: bad image or ROI, a
/// template larger than the search region, or a peak score below `min_score` (not found).
Expected<TemplateMatch> matchProbeTemplate(const cv::Mat& image, const ProbeTemplate& tmpl,
                                           const cv::Rect& search_roi = {}, double min_score = 0.6);

}  // namespace umanip::vision
