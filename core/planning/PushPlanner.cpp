// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/planning/PushPlanner.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <sstream>
#include <string>

#include <Eigen/LU>

#include "core/planning/Geometry.h"

namespace umanip::plan {

namespace {

constexpr double kShrinkUm = 1e-6;  // how far inside a start (or target) a shrunk disk ends

std::string pt(const Eigen::Vector2d& p) {
  std::ostringstream s;
  s << "(" << p.x() << ", " << p.y() << ")";
  return s.str();
}

Status invalid(const std::string& m) {
  return Status(ErrorCode::InvalidArgument, m);
}

bool inside(const PlannerConfig& cfg, const Eigen::Vector2d& p) {
  return !cfg.workspace_um || cfg.workspace_um->contains(p);
}

double contactDistance(const PlannerConfig& cfg) {
  return cfg.probe_radius_um + cfg.sphere_radius_um;
}

/// Probe-centre disks of the spheres; `pushed` gets the smaller clearance, `skip` is left out.
std::vector<Disk> probeDisks(const PlannerConfig& cfg, const std::vector<Eigen::Vector2d>& spheres,
                             int pushed, int skip) {
  std::vector<Disk> out;
  for (std::size_t j = 0; j < spheres.size(); ++j) {
    if (static_cast<int>(j) == skip) {
      continue;
    }
    const double c = static_cast<int>(j) == pushed
                         ? std::min(cfg.clearance_um, cfg.approach_margin_um / 2.0)
                         : cfg.clearance_um;
    out.push_back({spheres[j], contactDistance(cfg) + c});
  }
  return out;
}

/// Shrinks every disk the point lies inside to end just inside the point.
void shrinkAround(std::vector<Disk>& disks, const Eigen::Vector2d& p) {
  for (Disk& d : disks) {
    const double dist = (p - d.centre_um).norm();
    if (dist < d.radius_um) {
      d.radius_um = std::max(0.0, dist - kShrinkUm);
    }
  }
}

/// Polygon vertices round the disks `around` (indices into index.disks()) that are outside every
/// disk. coarse: also the vertices of polygons with half and a quarter of the sides (farther
/// out): fewer, longer legs round an obstacle, which matters for pushes (each leg costs a trip of
/// the probe round the sphere).
std::vector<Eigen::Vector2d> vias(const PlannerConfig& cfg, const DiskIndex& index,
                                  const std::vector<int>& around, bool coarse) {
  std::vector<int> sides{cfg.ring_sides};
  if (coarse) {
    sides.push_back(std::max(4, cfg.ring_sides / 2));
    sides.push_back(std::max(4, cfg.ring_sides / 4));
  }
  std::vector<Eigen::Vector2d> out;
  for (int k : around) {
    const Disk& d = index.disks()[static_cast<std::size_t>(k)];
    for (int n : sides) {
      for (const Eigen::Vector2d& v : ringAround(d, n)) {
        if (inside(cfg, v) && index.pointClear(v)) {
          out.push_back(v);
        }
      }
    }
  }
  return out;
}

/// The shortest route from start to goal through vias round the obstacles, searched in widening
/// corridors: first the vias of the disks within a few disk sizes of the straight line, then
/// three times wider, until every disk is in (so a route is found whenever the full graph has
/// one). A pattern of hundreds of spheres has a handful near each push; the full graph (16 to 28
/// vias a disk, A* quadratic in the vias) would cost seconds per path. Every edge is checked
/// against every disk by edge_ok, so a route is collision-free whichever vias it uses; it is the
/// shortest through the vias of the corridor it was found in.
std::optional<std::vector<Eigen::Vector2d>> corridorRoute(
    const PlannerConfig& cfg, const DiskIndex& index, const Eigen::Vector2d& start,
    const Eigen::Vector2d& goal, const std::vector<Eigen::Vector2d>& extra, bool coarse,
    const std::function<bool(const Eigen::Vector2d&, const Eigen::Vector2d&)>& edge_ok,
    double penalty) {
  const std::vector<Disk>& disks = index.disks();
  double rmax = 0.0;
  for (const Disk& d : disks) {
    rmax = std::max(rmax, d.radius_um);
  }
  double corridor = 4.0 * std::max(rmax, 1e-3);
  for (;;) {
    std::vector<int> around;
    for (std::size_t k = 0; k < disks.size(); ++k) {
      if (pointSegmentDistance(disks[k].centre_um, start, goal) <= corridor + disks[k].radius_um) {
        around.push_back(static_cast<int>(k));
      }
    }
    std::vector<Eigen::Vector2d> via = vias(cfg, index, around, coarse);
    via.insert(via.end(), extra.begin(), extra.end());
    auto route = shortestPolyline(start, goal, via, edge_ok, penalty);
    if (route || around.size() == disks.size()) {
      return route;
    }
    corridor *= 3.0;
  }
}

/// The thesis's rectangular detour (3.3.1) from start to goal round the disks, each piece checked
/// by edge_ok; nullopt when it finds none within a few nested detours.
std::optional<std::vector<Eigen::Vector2d>> rectangleRoute(
    const PlannerConfig& cfg, const DiskIndex& index, const Eigen::Vector2d& start,
    const Eigen::Vector2d& goal,
    const std::function<bool(const Eigen::Vector2d&, const Eigen::Vector2d&)>& edge_ok, int depth) {
  if (edge_ok(start, goal)) {
    return std::vector<Eigen::Vector2d>{start, goal};
  }
  const double len = (goal - start).norm();
  if (depth >= 6 || len <= 1e-9) {
    return std::nullopt;
  }
  const Eigen::Vector2d u = (goal - start) / len;
  const Eigen::Vector2d n(-u.y(), u.x());
  // The first obstacle on the way: the disk nearest the start that the segment comes into.
  int first = -1;
  double first_t = std::numeric_limits<double>::infinity();
  const std::vector<Disk>& disks = index.disks();
  for (std::size_t k = 0; k < disks.size(); ++k) {
    const Disk& d = disks[k];
    if (pointSegmentDistance(d.centre_um, start, goal) < d.radius_um) {
      const double t = (d.centre_um - start).dot(u);
      if (t < first_t) {
        first_t = t;
        first = static_cast<int>(k);
      }
    }
  }
  if (first < 0) {
    return std::nullopt;  // blocked by something else than a disk (the workspace, the push angle)
  }
  const Disk& d = disks[static_cast<std::size_t>(first)];
  // Twice the obstacle's size: the sphere's diameter doubled, and never inside the disk.
  const double h = std::max(2.0 * cfg.sphere_radius_um, d.radius_um + 1e-3);
  const double side0 = (d.centre_um - start).dot(n) > 0.0 ? -1.0 : 1.0;
  for (double s : {side0, -side0}) {
    const Eigen::Vector2d near = d.centre_um - h * u + s * h * n;
    const Eigen::Vector2d far = d.centre_um + h * u + s * h * n;
    if (!inside(cfg, near) || !inside(cfg, far) || !index.pointClear(near) ||
        !index.pointClear(far)) {
      continue;
    }
    auto a = rectangleRoute(cfg, index, start, near, edge_ok, depth + 1);
    if (!a) {
      continue;
    }
    std::optional<std::vector<Eigen::Vector2d>> rest;
    if (edge_ok(near, goal)) {
      rest = std::vector<Eigen::Vector2d>{near, goal};
    } else if (edge_ok(near, far)) {
      auto b = rectangleRoute(cfg, index, far, goal, edge_ok, depth + 1);
      if (b) {
        rest = std::vector<Eigen::Vector2d>{near};
        rest->insert(rest->end(), b->begin(), b->end());
      }
    }
    if (rest) {
      a->insert(a->end(), rest->begin() + 1, rest->end());
      return a;
    }
  }
  return std::nullopt;
}

Path makePath(std::vector<Eigen::Vector2d> pts) {
  Path p;
  p.length_um = polylineLength(pts);
  p.points_um = std::move(pts);
  return p;
}

Status checkFinite(const std::vector<Eigen::Vector2d>& spheres) {
  for (std::size_t j = 0; j < spheres.size(); ++j) {
    if (!spheres[j].allFinite()) {
      return invalid("sphere " + std::to_string(j) + " is not finite: " + pt(spheres[j]));
    }
  }
  return {};
}

/// The probe path among already-built disks (start shrinking done here).
Expected<Path> probePathAmong(const PlannerConfig& cfg, std::vector<Disk> disks,
                              const std::vector<int>& disk_sphere, const Eigen::Vector2d& start,
                              const Eigen::Vector2d& goal) {
  if (!inside(cfg, start) || !inside(cfg, goal)) {
    return Status(ErrorCode::OutOfRange,
                  "probe path " + pt(start) + " -> " + pt(goal) + " leaves the workspace");
  }
  for (std::size_t k = 0; k < disks.size(); ++k) {
    const double dist = (goal - disks[k].centre_um).norm();
    if (dist < disks[k].radius_um) {
      std::ostringstream s;
      s << "probe goal " << pt(goal) << " is " << dist << " um from sphere " << disk_sphere[k]
        << ", inside its clearance (" << disks[k].radius_um << " um)";
      return invalid(s.str());
    }
  }
  shrinkAround(disks, start);
  const DiskIndex index(std::move(disks));
  const auto clear = [&](const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
    return index.segmentClear(a, b);
  };
  if (clear(start, goal)) {
    return makePath({start, goal});
  }
  auto route = cfg.detour == Detour::ThesisRectangle
                   ? rectangleRoute(cfg, index, start, goal, clear, 0)
                   : corridorRoute(cfg, index, start, goal, {}, false, clear, 0.0);
  if (!route) {
    return invalid("no collision-free probe path from " + pt(start) + " to " + pt(goal));
  }
  return makePath(std::move(*route));
}

}  // namespace

Status validateConfig(const PlannerConfig& cfg) {
  const auto bad = [](const char* name, double v, const char* need) {
    std::ostringstream s;
    s << "planner " << name << "=" << v << " must be " << need;
    return invalid(s.str());
  };
  if (!std::isfinite(cfg.sphere_radius_um) || cfg.sphere_radius_um <= 0.0) {
    return bad("sphere_radius_um", cfg.sphere_radius_um, "finite and > 0");
  }
  if (!std::isfinite(cfg.probe_radius_um) || cfg.probe_radius_um < 0.0) {
    return bad("probe_radius_um", cfg.probe_radius_um, "finite and >= 0");
  }
  if (!std::isfinite(cfg.approach_margin_um) || cfg.approach_margin_um <= 0.0) {
    return bad("approach_margin_um", cfg.approach_margin_um, "finite and > 0");
  }
  if (!std::isfinite(cfg.clearance_um) || cfg.clearance_um < 0.0) {
    return bad("clearance_um", cfg.clearance_um, "finite and >= 0");
  }
  if (cfg.ring_sides < 6) {
    return bad("ring_sides", cfg.ring_sides, ">= 6");
  }
  if (!std::isfinite(cfg.leg_penalty_um) || cfg.leg_penalty_um < 0.0) {
    return bad("leg_penalty_um", cfg.leg_penalty_um, "finite and >= 0");
  }
  if (cfg.probe_axis &&
      (!cfg.probe_axis->allFinite() || std::abs(cfg.probe_axis->norm() - 1.0) > 1e-6)) {
    return invalid("planner probe_axis " + pt(*cfg.probe_axis) + " must be a unit vector");
  }
  if (!std::isfinite(cfg.max_push_angle_deg) || cfg.max_push_angle_deg <= 0.0 ||
      cfg.max_push_angle_deg > 180.0) {
    return bad("max_push_angle_deg", cfg.max_push_angle_deg, "in (0, 180]");
  }
  if (cfg.max_plan_evaluations < 1) {
    return bad("max_plan_evaluations", cfg.max_plan_evaluations, ">= 1");
  }
  if (cfg.workspace_um && (cfg.workspace_um->isEmpty() || !cfg.workspace_um->min().allFinite() ||
                           !cfg.workspace_um->max().allFinite())) {
    return invalid("planner workspace_um " + pt(cfg.workspace_um->min()) + " - " +
                   pt(cfg.workspace_um->max()) + " must be finite and non-empty");
  }
  return {};
}

Expected<Path> planProbePath(const PlannerConfig& cfg,
                             const std::vector<Eigen::Vector2d>& spheres_um,
                             const Eigen::Vector2d& start_um, const Eigen::Vector2d& goal_um,
                             int pushed) {
  if (Status s = validateConfig(cfg); !s) {
    return s;
  }
  if (Status s = checkFinite(spheres_um); !s) {
    return s;
  }
  if (!start_um.allFinite() || !goal_um.allFinite()) {
    return invalid("probe path " + pt(start_um) + " -> " + pt(goal_um) + " is not finite");
  }
  std::vector<int> ids(spheres_um.size());
  for (std::size_t j = 0; j < ids.size(); ++j) {
    ids[j] = static_cast<int>(j);
  }
  return probePathAmong(cfg, probeDisks(cfg, spheres_um, pushed, -1), ids, start_um, goal_um);
}

Expected<PushPlan> planPush(const PlannerConfig& cfg,
                            const std::vector<Eigen::Vector2d>& spheres_um, int sphere,
                            const Eigen::Vector2d& target_um,
                            const Eigen::Vector2d& probe_start_um) {
  if (Status s = validateConfig(cfg); !s) {
    return s;
  }
  if (sphere < 0 || sphere >= static_cast<int>(spheres_um.size())) {
    return invalid("sphere index " + std::to_string(sphere) + " is outside [0, " +
                   std::to_string(spheres_um.size()) + ")");
  }
  if (Status s = checkFinite(spheres_um); !s) {
    return s;
  }
  if (!target_um.allFinite() || !probe_start_um.allFinite()) {
    return invalid("target " + pt(target_um) + " or probe start " + pt(probe_start_um) +
                   " is not finite");
  }
  if (!inside(cfg, target_um)) {
    return Status(ErrorCode::OutOfRange, "target " + pt(target_um) + " is outside the workspace");
  }
  const Eigen::Vector2d from = spheres_um[static_cast<std::size_t>(sphere)];
  const double diameter = 2.0 * cfg.sphere_radius_um;
  std::vector<Disk> sphere_disks;  // the pushed sphere's centre against the others
  for (std::size_t j = 0; j < spheres_um.size(); ++j) {
    if (static_cast<int>(j) == sphere) {
      continue;
    }
    const double d_goal = (target_um - spheres_um[j]).norm();
    if (d_goal < diameter - kShrinkUm) {
      std::ostringstream s;
      s << "target " << pt(target_um) << " is occupied by sphere " << j << " (" << d_goal
        << " um from it, less than a diameter)";
      return invalid(s.str());
    }
    Disk d{spheres_um[j], diameter + cfg.clearance_um};
    d.radius_um = std::min(d.radius_um, d_goal - kShrinkUm);
    sphere_disks.push_back(d);
  }
  shrinkAround(sphere_disks, from);
  const DiskIndex sphere_index(std::move(sphere_disks));
  const DiskIndex sweep_index(probeDisks(cfg, spheres_um, -1, sphere));
  const double contact = contactDistance(cfg);
  const double approach = contact + cfg.approach_margin_um;
  const double min_axis_cos = std::cos(cfg.max_push_angle_deg * M_PI / 180.0) - 1e-12;
  // A leg a -> b: the sphere's centre along it, and the probe's from the approach point to the end.
  const auto leg_ok = [&](const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
    const double len = (b - a).norm();
    if (len <= 0.0) {
      return false;
    }
    const Eigen::Vector2d u = (b - a) / len;
    if (cfg.probe_axis && u.dot(*cfg.probe_axis) < min_axis_cos) {
      return false;  // the probe's body would lie over the sphere
    }
    const Eigen::Vector2d p0 = a - approach * u;
    const Eigen::Vector2d p1 = b - contact * u;
    return inside(cfg, p0) && inside(cfg, p1) && sphere_index.segmentClear(a, b) &&
           sweep_index.segmentClear(p0, p1);
  };

  PushPlan plan;
  plan.sphere = sphere;
  plan.target_um = target_um;
  plan.probe_end_um = probe_start_um;
  if ((target_um - from).norm() <= kShrinkUm) {
    plan.sphere_path = makePath({from, target_um});
    return plan;
  }
  std::vector<Eigen::Vector2d> route;
  if (leg_ok(from, target_um)) {
    route = {from, target_um};
  } else {
    // Vias round the obstacles, plus a fan round the start and the target: a sphere touching a
    // neighbour can only leave sideways (the probe cannot get between them), and a close-packed
    // target can only be entered from its free side.
    std::vector<Eigen::Vector2d> via;
    for (const Eigen::Vector2d& c : {from, target_um}) {
      for (const Eigen::Vector2d& v :
           ringAround({c, diameter + cfg.clearance_um}, cfg.ring_sides)) {
        if (inside(cfg, v) && sphere_index.pointClear(v)) {
          via.push_back(v);
        }
      }
    }
    // With a probe axis, a push toward the probe's body is split into two pushable legs: from
    // the start along one edge of the allowed cone, then along the other to the target (both
    // 5 deg inside it), whichever order meets.
    if (cfg.probe_axis) {
      const double a0 = std::atan2(cfg.probe_axis->y(), cfg.probe_axis->x());
      const double h =
          (std::max(cfg.max_push_angle_deg - 5.0, 0.5 * cfg.max_push_angle_deg)) * M_PI / 180.0;
      for (int sgn : {1, -1}) {
        const Eigen::Vector2d e1(std::cos(a0 + sgn * h), std::sin(a0 + sgn * h));
        const Eigen::Vector2d e2(std::cos(a0 - sgn * h), std::sin(a0 - sgn * h));
        Eigen::Matrix2d m;
        m << e1, e2;
        if (std::abs(m.determinant()) < 1e-9) {
          continue;
        }
        const Eigen::Vector2d st = m.inverse() * (target_um - from);
        if (st.x() > 0.0 && st.y() > 0.0) {
          const Eigen::Vector2d v = from + st.x() * e1;
          if (inside(cfg, v) && sphere_index.pointClear(v)) {
            via.push_back(v);
          }
        }
      }
    }
    auto found = cfg.detour == Detour::ThesisRectangle
                     ? rectangleRoute(cfg, sphere_index, from, target_um, leg_ok, 0)
                     : corridorRoute(cfg, sphere_index, from, target_um, via, true, leg_ok,
                                     cfg.leg_penalty_um);
    if (!found) {
      return invalid("no collision-free push of sphere " + std::to_string(sphere) + " from " +
                     pt(from) + " to " + pt(target_um));
    }
    route = std::move(*found);
  }
  plan.sphere_path = makePath(route);

  std::vector<Eigen::Vector2d> now = spheres_um;
  Eigen::Vector2d probe = probe_start_um;
  for (std::size_t k = 1; k < route.size(); ++k) {
    PushLeg leg;
    leg.sphere_from_um = route[k - 1];
    leg.sphere_to_um = route[k];
    leg.direction = (leg.sphere_to_um - leg.sphere_from_um).normalized();
    leg.approach_um = leg.sphere_from_um - approach * leg.direction;
    leg.contact_um = leg.sphere_from_um - contact * leg.direction;
    leg.probe_end_um = leg.sphere_to_um - contact * leg.direction;
    now[static_cast<std::size_t>(sphere)] = leg.sphere_from_um;
    std::vector<int> ids(now.size());
    for (std::size_t j = 0; j < ids.size(); ++j) {
      ids[j] = static_cast<int>(j);
    }
    auto path = probePathAmong(cfg, probeDisks(cfg, now, sphere, -1), ids, probe, leg.approach_um);
    if (!path) {
      return path.error().withContext("sphere " + std::to_string(sphere) + " leg " +
                                      std::to_string(k) + " approach");
    }
    leg.probe_path = std::move(*path);
    plan.probe_travel_um += leg.probe_path.length_um + (leg.probe_end_um - leg.approach_um).norm();
    probe = leg.probe_end_um;
    plan.legs.push_back(std::move(leg));
  }
  plan.probe_end_um = probe;
  return plan;
}

namespace {

struct OrderSearch {
  const PlannerConfig& cfg;
  const std::vector<Eigen::Vector2d>& targets;
  const Assignment& assignment;
  bool enclose_first = true;
  int evaluations = 0;
  bool out_of_budget = false;
  std::string last_refusal;
  std::vector<PatternStep> best;

