// SPDX-License-Identifier: GPL-3.0-or-later
// Pushing spheres into a pattern (thesis 3.3.1): for one sphere and its target, the path of the
// SPHERE (straight when free, else legs through waypoints), and for each leg the approach point
// behind the sphere and a collision-free path of the PROBE to it; for a whole pattern, the order
// of the pushes and the way home.
//
// Geometry (sample plane, um). Every other sphere is an obstacle disk:
//  - for the probe centre: radius probe_radius + sphere_radius + clearance (the pushed sphere
//    itself: clearance min(clearance, approach_margin / 2), so the approach point stays outside);
//  - for the pushed sphere's centre: 2 sphere_radius + clearance, and the probe behind it, whose
//    centre sweeps from the approach point to the end of the leg, against the probe disks.
// Instead of the thesis's rectangle twice the obstacle's size, paths come from a visibility
// graph: the vertices of a regular polygon circumscribed about each obstacle disk (ring_sides,
// edges 1e-6 um outside the disk), searched by A* for the shortest route; every edge taken is
// checked exactly against every disk (segment-to-centre distance >= radius), so a returned path
// is collision-free on this geometry by construction, whatever the polygon. The detour is within
// 1/cos(pi/ring_sides) of the shortest one (16 sides: 2 %) through the vias searched. The vias
// searched are those of the disks near the straight line first (a corridor of four disk radii),
// widened threefold while no route is found until every disk is in; the clearance tests go
// through a grid of the disks (DiskIndex), so a push among hundreds of spheres costs the
// spheres near it. The sphere's graph also has the
// vertices of coarser polygons (half, a quarter of the sides) and a fan round its start and target,
// and each leg costs leg_penalty_um more: fewer legs, since the probe has to go round for each.
// Starting inside a disk (the probe in contact after a push, spheres that touch): that disk is
// shrunk to just inside the start, so a path never comes closer to it than it starts. A sphere's
// target may lie closer to a placed sphere than the clearance (a close-packed pattern): that
// disk is shrunk to the target, but never below a sphere diameter (else the target is occupied).
// The probe's goal (approach point, home) must be outside every probe disk.
//
// Pattern order: a sphere is pushed only when its whole plan is feasible with every other sphere
// where it is now (placed ones at their targets), so placed spheres are never touched and an
// occupied target waits until its occupant has been moved. Depth-first over the orders, with a
// budget: by default (PushOrder::EnclosedFirst) the targets most enclosed by the targets still to
// fill first (the widest free angle round a target, in 30 deg classes: a 3x3 grid's centre, then
// its edges, then its corners; filled last, the centre was reached only by detours of 7-8 legs
// that grazed the placed spheres), within a class the cheapest feasible push first (the thesis's
// "closest sphere first", generalised; PushOrder::CheapestFirst: that alone).
// The pushes of a step are planned lazily in the order of a straight-line lower bound on their
// cost, until the cheapest planned one beats every bound left: a few plans a step.
//
// Free functions, value types; any thread.
#pragma once

#include <cstdint>
#include <optional>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/planning/Pattern.h"
#include "devices/api/Status.h"

