// SPDX-License-Identifier: GPL-3.0-or-later
// Image features of the static lithographic calibration glasses (thesis 4.2.1): a grid of dark
// chrome discs, or of dark squares, on a bright (backlit) background. Each feature comes back with
// its pattern coordinates, so the list converts directly to calibration correspondences
// (core/calibration/WeakPerspective.h: Correspondence{world_um = pattern_um, image_px}).
//
// Steps (both patterns):
//  1. Flat field: a quadratic surface fitted to the bright pixels (vignetting) divides the image;
//     the dark features are the components below the midpoint between the background (1) and the
//     features' level (the median of the dark class of Otsu's split).
//  2. Candidates: components not within border_margin_px of the image border (features cut by the
//     border are dropped), of a compact shape (second moments) and of about the median size.
//  3. Lattice: the pitch in pixels is the median nearest-neighbour distance; the two lattice
//     vectors are the mean neighbour offsets along the lattice's two axes, whose angle is the mean
//     of the neighbour offsets' angles modulo 90 degrees. Indices are assigned by rounding in
//     lattice coordinates, growing out from the feature nearest the image centre with an affine
//     refit at each step (so a mild radial distortion does not accumulate); points farther than
//     max_lattice_residual pitches from their lattice site (dust, debris) and the worse of two
//     points on one site are rejected; features too far from the expected size are rejected.
//  4. Sub-pixel position of each feature:
//     - circles, CircleMethod::Moments (default): the centroid of 1 - I / P over a disc window
//       (the disc plus a margin inside the gap to its neighbours), P the plane fitted to the raw
//       image on a ring just outside the window (local flat field, so vignetting and uneven light
//       do not pull the centroid); signed weights, re-centred three times.
//       CircleMethod::EdgeFit: gradient-maximum edge points on rays (Sobel of the smoothed
//       flat-fielded image, log-parabola peak), then an ellipse fit (cv::fitEllipseDirect).
//       Measured on the simulator (tests/sim/calibration/PatternSimTest.cpp, fine camera, zoom 3,
//       noise on) the moments are the more accurate: RMS 0.012 px against 0.017 px (noise-free
//       0.004 against 0.015 px); they use every pixel of the disc.
//     - squares: the four edge lines of each square (thesis: Sobel edges, line fit), corners at
//       the intersections of adjacent lines. Each side is scanned along the pixel rows (or
//       columns) that cross it, away from the rounded corners; on each row the edge is the
//       centroid of the Sobel derivative along the side's normal (symmetric for a blurred edge, so
//       free of pixel locking), and a least-squares line through those row edges, with outliers
//       dropped, re-centres the windows three times. (A peak-of-gradient edge point sampled on a
//       line turned with the edge was biased by up to 0.3 px at the corners for a pattern turned
//       by a few degrees.) The corners are noisier than the disc centres (about 0.08-0.11 px RMS
//       against 0.012-0.016 px in the simulator): a corner rests on two short edges only.
//
// Indexing: (i, j) = (0, 0) is the feature (disc, or square) whose image position is nearest the
// image centre; i counts along the lattice axis nearest the image's +u direction, j along the one
// nearest +v. pattern_um = (i * pitch_um, j * pitch_um, 0) for a disc centre; a square's corners
// add (+-feature_um / 2, +-feature_um / 2) (+ towards +i / +j). The pattern's rotation in the image
// must be within +-30 degrees of the image axes: the lattice alone cannot tell its axes apart, so
// at 45 degrees the choice of the i axis (and hence the indices) flips. Outside that range the
// features are still found and consistently indexed, but which axis is i is not guaranteed.
//
// Free functions, reentrant; any thread.
#pragma once

#include <vector>

#include <Eigen/Core>
#include <opencv2/core/mat.hpp>

#include "core/calibration/WeakPerspective.h"
#include "devices/api/Status.h"

namespace umanip::calib {

enum class CircleMethod {
  Moments,  ///< background-normalised intensity centroid (default, the more accurate)
  EdgeFit,  ///< ellipse fitted to sub-pixel gradient-maximum edge points
};

struct PatternOptions {
  double pitch_um = 0.0;    ///< required: centre-to-centre spacing of the features on the glass
  double feature_um = 0.0;  ///< required: disc diameter or square side, < pitch_um
  int min_features = 6;     ///< fewer features found is an error
  /// Features whose dark component, or whose measurement window, comes closer than this to the
  /// image border are dropped (cut by the border).
  int border_margin_px = 2;
  /// A candidate farther than this many pitches from its lattice site is rejected (dust).
  double max_lattice_residual = 0.25;
  /// Accepted dark-component area relative to the expected area of a feature.
  double min_area_ratio = 0.6;
  double max_area_ratio = 1.5;
  CircleMethod circle_method = CircleMethod::Moments;
};

/// One calibration point.
struct PatternFeature {
  Eigen::Vector2d image_px = Eigen::Vector2d::Zero();    ///< u right, v down, pixel centres at
                                                         ///< integers
  Eigen::Vector3d pattern_um = Eigen::Vector3d::Zero();  ///< on the glass, z = 0
  int i = 0, j = 0;  ///< lattice index of the disc / of the square the corner belongs to
};

struct PatternDetection {
  std::vector<PatternFeature> features;  ///< sorted by j, then i (then corner: pattern x, y)
  /// Image displacement of one step in i and in j (px), from the affine lattice fit.
  Eigen::Vector2d step_i_px = Eigen::Vector2d::Zero();
  Eigen::Vector2d step_j_px = Eigen::Vector2d::Zero();
  double pitch_px = 0.0;        ///< sqrt(|det[step_i step_j]|): the mean pitch in the image
  double angle_rad = 0.0;       ///< of step_i against the image's +u axis, in (-pi/4, pi/4]
  double lattice_rms_px = 0.0;  ///< RMS distance of the features to the affine lattice
  int candidates = 0;           ///< dark components considered
  int rejected_border = 0;      ///< cut by the image border
  int rejected_shape = 0;       ///< not compact, or not of the features' size (dust)
  int rejected_lattice = 0;     ///< off the lattice, or a second point on one site
  int rejected_fit = 0;         ///< the sub-pixel refinement failed (too few edge points, ...)
};

/// Dark discs on a bright background: one feature per disc centre. `gray`: CV_8UC1 or CV_32FC1.
/// Errors: empty or wrong-type image, bad options, an image without contrast, fewer than
/// min_features discs (the message says how many were found), an irregular lattice.
Expected<PatternDetection> detectCircleGrid(const cv::Mat& gray, const PatternOptions& options);

/// The features as calibration correspondences, world_um = pattern_um: the pattern's frame (origin
/// at the index origin, x along i, y along j, z = 0 on the glass) is the calibration's world frame.
std::vector<Correspondence> toCorrespondences(const PatternDetection& detection);

/// Dark squares on a bright background: four features per square, its corners. Same inputs and
/// errors as detectCircleGrid (min_features counts corners).
Expected<PatternDetection> detectSquareGrid(const cv::Mat& gray, const PatternOptions& options);

}  // namespace umanip::calib