  /// A lower bound on a push's cost (probe travel + sphere path) from straight lines: the probe
  /// goes at least to within the approach distance of the sphere, then pushes it at least the
  /// straight distance plus the approach margin, and the sphere travels at least that distance.
  double lowerBound(const Eigen::Vector2d& sphere, const Eigen::Vector2d& target,
                    const Eigen::Vector2d& probe) const {
    const double d = (target - sphere).norm();
    if (d <= kShrinkUm) {
      return 0.0;
    }
    const double approach = contactDistance(cfg) + cfg.approach_margin_um;
    return std::max(0.0, (sphere - probe).norm() - approach) + 2.0 * d + cfg.approach_margin_um;
  }

  /// Depth first, the cheapest feasible push first. The pushes are planned lazily, in the order
  /// of their lower bounds: the cheapest planned one is taken once no unplanned one can beat it
  /// (its bound is not below). This picks the same push as planning all of them and sorting (ties
  /// aside) at a few plans a step instead of one per target left: a pattern of n targets costs
  /// O(n) plans, not O(n^2).
  /// How enclosed target t is by the targets still to fill (their spheres will be obstacles
  /// round it): the widest angle (deg) free of them as seen from t, counting those within
  /// enclosure_radius (two blocking disks' width: farther ones leave room to pass between), in
  /// classes of 30 deg. 360: none near.
  int enclosureClass(std::size_t t, const std::vector<bool>& done) const {
    const double radius =
        2.0 * (2.0 * cfg.sphere_radius_um + cfg.clearance_um + cfg.probe_radius_um);
    std::vector<double> angles;
    for (std::size_t o = 0; o < targets.size(); ++o) {
      const Eigen::Vector2d d = targets[o] - targets[t];
      if (o != t && !done[o] && d.norm() <= radius) {
        angles.push_back(std::atan2(d.y(), d.x()));
      }
    }
    if (angles.empty()) {
      return 12;
    }
    std::sort(angles.begin(), angles.end());
    double gap = angles.front() + 2.0 * M_PI - angles.back();
    for (std::size_t k = 1; k < angles.size(); ++k) {
      gap = std::max(gap, angles[k] - angles[k - 1]);
    }
    return static_cast<int>(std::floor(gap * 180.0 / M_PI / 30.0 + 1e-9));
  }

