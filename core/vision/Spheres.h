// SPDX-License-Identifier: GPL-3.0-or-later
// Backlit microsphere detection (thesis 3.1.1): smoothing, background level from the histogram,
// threshold at 90 % of it, contours in a two-level hierarchy (outline + bright lens-effect hole),
// single spheres kept by area and shape (clusters and dust rejected), then a sub-pixel circle.
//
// The background is a map, not one level: the region is cut into cells of at least 128 px and six
// of the largest radius, each cell's level is its histogram's mode (a cell whose level departs by
// more than 5 % from its neighbours' median takes that median), and the threshold is 90 % of the
// level interpolated between cell centres. On the simulated plant the vignetting darkens the
// frame's corners and edges by about 10 %, to the frame-wide threshold: it joined spheres there to
// the border (the benchmark's one missed isolated sphere). The reported background_level and
// threshold are the region's; each sphere's lens, depth and moment tests use the map's level.
//
// Cost on a 1024x768 frame (tests/bench): when the smallest accepted radius (expected radius
// times 1 - radius_tolerance, or min_radius_px) is 6 px or more and the region at least 256x256
// px, the candidates are searched at HALF
// RESOLUTION: 2x2 means, a [1 2 1] smoothing, the map, threshold and contours on a quarter of the
// pixels (the contour's area and centre scaled back); each candidate that passes the area and shape
// tests is then smoothed with the configured Gaussian on a patch around it (1.45 r + 3 px; the same
// values as the whole smoothed frame, within a gray level) where the sub-pixel fits below work.
// Smaller spheres, and small regions (tracking ROIs), are searched at full resolution on the
// smoothed region (the Gaussian truncated at 2 sigma). The histograms are sampled on a grid (every
// 2nd-4th row and column); everything after the contours works near each candidate only.
//
// Sub-pixel method (instead of the thesis's Hough transform, whose centre is good to ~0.4 px), two
// estimates cross-checked:
//  1. EDGE-POINT CIRCLE FIT. From the contour centroid, rays are cast every few degrees; along
//     each ray the smoothed image is sampled bilinearly and the outer edge (the strongest
//     dark-to-bright rise, rim to background) is located to sub-pixel by a parabola through the
//     derivative peak. A circle is fitted to the edge points (algebraic Kasa fit, then
//     Gauss-Newton on the geometric distance with 3-sigma outlier rejection). This first cast
//     only has to find the edge from the rough start: half the rays, 0.5 px steps (0.25 px for
//     radii under ~7 px). The rays are recast once from the refined centre, all of them, in a
//     narrower band at 0.25 px steps (0.5 px from 8 px radius: on the benchmark's 10.3 px spheres
//     the radius error against the truth is 0.08 px rms at 0.5 px, 0.12 px at 0.25 px); that fit
//     gives the RADIUS, and a centre robust to clutter.
//  2. INTENSITY MOMENTS. The centroid of (background - I) over a disc window of radius r + 3 on
//     the raw image, re-centred three times (signed weights, so background noise does not pull it
//     to the window centre). It uses every pixel of the disc and is several times less noisy than
//     the edge fit (synthetic tests: 0.01-0.04 px vs 0.04-0.1 px); it is the reported CENTRE
//     unless it disagrees with the edge fit by more than 0.35 px (something else in the window).
//
// Dust rejection after the fit (dust specks of sphere size pass the area and shape filters):
//  - RADIUS: with an expected radius, the fitted radius must lie within radius_tolerance of it
//    (+ 0.15 px); sphere diameters vary by about 1 %, dust sizes by a factor of ten.
//  - LENS EFFECT: a backlit polystyrene sphere focuses light into a bright centre, far above the
//    dark rim; dust is dark all over. When the sphere is resolved (radius >= min_lens_radius_px),
//    the mean radial profile of the smoothed image must rise from its minimum back towards the
//    background at the centre: (I(0) - I_min) / (background - I_min) >= min_lens_contrast
//    (simulator: spheres 0.5-1.1, dust below 0.1).
//  - UNRESOLVED spheres (smaller radius: the PSF fills the lens) all look alike, being the same
//    size and material under the same optics, while dust varies in darkness: with at least
//    min_consensus candidates in the region, those whose central depth (background - I_min) /
//    background departs from the median by more than depth_tolerance are rejected. With fewer
//    candidates (a tracking ROI) this test is skipped: small dust can then pass.
//
// Free functions, reentrant; any thread. detectSpheres keeps per-thread scratch buffers (about
// two bytes per pixel of the largest region seen by that thread, less at half resolution) instead
// of allocating per call.
#pragma once

#include <vector>

#include <opencv2/core/mat.hpp>

#include "devices/api/Status.h"

