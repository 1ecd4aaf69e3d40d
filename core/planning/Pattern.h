// SPDX-License-Identifier: GPL-3.0-or-later
// Pattern formation, step 3 of thesis 3.3.1: which detected sphere goes to which operator-chosen
// target. The thesis pushes "the closest sphere to the target" first, greedily; greedy can cost
// far more travel than needed (two spheres crossing over), so this solves the assignment exactly:
// minimum total straight-line travel (sum of |sphere - target|) by the Hungarian algorithm
// (Jonker-Volgenant shortest augmenting paths with potentials, O(n^2 m) for n targets and m >= n
// spheres; spare spheres stay where they are). The straight-line distance is a lower bound on
// each push; the paths around obstacles come from PushPlanner.
#pragma once

#include <vector>

#include <Eigen/Core>

#include "devices/api/Status.h"

namespace umanip::plan {

struct Assignment {
  /// sphere_for_target[t] is the index (into the spheres) of the sphere that goes to target t.
  std::vector<int> sphere_for_target;
  double total_travel_um = 0.0;  ///< sum over targets of |sphere - target|
};

/// Refuses, naming the problem: sphere_diameter_um not finite or <= 0; a non-finite sphere or
/// target coordinate (by index); more targets than spheres; two targets closer together than a
/// sphere diameter (two spheres cannot both sit there). No targets: an empty assignment.
Expected<Assignment> assignSpheresToTargets(const std::vector<Eigen::Vector2d>& spheres_um,
                                            const std::vector<Eigen::Vector2d>& targets_um,
                                            double sphere_diameter_um);

/// The Hungarian algorithm on a rows x cols cost matrix (rows <= cols, finite costs): the column
/// of each row minimising the total cost. Exposed for tests; no input checks beyond the sizes.
std::vector<int> solveAssignment(const Eigen::MatrixXd& cost);

}  // namespace umanip::plan