  bool dfs(std::vector<Eigen::Vector2d>& spheres, std::vector<bool>& done,
           const Eigen::Vector2d& probe, std::vector<PatternStep>& steps) {
    if (steps.size() == targets.size()) {
      best = steps;
      return true;
    }
    // The most enclosed targets first (a grid's centre before its edges, its edges before its
    // corners): filled late, a target surrounded by placed spheres is reached only by a long
    // detour of many legs, if at all. Within a class, the cheapest push first; a class with no
    // feasible push gives way to the next.
    std::map<int, std::vector<std::size_t>> classes;
    for (std::size_t t = 0; t < targets.size(); ++t) {
      if (!done[t]) {
        classes[enclose_first ? enclosureClass(t, done) : 0].push_back(t);
      }
    }
    for (const auto& [cls, members] : classes) {
      (void)cls;
      if (dfsAmong(members, spheres, done, probe, steps)) {
        return true;
      }
      if (out_of_budget) {
        return false;
      }
    }
    return false;
  }

  bool dfsAmong(const std::vector<std::size_t>& members, std::vector<Eigen::Vector2d>& spheres,
                std::vector<bool>& done, const Eigen::Vector2d& probe,
                std::vector<PatternStep>& steps) {
    std::vector<std::pair<double, std::size_t>> bounds;  // (bound, target), unplanned
    const bool closest = cfg.order == PushOrder::ClosestFirst;
    for (std::size_t t : members) {
      const auto s = static_cast<std::size_t>(assignment.sphere_for_target[t]);
      bounds.push_back(
          {closest ? (spheres[s] - targets[t]).norm() : lowerBound(spheres[s], targets[t], probe),
           t});
    }
    std::stable_sort(bounds.begin(), bounds.end(),
                     [](const auto& x, const auto& y) { return x.first < y.first; });
    std::size_t next = 0;                                 // the next unplanned, by bound
    std::vector<std::pair<double, PatternStep>> planned;  // feasible, not yet tried
    for (;;) {
      // Plan until the cheapest planned push is no dearer than every unplanned bound.
      while (next < bounds.size()) {
        const auto cheapest =
            std::min_element(planned.begin(), planned.end(),
                             [](const auto& x, const auto& y) { return x.first < y.first; });
        if (cheapest != planned.end() && cheapest->first <= bounds[next].first) {
          break;
        }
        if (evaluations >= cfg.max_plan_evaluations) {
          out_of_budget = true;
          return false;
        }
        ++evaluations;
        const std::size_t t = bounds[next++].second;
        auto plan = planPush(cfg, spheres, assignment.sphere_for_target[t], targets[t], probe);
        if (!plan) {
          last_refusal = "target " + std::to_string(t) + ": " + plan.error().message();
          continue;
        }
        // Closest first: the sphere's straight distance decides (the bound itself), not the plan.
        const double cost =
            closest ? bounds[next - 1].first : plan->probe_travel_um + plan->sphere_path.length_um;
        planned.push_back({cost, PatternStep{static_cast<int>(t), std::move(*plan)}});
      }
      if (planned.empty()) {
        return false;
      }
      const auto pick =
          std::min_element(planned.begin(), planned.end(),
                           [](const auto& x, const auto& y) { return x.first < y.first; });
      PatternStep step = std::move(pick->second);
      planned.erase(pick);
      const auto t = static_cast<std::size_t>(step.target);
      const auto s = static_cast<std::size_t>(step.push.sphere);
      const Eigen::Vector2d before = spheres[s];
      spheres[s] = targets[t];
      done[t] = true;
      const Eigen::Vector2d probe_after = step.push.probe_end_um;
      steps.push_back(std::move(step));
      if (dfs(spheres, done, probe_after, steps)) {
        return true;
      }
      steps.pop_back();
      done[t] = false;
      spheres[s] = before;
      if (out_of_budget) {
        return false;
      }
    }
  }
};

}  // namespace

Expected<PatternPlan> planPattern(const PlannerConfig& cfg,
                                  const std::vector<Eigen::Vector2d>& spheres_um,
                                  const std::vector<Eigen::Vector2d>& targets_um,
                                  const Assignment& assignment,
                                  const Eigen::Vector2d& probe_start_um,
                                  const std::optional<Eigen::Vector2d>& home_um) {
  if (Status s = validateConfig(cfg); !s) {
    return s;
  }
  if (Status s = checkFinite(spheres_um); !s) {
    return s;
  }
  if (assignment.sphere_for_target.size() != targets_um.size()) {
    return invalid("assignment has " + std::to_string(assignment.sphere_for_target.size()) +
                   " entries for " + std::to_string(targets_um.size()) + " targets");
  }
  std::vector<bool> assigned(spheres_um.size(), false);
  for (std::size_t t = 0; t < targets_um.size(); ++t) {
    const int s = assignment.sphere_for_target[t];
    if (s < 0 || s >= static_cast<int>(spheres_um.size()) ||
        assigned[static_cast<std::size_t>(s)]) {
      return invalid("assignment of target " + std::to_string(t) + " to sphere " +
                     std::to_string(s) + " is out of range or repeated");
    }
    assigned[static_cast<std::size_t>(s)] = true;
    if (!targets_um[t].allFinite()) {
      return invalid("target " + std::to_string(t) + " is not finite: " + pt(targets_um[t]));
    }
  }
  // A sphere outside the pattern never moves, so a target it sits on can never be reached.
  for (std::size_t t = 0; t < targets_um.size(); ++t) {
    for (std::size_t j = 0; j < spheres_um.size(); ++j) {
      const double d = (targets_um[t] - spheres_um[j]).norm();
      if (!assigned[j] && d < 2.0 * cfg.sphere_radius_um - kShrinkUm) {
        std::ostringstream s;
        s << "target " << t << " " << pt(targets_um[t]) << " is occupied by sphere " << j
          << ", which is not in the pattern (" << d << " um away): move it first";
        return invalid(s.str());
      }
    }
  }
  OrderSearch search{cfg, targets_um, assignment, cfg.order == PushOrder::EnclosedFirst,
                     0,   false,      {},         {}};
  std::vector<Eigen::Vector2d> spheres = spheres_um;
  std::vector<bool> done(targets_um.size(), false);
  std::vector<PatternStep> steps;
  if (!search.dfs(spheres, done, probe_start_um, steps)) {
    std::string m = search.out_of_budget ? "no push order found within max_plan_evaluations=" +
                                               std::to_string(cfg.max_plan_evaluations)
                                         : "no feasible push order";
    if (!search.last_refusal.empty()) {
      m += "; last refusal: " + search.last_refusal;
    }
    return invalid(m);
  }
  PatternPlan out;
  out.steps = std::move(search.best);
  out.final_spheres_um = spheres_um;
  Eigen::Vector2d probe = probe_start_um;
  for (const PatternStep& st : out.steps) {
    out.final_spheres_um[static_cast<std::size_t>(st.push.sphere)] =
        targets_um[static_cast<std::size_t>(st.target)];
    out.probe_travel_um += st.push.probe_travel_um;
    probe = st.push.probe_end_um;
  }
  if (home_um) {
    auto home = planProbePath(cfg, out.final_spheres_um, probe, *home_um);
    if (!home) {
      return home.error().withContext("way home");
    }
    out.probe_travel_um += home->length_um;
    out.home_path = std::move(*home);
  }
  return out;
}

}  // namespace umanip::plan