namespace umanip::vision {

struct SphereDetectorParams {
  /// A priori sphere radius in the image (diameter_um * M / pixel_um / 2); 0: use the range below.
  double expected_radius_px = 0.0;
  /// Without an expected radius: accepted radius range.
  double min_radius_px = 2.0;
  double max_radius_px = 80.0;
  /// Accepted contour area relative to pi * (expected_radius + 1)^2 (the 90 % contour lies about
  /// a pixel outside the blurred edge; a two-sphere cluster is at about 2).
  double min_area_ratio = 0.45;
  double max_area_ratio = 1.7;
  /// Shape: contour area / area of its minimum enclosing circle (1 for a disc, 0.5 for a pair).
  double min_fill_ratio = 0.72;
  /// Threshold = threshold_fraction * background level (thesis: 90 %).
  double threshold_fraction = 0.9;
  /// Background gray level; 0: found from the histogram (its mode, refined).
  double background_level = 0.0;
  /// Gaussian smoothing sigma before thresholding and edge sampling (0: none); the kernel is
  /// truncated at 2 sigma (5x5 for 1 px).
  double smoothing_sigma_px = 1.0;
  /// Refined circles whose RMS edge residual exceeds this are rejected as not round.
  double max_fit_rms_px = 0.9;
  /// With an expected radius: accepted |radius - expected| / expected (plus 0.15 px).
  double radius_tolerance = 0.1;
  /// Lens-effect test for spheres at least this large (0: never; see the header). On the default
  /// simulated plant (optics on) the lens spot of spheres of 4-5 px radius is blurred into the rim
  /// and 4.0 rejected most of them as dust (recall 0.01-0.4); from 6 px it stands out.
  double min_lens_radius_px = 6.0;
  double min_lens_contrast = 0.25;
  /// Depth-consensus test of unresolved spheres: minimum number of candidates, relative tolerance.
  int min_consensus = 5;
  /// (0.05 rejected a third of the spheres under 3 px on the default plant, whose uneven backlight
  /// and field curvature spread their depths; 0.1 keeps them, dust still apart.)
  double depth_tolerance = 0.1;
};

/// One single sphere. Image coordinates: u right, v down, pixel centres at integers.
struct Sphere {
  double u_px = 0.0;
  double v_px = 0.0;
  double radius_px = 0.0;
  double fit_rms_px = 0.0;     ///< RMS distance of the used edge points to the circle
  int edge_points = 0;         ///< edge points kept by the fit
  double lens_contrast = 0.0;  ///< (I(0) - I_min) / (background - I_min) of the radial profile
  double depth = 0.0;          ///< (background - I_min) / background
  /// The background level under the sphere (the map's, or the given one) that its tests used; a
  /// tracker gives it back as background_level to the sphere's ROI (the vignetted edges are
  /// darker than the frame's level).
  double background_level = 0.0;
};

struct SphereDetections {
  std::vector<Sphere> spheres;  ///< sorted by v, then u
  double background_level = 0.0;
  double threshold = 0.0;
  int rejected_small = 0;   ///< dust and specks below the area range
  int rejected_large = 0;   ///< clusters and large dust above it
  int rejected_shape = 0;   ///< area in range but not round (touching pairs, odd dust)
  int rejected_border = 0;  ///< cut by the image or ROI border
  int rejected_dust = 0;  ///< round and of sphere size, but no lens effect / wrong radius or depth
};

/// The smallest expected radius (px) the detector is good for, on the default simulated plant (its
/// optics on: field curvature, uneven backlight, flicker, vignetting). Measured over 6 scenes of
/// 20 spheres a size at zooms 0.75-3: recall 1.0 at 2.4-2.6 px, 0.96-0.98 at 1.9-2.1 px, 0.65-0.73
/// at 1.55 px and none at 1.2 px, where the ray fit no longer finds the sphere's edge.
/// With an expected radius below it, detectSpheres refuses (checkSphereRadiusFloor) instead of
/// returning a fraction of the spheres.
inline constexpr double kSphereRadiusFloorPx = 2.4;

/// OutOfRange, "spheres of R px radius are below the detector's floor of N px at this zoom", for
/// 0 < expected_radius_px < kSphereRadiusFloorPx; OK otherwise (0: the radius range is used).
Status checkSphereRadiusFloor(double expected_radius_px);

/// Background gray level of a CV_8UC1 region from its histogram: the mode of the (5-bin
/// smoothed) histogram, refined by the mean of the bins within +-6 levels of it. The region must
/// pass checkExposure (all-black / saturated / flat is an error).
Expected<double> backgroundLevel(const cv::Mat& region);

/// Detects single spheres in `roi` of `image` (an empty ROI = the whole frame). Errors: empty or
/// non-CV_8UC1 image, ROI not inside the frame, an all-black, saturated or flat image,
/// inconsistent parameters, or an expected radius below the floor (checkSphereRadiusFloor). No
/// sphere found is not an error (an empty list).
Expected<SphereDetections> detectSpheres(const cv::Mat& image, const SphereDetectorParams& params,
                                         const cv::Rect& roi = {});

/// The refinement step alone: the sub-pixel circle near (u0, v0) with a radius near r0, on an
/// already smoothed CV_8UC1 image. Errors when too few edge points are found.
Expected<Sphere> refineSphere(const cv::Mat& smoothed, double u0_px, double v0_px, double r0_px);

}  // namespace umanip::vision
