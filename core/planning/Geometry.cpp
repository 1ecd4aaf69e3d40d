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

DiskIndex::DiskIndex(std::vector<Disk> disks) : m_disks(std::move(disks)) {
  const std::size_t n = m_disks.size();
  m_seen.assign(n, -1);
  if (n == 0) {
    return;
  }
  double rmax = 0.0;
  Eigen::Vector2d lo = m_disks.front().centre_um;
  Eigen::Vector2d hi = lo;
  for (const Disk& d : m_disks) {
    rmax = std::max(rmax, d.radius_um);
    lo = lo.cwiseMin(d.centre_um);
    hi = hi.cwiseMax(d.centre_um);
  }
  // Cells at least a disk's diameter wide (a query's 3 x 3 block then holds every disk that can
  // touch a point of the segment), and no more cells than a few per disk.
  m_cell = std::max(2.0 * rmax, 1e-3);
  const Eigen::Vector2d span = hi - lo;
  while ((span.x() / m_cell + 1.0) * (span.y() / m_cell + 1.0) >
         4.0 * static_cast<double>(n) + 64.0) {
    m_cell *= 2.0;
  }
  m_origin = lo;
  m_nx = static_cast<int>(std::floor(span.x() / m_cell)) + 1;
  m_ny = static_cast<int>(std::floor(span.y() / m_cell)) + 1;
  const auto cellOf = [&](const Eigen::Vector2d& c) {
    const int ix = std::clamp(static_cast<int>(std::floor((c.x() - lo.x()) / m_cell)), 0, m_nx - 1);
    const int iy = std::clamp(static_cast<int>(std::floor((c.y() - lo.y()) / m_cell)), 0, m_ny - 1);
    return iy * m_nx + ix;
  };
  m_start.assign(static_cast<std::size_t>(m_nx) * static_cast<std::size_t>(m_ny) + 1, 0);
  for (const Disk& d : m_disks) {
    ++m_start[static_cast<std::size_t>(cellOf(d.centre_um)) + 1];
  }
  for (std::size_t k = 1; k < m_start.size(); ++k) {
    m_start[k] += m_start[k - 1];
  }
  m_items.assign(n, 0);
  std::vector<int> fill(m_start.begin(), m_start.end() - 1);
  for (std::size_t j = 0; j < n; ++j) {
    m_items[static_cast<std::size_t>(
        fill[static_cast<std::size_t>(cellOf(m_disks[j].centre_um))]++)] = static_cast<int>(j);
  }
}

template <typename Test>
bool DiskIndex::allNear(const Eigen::Vector2d& a, const Eigen::Vector2d& b,
                        const Test& test) const {
  if (m_disks.empty()) {
    return true;
  }
  ++m_query;
  // Points along the segment every half cell: a disk that reaches the segment lies within 3/4 of
  // a cell of one of them, inside the 3 x 3 block of cells round it.
  const double len = (b - a).norm();
  const int steps = static_cast<int>(std::ceil(len / (0.5 * m_cell)));
  for (int k = 0; k <= steps; ++k) {
    const Eigen::Vector2d p = steps == 0 ? a : Eigen::Vector2d(a + (b - a) * (double(k) / steps));
    const int ix = static_cast<int>(std::floor((p.x() - m_origin.x()) / m_cell));
    const int iy = static_cast<int>(std::floor((p.y() - m_origin.y()) / m_cell));
    for (int y = std::max(0, iy - 1); y <= std::min(m_ny - 1, iy + 1); ++y) {
      for (int x = std::max(0, ix - 1); x <= std::min(m_nx - 1, ix + 1); ++x) {
        const std::size_t cell = static_cast<std::size_t>(y) * static_cast<std::size_t>(m_nx) +
                                 static_cast<std::size_t>(x);
        for (int i = m_start[cell]; i < m_start[cell + 1]; ++i) {
          const auto j = static_cast<std::size_t>(m_items[static_cast<std::size_t>(i)]);
          if (m_seen[j] == m_query) {
            continue;
          }
          m_seen[j] = m_query;
          if (!test(m_disks[j])) {
            return false;
          }
        }
      }
    }
  }
  return true;
}

bool DiskIndex::segmentClear(const Eigen::Vector2d& a, const Eigen::Vector2d& b) const {
  return allNear(
      a, b, [&](const Disk& d) { return pointSegmentDistance(d.centre_um, a, b) >= d.radius_um; });
}

bool DiskIndex::pointClear(const Eigen::Vector2d& p) const {
  return allNear(p, p, [&](const Disk& d) { return (p - d.centre_um).norm() >= d.radius_um; });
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
