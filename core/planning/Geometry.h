// SPDX-License-Identifier: GPL-3.0-or-later
// Plane geometry for the planners: disks, segment-disk clearance, and a shortest-path search on a
// visibility graph whose edges are checked exactly (lazily, only when an edge could improve a
// route). Paths are polylines, because the stages take straight MoveAbsolute legs.
#pragma once

#include <functional>
#include <optional>
#include <vector>

#include <Eigen/Core>

namespace umanip::plan {

/// An obstacle: the centre of the moving thing must stay at distance >= radius_um from centre_um.
struct Disk {
  Eigen::Vector2d centre_um{0.0, 0.0};
  double radius_um = 0.0;
};

/// Distance from p to the closed segment [a, b] (a == b: to the point).
double pointSegmentDistance(const Eigen::Vector2d& p, const Eigen::Vector2d& a,
                            const Eigen::Vector2d& b);

/// True when every point of [a, b] is at distance >= radius from every disk's centre.
bool segmentClear(const Eigen::Vector2d& a, const Eigen::Vector2d& b,
                  const std::vector<Disk>& disks);

/// True when p is at distance >= radius from every disk's centre.
bool pointClear(const Eigen::Vector2d& p, const std::vector<Disk>& disks);

/// A uniform grid over a set of disks, for the clearance tests of many segments against many
/// disks (a pattern of hundreds of spheres): a query visits only the cells along the segment, so
/// it costs the disks near it, not all of them. Same answers as segmentClear / pointClear on the
/// disks it was built from (which it keeps by value).
class DiskIndex {
 public:
  explicit DiskIndex(std::vector<Disk> disks);
  bool segmentClear(const Eigen::Vector2d& a, const Eigen::Vector2d& b) const;
  bool pointClear(const Eigen::Vector2d& p) const;
  const std::vector<Disk>& disks() const noexcept { return m_disks; }

 private:
  template <typename Test>
  bool allNear(const Eigen::Vector2d& a, const Eigen::Vector2d& b, const Test& test) const;

  std::vector<Disk> m_disks;
  double m_cell = 1.0;
  Eigen::Vector2d m_origin{0.0, 0.0};
  int m_nx = 0, m_ny = 0;
  std::vector<int> m_start;         ///< m_nx * m_ny + 1 offsets into m_items (CSR)
  std::vector<int> m_items;         ///< disk indices per cell
  mutable std::vector<int> m_seen;  ///< per disk: the query that last tested it (one thread)
  mutable int m_query = 0;
};

/// Vertices of a regular polygon of `sides` around the disk whose edges lie strictly outside it
/// (circumscribed, pushed out by 1e-6 um): a path around the polygon clears the disk.
std::vector<Eigen::Vector2d> ringAround(const Disk& disk, int sides);

/// Polyline length.
double polylineLength(const std::vector<Eigen::Vector2d>& points_um);

/// A* over the complete graph on {start, goal, vias}; an edge a -> b exists when edge_ok(a, b).
/// Edge cost: |b - a| + edge_penalty_um (a per-leg cost; >= 0). Returns start ... goal, or nothing
/// when the goal is unreachable. The caller filters vias (e.g. drops those inside obstacles).
std::optional<std::vector<Eigen::Vector2d>> shortestPolyline(
    const Eigen::Vector2d& start, const Eigen::Vector2d& goal,
    const std::vector<Eigen::Vector2d>& vias,
    const std::function<bool(const Eigen::Vector2d&, const Eigen::Vector2d&)>& edge_ok,
    double edge_penalty_um);

}  // namespace umanip::plan
