// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/planning/Pattern.h"

#include <cmath>
#include <limits>
#include <sstream>
#include <string>

namespace umanip::plan {

namespace {

std::string pointText(const Eigen::Vector2d& p) {
  std::ostringstream s;
  s << "(" << p.x() << ", " << p.y() << ")";
  return s.str();
}

}  // namespace

std::vector<int> solveAssignment(const Eigen::MatrixXd& cost) {
  const int n = static_cast<int>(cost.rows());
  const int m = static_cast<int>(cost.cols());
  if (n == 0 || n > m) {
    return {};
  }
  // Shortest augmenting path with row potentials u and column potentials v (1-based, column 0 is
  // the virtual start). p[j]: the row matched to column j.
  const double inf = std::numeric_limits<double>::infinity();
  std::vector<double> u(n + 1, 0.0), v(m + 1, 0.0);
  std::vector<int> p(m + 1, 0), way(m + 1, 0);
  for (int i = 1; i <= n; ++i) {
    p[0] = i;
    int j0 = 0;
    std::vector<double> minv(m + 1, inf);
    std::vector<bool> used(m + 1, false);
    do {
      used[j0] = true;
      const int i0 = p[j0];
      double delta = inf;
      int j1 = 0;
      for (int j = 1; j <= m; ++j) {
        if (used[j]) {
          continue;
        }
        const double cur = cost(i0 - 1, j - 1) - u[i0] - v[j];
        if (cur < minv[j]) {
          minv[j] = cur;
          way[j] = j0;
        }
        if (minv[j] < delta) {
          delta = minv[j];
          j1 = j;
        }
      }
      for (int j = 0; j <= m; ++j) {
        if (used[j]) {
          u[p[j]] += delta;
          v[j] -= delta;
        } else {
          minv[j] -= delta;
        }
      }
      j0 = j1;
    } while (p[j0] != 0);
    do {
      const int j1 = way[j0];
      p[j0] = p[j1];
      j0 = j1;
    } while (j0 != 0);
  }
  std::vector<int> col_for_row(n, -1);
  for (int j = 1; j <= m; ++j) {
    if (p[j] != 0) {
      col_for_row[p[j] - 1] = j - 1;
    }
  }
  return col_for_row;
}

Expected<Assignment> assignSpheresToTargets(const std::vector<Eigen::Vector2d>& spheres_um,
                                            const std::vector<Eigen::Vector2d>& targets_um,
                                            double sphere_diameter_um) {
  if (!std::isfinite(sphere_diameter_um) || sphere_diameter_um <= 0.0) {
    return Status(
        ErrorCode::InvalidArgument,
        "sphere_diameter_um=" + std::to_string(sphere_diameter_um) + " must be finite and > 0");
  }
  for (std::size_t i = 0; i < spheres_um.size(); ++i) {
    if (!spheres_um[i].allFinite()) {
      return Status(ErrorCode::InvalidArgument,
                    "sphere " + std::to_string(i) + " is not finite: " + pointText(spheres_um[i]));
    }
  }
  for (std::size_t t = 0; t < targets_um.size(); ++t) {
    if (!targets_um[t].allFinite()) {
      return Status(ErrorCode::InvalidArgument,
                    "target " + std::to_string(t) + " is not finite: " + pointText(targets_um[t]));
    }
  }
  if (targets_um.size() > spheres_um.size()) {
    return Status(ErrorCode::InvalidArgument,
                  std::to_string(targets_um.size()) + " targets but only " +
                      std::to_string(spheres_um.size()) +
                      " spheres detected: not enough spheres for the pattern");
  }
  for (std::size_t a = 0; a < targets_um.size(); ++a) {
    for (std::size_t b = a + 1; b < targets_um.size(); ++b) {
      const double d = (targets_um[a] - targets_um[b]).norm();
      if (d < sphere_diameter_um) {
        std::ostringstream s;
        s << "targets " << a << " " << pointText(targets_um[a]) << " and " << b << " "
          << pointText(targets_um[b]) << " are " << d
          << " um apart, closer than a sphere diameter (" << sphere_diameter_um << " um)";
        return Status(ErrorCode::InvalidArgument, s.str());
      }
    }
  }
  Assignment out;
  if (targets_um.empty()) {
    return out;
  }
  Eigen::MatrixXd cost(targets_um.size(), spheres_um.size());
  for (std::size_t t = 0; t < targets_um.size(); ++t) {
    for (std::size_t s = 0; s < spheres_um.size(); ++s) {
      cost(static_cast<Eigen::Index>(t), static_cast<Eigen::Index>(s)) =
          (targets_um[t] - spheres_um[s]).norm();
    }
  }
  out.sphere_for_target = solveAssignment(cost);
  for (std::size_t t = 0; t < targets_um.size(); ++t) {
    out.total_travel_um += cost(static_cast<Eigen::Index>(t), out.sphere_for_target[t]);
  }
  return out;
}

}  // namespace umanip::plan