namespace umanip::plan {

/// How a path goes round the obstacles.
enum class Detour : std::uint8_t {
  Visibility,  ///< the shortest route through the polygon vias (A*)
  /// The thesis's (3.3.1): round the first obstacle on the way by a square twice its size, aligned
  /// with the way, to its near corner, then its far corner, until the rest of the way is clear
  /// (each piece again so); the side away from the obstacle's centre first.
  ThesisRectangle,
};

/// The order of a pattern's pushes.
enum class PushOrder : std::uint8_t {
  /// The most enclosed target first (by the targets still to fill), the cheapest push within.
  EnclosedFirst,
  CheapestFirst,  ///< the cheapest feasible push first
  ClosestFirst,   ///< the thesis's (3.3.1 step 4): the sphere closest to its target first
};

struct PlannerConfig {
  double sphere_radius_um = 35.0;    ///< thesis 5.1.2: 70 um polystyrene spheres
  double probe_radius_um = 5.0;      ///< in-plane radius of the probe tip where it touches
  double approach_margin_um = 10.0;  ///< gap between probe and sphere at the approach point
  double clearance_um = 10.0;        ///< extra distance kept from every other sphere
  int ring_sides = 16;               ///< polygon sides per obstacle in the visibility graph
  double leg_penalty_um = 100.0;     ///< cost of one more push leg (the probe must go round)
  std::optional<Eigen::AlignedBox2d> workspace_um;  ///< probe and sphere stay inside, if set
  int max_plan_evaluations = 2000;  ///< pattern order search budget (planPush calls)
  /// The probe's horizontal axis (unit, from its back toward its tip), if known: the probe's body
  /// lies behind its tip, so a push whose direction turns more than max_push_angle_deg from it
  /// would put the body over the sphere (hidden from the top view, and touching it). Such legs
  /// are not planned; the sphere goes round by legs the probe can push.
  std::optional<Eigen::Vector2d> probe_axis;
  double max_push_angle_deg = 120.0;
  PushOrder order = PushOrder::EnclosedFirst;
  Detour detour = Detour::Visibility;
};

/// Names the field and value: radii, margins, clearance not finite or negative (sphere radius
/// and approach margin must be > 0), ring_sides < 6, a negative leg penalty, an empty workspace.
Status validateConfig(const PlannerConfig& cfg);

struct Path {
  std::vector<Eigen::Vector2d> points_um;  ///< start first, goal last (>= 2 points)
  double length_um = 0.0;
};

/// Collision-free probe path from start to goal among the spheres (probe disks above; `pushed`,
/// if >= 0, is the sphere about to be pushed, with the smaller clearance).
Expected<Path> planProbePath(const PlannerConfig& cfg,
                             const std::vector<Eigen::Vector2d>& spheres_um,
                             const Eigen::Vector2d& start_um, const Eigen::Vector2d& goal_um,
                             int pushed = -1);

/// One straight push: the probe goes along probe_path to approach_um, advances along direction
/// to contact_um (touching the sphere at sphere_from_um) and pushes until the sphere is at
/// sphere_to_um, the probe then at probe_end_um.
struct PushLeg {
  Eigen::Vector2d sphere_from_um{0.0, 0.0};
  Eigen::Vector2d sphere_to_um{0.0, 0.0};
  Eigen::Vector2d direction{1.0, 0.0};  ///< unit, sphere_from -> sphere_to
  Eigen::Vector2d approach_um{0.0, 0.0};
  Eigen::Vector2d contact_um{0.0, 0.0};
  Eigen::Vector2d probe_end_um{0.0, 0.0};
  Path probe_path;  ///< from where the probe was before this leg to approach_um
};

struct PushPlan {
  int sphere = -1;
  Eigen::Vector2d target_um{0.0, 0.0};
  Path sphere_path;           ///< the sphere's centre: its position, the waypoints, the target
  std::vector<PushLeg> legs;  ///< one per segment of sphere_path (none if already there)
  Eigen::Vector2d probe_end_um{0.0, 0.0};
  double probe_travel_um = 0.0;  ///< approach paths plus pushes
};

/// The plan to push spheres_um[sphere] to target_um with the probe starting at probe_start_um.
/// Errors: bad config or index, non-finite input, the target occupied (another sphere within a
/// diameter) or outside the workspace, no collision-free sphere path, an approach unreachable.
Expected<PushPlan> planPush(const PlannerConfig& cfg,
                            const std::vector<Eigen::Vector2d>& spheres_um, int sphere,
                            const Eigen::Vector2d& target_um,
                            const Eigen::Vector2d& probe_start_um);

struct PatternStep {
  int target = -1;
  PushPlan push;
};

struct PatternPlan {
  std::vector<PatternStep> steps;                 ///< in execution order
  std::vector<Eigen::Vector2d> final_spheres_um;  ///< every sphere after the last push
  std::optional<Path> home_path;                  ///< probe back home, if a home was given
  double probe_travel_um = 0.0;
};

/// Orders the pushes of an assignment (from assignSpheresToTargets) and plans each. A target
/// occupied by a sphere outside the assignment is refused (move that sphere first); no feasible
/// order within the budget is an error naming the targets left.
Expected<PatternPlan> planPattern(const PlannerConfig& cfg,
                                  const std::vector<Eigen::Vector2d>& spheres_um,
                                  const std::vector<Eigen::Vector2d>& targets_um,
                                  const Assignment& assignment,
                                  const Eigen::Vector2d& probe_start_um,
                                  const std::optional<Eigen::Vector2d>& home_um = std::nullopt);

}  // namespace umanip::plan
