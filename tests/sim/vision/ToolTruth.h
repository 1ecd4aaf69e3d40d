// SPDX-License-Identifier: GPL-3.0-or-later
// The simulator's truth for the tool features, shared by the sim tests of core/vision and
// core/perception: where the gripper's inner tip corners appear in a camera (the silhouette the
// detector sees, from the simulator's projection and the jaws' geometry as configured), and the
// noise limit of a template match (Cramer-Rao) on a noise-free frame. Test code only.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numbers>
#include <string>

#include <Eigen/Dense>
#include <opencv2/core.hpp>

#include "devices/sim/SimWorld.h"

namespace umanip::sim::testing {

/// The gripper's jaws as the test configures them (devices/sim/SimRender.cpp, renderGripper: the
/// outer edge of the end face starts taper jaw widths behind the inner corner).
struct JawGeometry {
  double azimuth_deg = 0.0;
  double opening_um = 0.0;
  double jaw_width_um = 0.0;
  double jaw_height_um = 0.0;
  double taper = 0.3;
};

/// The inner tip corner of a jaw's SILHOUETTE in `camera` (side -1 / +1: the jaw on the -open /
/// +open side of the gripper centre). A jaw is a prism jaw_height_um tall; under weak perspective
/// its silhouette is its bottom face's outline P swept by d, the image of (0, 0, jaw_height_um):
/// the Minkowski sum P + [0, d], whose every edge is P's edge moved out along its outward normal n
/// by max(0, n . d). The detector intersects its line fits of the inner edge and of the end face,
/// so the visible corner is the intersection of those two moved lines: with the slanted end that is
/// in general neither the top nor the bottom face's corner (at 4x, where the tilted fine camera
/// puts the jaws' top 1.55 px across the axis and 0.71 px along it from their bottom, the midpoint
/// of the two corners lies 0.23 px farther along the axis than the farther of the two faces'
/// centres).
inline Eigen::Vector2d jawSilhouetteCorner(const SimWorld& w, const std::string& camera,
                                           const JawGeometry& g, int side) {
  constexpr double kDeg = std::numbers::pi / 180.0;
  auto px = [&](const Eigen::Vector3d& p) {
    const auto q = w.projectUnbounded(camera, p);
    return Eigen::Vector2d(q->u_px, q->v_px);
  };
  const Eigen::Vector3d c = w.gripperCentreUm();
  const Eigen::Vector3d back(std::cos(g.azimuth_deg * kDeg), std::sin(g.azimuth_deg * kDeg), 0.0);
  const Eigen::Vector3d open(-back.y(), back.x(), 0.0);
  const Eigen::Vector3d inner =
      c + side * 0.5 * g.opening_um * open - Eigen::Vector3d(0, 0, 0.5 * g.jaw_height_um);
  const Eigen::Vector3d outer_end =
      inner + side * g.jaw_width_um * open + g.taper * g.jaw_width_um * back;
  const Eigen::Vector2d p = px(inner);
  const Eigen::Vector2d d = px(inner + Eigen::Vector3d(0, 0, g.jaw_height_um)) - p;
  const Eigen::Vector2d along = (px(inner + 1000.0 * back) - p).normalized();  // inner edge
  const Eigen::Vector2d across = (px(outer_end) - p).normalized();             // end face
  Eigen::Vector2d n_inner(-along.y(), along.x());
  Eigen::Vector2d n_end(-across.y(), across.x());
  if (n_inner.dot(px(c) - p) < 0.0) {
    n_inner = -n_inner;  // outward: into the opening
  }
  if (n_end.dot(-along) < 0.0) {
    n_end = -n_end;  // outward: towards the tips
  }
  Eigen::Matrix2d A;
  A << n_inner.transpose(), n_end.transpose();
  return A.inverse() * Eigen::Vector2d(n_inner.dot(p) + std::max(0.0, n_inner.dot(d)),
                                       n_end.dot(p) + std::max(0.0, n_end.dot(d)));
}

/// The midpoint of the two silhouette corners: what the opening detector measures.
inline Eigen::Vector2d gripperSilhouetteCentre(const SimWorld& w, const std::string& camera,
                                               const JawGeometry& g) {
  return 0.5 * (jawSilhouetteCorner(w, camera, g, -1) + jawSilhouetteCorner(w, camera, g, 1));
}

/// Noise-limited standard error (px, RMS of the 2-D position error) of matching `patch` of the
/// noise-free frame `clean`: the Cramer-Rao bound of a 2-D shift, F = sum grad I grad I^T / var(I)
/// with var(I) = I / e_per_dn + read^2 (shot and read noise, DN^2), error^2 = trace(F^-1); times
/// sqrt(2) because the template is itself a noisy frame.
inline double templateNoiseLimitPx(const cv::Mat& clean, const cv::Rect& patch, double e_per_dn,
                                   double read_noise_dn) {
  Eigen::Matrix2d F = Eigen::Matrix2d::Zero();
  for (int y = std::max(patch.y, 1); y < std::min(patch.y + patch.height, clean.rows - 1); ++y) {
    for (int x = std::max(patch.x, 1); x < std::min(patch.x + patch.width, clean.cols - 1); ++x) {
      const Eigen::Vector2d grad(
          0.5 * (clean.at<std::uint8_t>(y, x + 1) - clean.at<std::uint8_t>(y, x - 1)),
          0.5 * (clean.at<std::uint8_t>(y + 1, x) - clean.at<std::uint8_t>(y - 1, x)));
      const double var = clean.at<std::uint8_t>(y, x) / e_per_dn + read_noise_dn * read_noise_dn;
      F += grad * grad.transpose() / var;
    }
  }
  return std::sqrt(2.0 * F.inverse().trace());
}

}  // namespace umanip::sim::testing
