// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/planning/Geometry.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

namespace umanip::plan {

double pointSegmentDistance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                            const Eigen::Vector2d& b) {
  const Eigen::Vector2d ab = b - a;
  const double len2 = ab.squaredNorm();
  if (len2 <= 0.0) {
    return (p - a).norm();
  }
  const double t = std::clamp((p - a).dot(ab) / len2, 0.0, 1.0);
  return (p - (a + t * ab)).norm();
}

bool segmentClear(const Eigen::Vector2d& a, const Eigen::Vector2d& b,
                  const std::vector<Disk>& disks) {
  return std::all_of(disks.begin(), disks.end(), [&](const Disk& d) {
    return pointSegmentDistance(d.centre_um, a, b) >= d.radius_um;
  });
}

bool pointClear(const Eigen::Vector2d& p, const std::vector<Disk>& disks) {
  return std::all_of(disks.begin(), disks.end(),
                     [&](const Disk& d) { return (p - d.centre_um).norm() >= d.radius_um; });
}

std::vector<Eigen::Vector2d> ringAround(const Disk& disk, int sides) {
  std::vector<Eigen::Vector2d> out;
  if (sides < 3 || disk.radius_um <= 0.0) {
    return out;
  }
  const double step = 2.0 * std::numbers::pi / sides;
  // Edges at distance radius + 1e-6 from the centre: vertices at that over cos(half the step).
  const double r = (disk.radius_um + 1e-6) / std::cos(step / 2.0);
  out.reserve(static_cast<std::size_t>(sides));
  for (int k = 0; k < sides; ++k) {
    const double a = k * step;
    out.push_back(disk.centre_um + r * Eigen::Vector2d(std::cos(a), std::sin(a)));
  }
  return out;
}

double polylineLength(const std::vector<Eigen::Vector2d>& points_um) {
  double len = 0.0;
  for (std::size_t i = 1; i < points_um.size(); ++i) {
    len += (points_um[i] - points_um[i - 1]).norm();
  }
  return len;
}

std::optional<std::vector<Eigen::Vector2d>> shortestPolyline(
    const Eigen::Vector2d& start, const Eigen::Vector2d& goal,
    const std::vector<Eigen::Vector2d>& vias,
    const std::function<bool(const Eigen::Vector2d&, const Eigen::Vector2d&)>& edge_ok,
    double edge_penalty_um) {
  std::vector<Eigen::Vector2d> nodes;
  nodes.reserve(vias.size() + 2);
  nodes.push_back(start);
  nodes.push_back(goal);
  nodes.insert(nodes.end(), vias.begin(), vias.end());
  const std::size_t n = nodes.size();
  const double inf = std::numeric_limits<double>::infinity();
  const double pen = std::max(0.0, edge_penalty_um);
  std::vector<double> g(n, inf);
  std::vector<int> parent(n, -1);
  std::vector<bool> closed(n, false);
  g[0] = 0.0;
  // Dense graph, so a linear scan for the open node with the smallest g + h; h = straight distance
  // to the goal (admissible and consistent: the penalty only adds).
  for (;;) {
    std::size_t u = n;
    double best = inf;
    for (std::size_t i = 0; i < n; ++i) {
      if (!closed[i] && g[i] < inf) {
        const double f = g[i] + (nodes[i] - goal).norm();
        if (f < best) {
          best = f;
          u = i;
        }
      }
    }
    if (u == n) {
      return std::nullopt;
    }
    if (u == 1) {
      break;
    }
    closed[u] = true;
    for (std::size_t v = 0; v < n; ++v) {
      if (closed[v] || v == u) {
        continue;
      }
      const double cand = g[u] + (nodes[v] - nodes[u]).norm() + pen;
      if (cand < g[v] && edge_ok(nodes[u], nodes[v])) {
        g[v] = cand;
        parent[v] = static_cast<int>(u);
      }
    }
  }
  std::vector<Eigen::Vector2d> path;
  for (int i = 1; i != -1; i = parent[static_cast<std::size_t>(i)]) {
    path.push_back(nodes[static_cast<std::size_t>(i)]);
  }
  std::reverse(path.begin(), path.end());
  return path;
}

}  // namespace umanip::plan
