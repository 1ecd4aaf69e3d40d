// SPDX-License-Identifier: GPL-3.0-or-later
// The simulator's truth for the tool features, shared by the sim tests of core/vision and
// core/perception: where the gripper's inner tip corners appear in a camera (the silhouette the
// detector sees, from the simulator's truth), and the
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

/// The gripper's jaws as a test configures them (devices/sim/SimRender.cpp, renderGripper).
struct JawGeometry {
  double azimuth_deg = 0.0;
  double opening_um = 0.0;
  double jaw_width_um = 0.0;
  double jaw_height_um = 0.0;
};

/// The inner tip corner of a jaw's SILHOUETTE in `camera` (side -1 / +1: the jaw on the -open /
/// +open side of the gripper centre), from the simulator (SimWorld::gripperSilhouetteCorner: the
/// jaw's bottom outline swept by the image of its height, each edge moved out along its outward
/// normal; the detector intersects its line fits of the inner edge and of the end face, so the
/// visible corner is in general neither the top nor the bottom face's corner: at 4x the midpoint
/// of the two corners lies 0.23 px farther along the axis than the farther of the two faces').
inline Eigen::Vector2d jawSilhouetteCorner(const SimWorld& w, const std::string& camera, int side) {
  const auto q = w.gripperSilhouetteCorner(camera, side);
  return q ? Eigen::Vector2d(q->u_px, q->v_px) : Eigen::Vector2d(NAN, NAN);
}

/// The midpoint of the two silhouette corners: what the opening detector measures.
inline Eigen::Vector2d gripperSilhouetteCentre(const SimWorld& w, const std::string& camera) {
  return 0.5 * (jawSilhouetteCorner(w, camera, -1) + jawSilhouetteCorner(w, camera, 1));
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
