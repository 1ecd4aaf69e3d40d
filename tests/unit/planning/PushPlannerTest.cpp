// SPDX-License-Identifier: GPL-3.0-or-later
// Push planning: probe and sphere paths checked by sampling against obstacle disks the test builds
// itself from the config (not the planner's own disks), blocked pushes split into legs, pattern
// order, refusals.
#include <cmath>
#include <limits>
#include <random>

#include <gtest/gtest.h>

#include "core/planning/PushPlanner.h"

namespace umanip::plan {
namespace {

using V = Eigen::Vector2d;

PlannerConfig config() {
  PlannerConfig c;
  c.sphere_radius_um = 35.0;
  c.probe_radius_um = 5.0;
  c.approach_margin_um = 10.0;
  c.clearance_um = 10.0;
  return c;
}

/// Smallest distance from `centre` over points sampled every 0.05 um along the polyline.
double minSampledDistance(const std::vector<V>& pts, const V& centre) {
  double best = std::numeric_limits<double>::infinity();
  for (std::size_t i = 1; i < pts.size(); ++i) {
    const double len = (pts[i] - pts[i - 1]).norm();
    const int n = std::max(1, static_cast<int>(std::ceil(len / 0.05)));
    for (int k = 0; k <= n; ++k) {
      const V p = pts[i - 1] + (pts[i] - pts[i - 1]) * (static_cast<double>(k) / n);
      best = std::min(best, (p - centre).norm());
    }
  }
  return best;
}

/// The path keeps `radius` from `centre`, except that it may stay as close as it starts (from
/// `start`, by default the path's first point).
void expectClear(const std::vector<V>& pts, const V& centre, double radius, const char* what,
                 int index, const V* start = nullptr) {
  ASSERT_GE(pts.size(), 2u);
  const double allowed = std::min(radius, ((start ? *start : pts.front()) - centre).norm()) - 1e-5;
  EXPECT_GE(minSampledDistance(pts, centre), allowed)
      << what << " comes too close to sphere " << index << " at (" << centre.transpose() << ")";
}

/// Every leg of a push against the spheres as they are (the pushed one moving).
void expectPushClear(const PlannerConfig& c, std::vector<V> spheres, const PushPlan& plan) {
  const double rs = c.sphere_radius_um;
  const double contact = c.probe_radius_um + rs;
  const auto i = static_cast<std::size_t>(plan.sphere);
  ASSERT_FALSE(plan.legs.empty());
  const V push_start = plan.legs.front().sphere_from_um;
  EXPECT_LT((plan.legs.back().sphere_to_um - plan.target_um).norm(), 1e-9);
  for (const PushLeg& leg : plan.legs) {
    spheres[i] = leg.sphere_from_um;
    const V u = leg.direction;
    EXPECT_NEAR(u.norm(), 1.0, 1e-12);
    EXPECT_NEAR(
        (leg.approach_um - (leg.sphere_from_um - (contact + c.approach_margin_um) * u)).norm(), 0.0,
        1e-9);
    EXPECT_NEAR((leg.contact_um - leg.sphere_from_um).norm(), contact, 1e-9);
    EXPECT_LT((leg.probe_path.points_um.back() - leg.approach_um).norm(), 1e-9);
    for (std::size_t j = 0; j < spheres.size(); ++j) {
      const double probe_r =
          contact + (j == i ? std::min(c.clearance_um, c.approach_margin_um / 2) : c.clearance_um);
      expectClear(leg.probe_path.points_um, spheres[j], probe_r, "probe approach",
                  static_cast<int>(j));
      if (j == i) {
        continue;
      }
      // The sphere may end closer than the clearance to a neighbour at a close-packed target,
      // never closer than touching.
      const double to_target = (plan.target_um - spheres[j]).norm();
      expectClear({leg.sphere_from_um, leg.sphere_to_um}, spheres[j],
                  std::min(2 * rs + c.clearance_um, std::max(2 * rs, to_target)), "sphere",
                  static_cast<int>(j), &push_start);
      expectClear({leg.approach_um, leg.probe_end_um}, spheres[j], contact + c.clearance_um,
                  "probe pushing", static_cast<int>(j));
    }
  }
}

std::vector<V> randomSpheres(std::mt19937& rng, int n, double size, double min_gap) {
  std::uniform_real_distribution<double> pos(0.0, size);
  std::vector<V> out;
  while (static_cast<int>(out.size()) < n) {
    const V p(pos(rng), pos(rng));
    bool ok = true;
    for (const V& o : out) {
      ok = ok && (o - p).norm() >= min_gap;
    }
    if (ok) {
      out.push_back(p);
    }
  }
  return out;
}

TEST(PushPlanner, ProbePathIsStraightWhenFree) {
  auto p = planProbePath(config(), {{0, 300}}, {0, 0}, {500, 0});
  ASSERT_TRUE(p) << p.error().toString();
  ASSERT_EQ(p->points_um.size(), 2u);
  EXPECT_NEAR(p->length_um, 500.0, 1e-9);
}

TEST(PushPlanner, ProbeDetourBeatsTheThesisRectangle) {
  const PlannerConfig c = config();
  const double R = c.probe_radius_um + c.sphere_radius_um + c.clearance_um;  // 50 um
  auto p = planProbePath(c, {{0, 0}}, {-300, 0}, {300, 0});
  ASSERT_TRUE(p) << p.error().toString();
  EXPECT_GT(p->points_um.size(), 2u);
  expectClear(p->points_um, {0, 0}, R, "probe", 0);
  // Thesis 3.3.1: a rectangle around twice the obstacle's size (half-side h = 2R), reached
  // diagonally: 2 sqrt((300 - h)^2 + h^2) + 2h.
  const double h = 2 * R;
  const double rectangle = 2 * std::hypot(300 - h, h) + 2 * h;
  EXPECT_LT(p->length_um, rectangle);
  EXPECT_LT(p->length_um, 600.0 * 1.05);  // a few % over straight for a 50 um disk at 300 um
}

TEST(PushPlanner, ThesisRectangleDetourIsCollisionFreeAndNoShorter) {
  PlannerConfig c = config();
  const double R = c.probe_radius_um + c.sphere_radius_um + c.clearance_um;
  const std::vector<V> obstacles{{0, 0}, {160, 30}};
  auto ours = planProbePath(c, obstacles, {-300, 0}, {400, 0});
  c.detour = Detour::ThesisRectangle;
  auto thesis = planProbePath(c, obstacles, {-300, 0}, {400, 0});
  ASSERT_TRUE(ours) << ours.error().toString();
  ASSERT_TRUE(thesis) << thesis.error().toString();
  EXPECT_GT(thesis->points_um.size(), 2u);
  for (std::size_t j = 0; j < obstacles.size(); ++j) {
    expectClear(thesis->points_um, obstacles[j], R, "thesis", static_cast<int>(j));
  }
  // The corners of a square of half-side 2 sphere radii: never shorter than the shortest route.
  EXPECT_GE(thesis->length_um, ours->length_um - 1e-9);
}

TEST(PushPlanner, GridCentreIsFilledFirst) {
  // A 3x3 grid at two diameters, the spheres on a circle round it: the centre, enclosed by the
  // eight others, is pushed first; every push clear of the spheres as they are then.
  PlannerConfig c = config();
  std::vector<V> targets;
  for (int i = -1; i <= 1; ++i) {
    for (int j = -1; j <= 1; ++j) {
      targets.emplace_back(140.0 * i, 140.0 * j);
    }
  }
  std::vector<V> spheres;
  for (int k = 0; k < 9; ++k) {
    const double a = 2.0 * M_PI * k / 9.0;
    spheres.emplace_back(600.0 * std::cos(a), 600.0 * std::sin(a));
  }
  auto a = assignSpheresToTargets(spheres, targets, 2 * c.sphere_radius_um);
  ASSERT_TRUE(a);
  auto plan = planPattern(c, spheres, targets, *a, {0, -800});
  ASSERT_TRUE(plan) << plan.error().toString();
  ASSERT_EQ(plan->steps.size(), 9u);
  EXPECT_EQ(plan->steps.front().target, 4);
  std::vector<V> now = spheres;
  for (const PatternStep& st : plan->steps) {
    expectPushClear(c, now, st.push);
    now[static_cast<std::size_t>(st.push.sphere)] = targets[static_cast<std::size_t>(st.target)];
  }
}

TEST(PushPlanner, RandomProbePathsNeverEnterInflatedObstacles) {
  const PlannerConfig c = config();
  const double R = c.probe_radius_um + c.sphere_radius_um + c.clearance_um;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> pos(0.0, 1000.0);
  int planned = 0;
  for (int trial = 0; trial < 60; ++trial) {
    const std::vector<V> spheres = randomSpheres(rng, 15, 1000.0, 75.0);
    V start, goal;
    const auto free = [&](const V& p) {
      for (const V& s : spheres) {
        if ((p - s).norm() < R) {
          return false;
        }
      }
      return true;
    };
    do {
      start = V(pos(rng), pos(rng));
    } while (!free(start));
    do {
      goal = V(pos(rng), pos(rng));
    } while (!free(goal));
    auto p = planProbePath(c, spheres, start, goal);
    if (!p) {
      continue;  // a goal walled in by spheres; collision-freedom is what is tested here
    }
    ++planned;
    EXPECT_LT((p->points_um.front() - start).norm(), 1e-12);
    EXPECT_LT((p->points_um.back() - goal).norm(), 1e-12);
    for (std::size_t j = 0; j < spheres.size(); ++j) {
      expectClear(p->points_um, spheres[j], R, "probe", static_cast<int>(j));
    }
  }
  EXPECT_GE(planned, 50);
}

TEST(PushPlanner, StraightPushIsOneLeg) {
  const PlannerConfig c = config();
  const std::vector<V> spheres{{0, 0}, {0, 400}};
  auto p = planPush(c, spheres, 0, {300, 0}, {-200, 100});
  ASSERT_TRUE(p) << p.error().toString();
  ASSERT_EQ(p->legs.size(), 1u);
  EXPECT_NEAR((p->legs[0].approach_um - V(-50, 0)).norm(), 0.0, 1e-9);
  EXPECT_NEAR((p->legs[0].contact_um - V(-40, 0)).norm(), 0.0, 1e-9);
  EXPECT_NEAR((p->probe_end_um - V(260, 0)).norm(), 0.0, 1e-9);
  expectPushClear(c, spheres, *p);
}

TEST(PushPlanner, ProbeGoesRoundThePushedSphereToGetBehindIt) {
  const PlannerConfig c = config();
  const std::vector<V> spheres{{0, 0}};
  // The probe starts on the target side: it must go round the sphere, not through it.
  auto p = planPush(c, spheres, 0, {300, 0}, {200, 0});
  ASSERT_TRUE(p) << p.error().toString();
  ASSERT_EQ(p->legs.size(), 1u);
  EXPECT_GT(p->legs[0].probe_path.points_um.size(), 2u);
  expectPushClear(c, spheres, *p);
}

TEST(PushPlanner, BlockedStraightPushGetsLegs) {
  const PlannerConfig c = config();
  const std::vector<V> spheres{{0, 0}, {300, 0}, {300, 500}};
  auto p = planPush(c, spheres, 0, {600, 0}, {-100, 0});
  ASSERT_TRUE(p) << p.error().toString();
  // Over the obstacle and back down: two legs (not a walk round its polygon), 4 % longer.
  EXPECT_EQ(p->legs.size(), 2u);
  EXPECT_GT(p->sphere_path.length_um, 600.0);
  EXPECT_LT(p->sphere_path.length_um, 630.0);
  expectPushClear(c, spheres, *p);
}

TEST(PushPlanner, NeverPushesTowardTheProbesBody) {
  // The probe points along +x (its body lies behind the tip, toward -x): a push to -x would
  // put the body over the sphere, so the sphere goes round by legs within 120 deg of +x.
  PlannerConfig c = config();
  c.probe_axis = V(1.0, 0.0);
  const std::vector<V> spheres{{0, 0}, {0, 400}};
  auto p = planPush(c, spheres, 0, {-300, 0}, {500, 100});
  ASSERT_TRUE(p) << p.error().toString();
  EXPECT_GE(p->legs.size(), 2u);
  for (const PushLeg& leg : p->legs) {
    EXPECT_GE(leg.direction.dot(*c.probe_axis), std::cos(120.0 * M_PI / 180.0) - 1e-9);
  }
  EXPECT_LT((p->sphere_path.points_um.back() - V(-300, 0)).norm(), 1e-9);
  expectPushClear(c, spheres, *p);
  // Along the axis and across it, one straight leg as before.
  auto ahead = planPush(c, spheres, 0, {300, 0}, {-200, 100});
  ASSERT_TRUE(ahead);
  EXPECT_EQ(ahead->legs.size(), 1u);
  c.probe_axis = V(2.0, 0.0);
  EXPECT_FALSE(validateConfig(c));
}

TEST(PushPlanner, RandomPushesAreCollisionFree) {
  const PlannerConfig c = config();
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> pos(0.0, 1200.0);
  int planned = 0, multi_leg = 0;
  for (int trial = 0; trial < 40; ++trial) {
    const std::vector<V> spheres = randomSpheres(rng, 10, 1200.0, 80.0);
    V target;
    bool ok = false;
    while (!ok) {
      target = V(pos(rng), pos(rng));
      ok = true;
      for (std::size_t j = 1; j < spheres.size(); ++j) {
        ok = ok && (target - spheres[j]).norm() >= 2 * c.sphere_radius_um + c.clearance_um;
      }
    }
    auto p = planPush(c, spheres, 0, target, {-100, -100});
    if (!p) {
      continue;
    }
    ++planned;
    multi_leg += p->legs.size() > 1 ? 1 : 0;
    expectPushClear(c, spheres, *p);
  }
  EXPECT_GE(planned, 30);
  EXPECT_GE(multi_leg, 1);
}

TEST(PushPlanner, ThreeSpheresIntoALine) {
  // Thesis 5.1.2: three spheres pushed so that their centres lie on one line.
  PlannerConfig c = config();
  c.workspace_um = Eigen::AlignedBox2d(V(-500, -500), V(1500, 1500));
  const std::vector<V> spheres{{100, 700}, {600, 150}, {900, 800}, {400, 400}};
  const std::vector<V> targets{{300, 1000}, {450, 1000}, {600, 1000}};
  auto a = assignSpheresToTargets(spheres, targets, 2 * c.sphere_radius_um);
  ASSERT_TRUE(a);
  auto plan = planPattern(c, spheres, targets, *a, {-300, -300}, V(-300, -300));
  ASSERT_TRUE(plan) << plan.error().toString();
  ASSERT_EQ(plan->steps.size(), 3u);
  ASSERT_TRUE(plan->home_path);
  std::vector<V> now = spheres;
  for (const PatternStep& st : plan->steps) {
    expectPushClear(c, now, st.push);
    now[static_cast<std::size_t>(st.push.sphere)] = targets[static_cast<std::size_t>(st.target)];
  }
  for (std::size_t t = 0; t < targets.size(); ++t) {
    EXPECT_LT(
        (plan->final_spheres_um[static_cast<std::size_t>(a->sphere_for_target[t])] - targets[t])
            .norm(),
        1e-9);
  }
  for (std::size_t j = 0; j < now.size(); ++j) {
    expectClear(plan->home_path->points_um, now[j],
                c.probe_radius_um + c.sphere_radius_um + c.clearance_um, "home",
                static_cast<int>(j));
  }
}

TEST(PushPlanner, DenseFieldPatternIsCollisionFree) {
  // 30 spheres scattered over 1.5 mm, five of them pushed into a row: every push checked against
  // the spheres as they are at that moment (placed ones at their targets).
  PlannerConfig c = config();
  std::mt19937 rng(3);
  const std::vector<V> spheres = randomSpheres(rng, 30, 1500.0, 90.0);
  std::vector<V> targets;
  for (int k = 0; k < 5; ++k) {
    targets.emplace_back(450.0 + 150.0 * k, 1700.0);
  }
  auto a = assignSpheresToTargets(spheres, targets, 2 * c.sphere_radius_um);
  ASSERT_TRUE(a);
  auto plan = planPattern(c, spheres, targets, *a, {-200, -200}, V(-200, -200));
  ASSERT_TRUE(plan) << plan.error().toString();
  std::vector<V> now = spheres;
  for (const PatternStep& st : plan->steps) {
    expectPushClear(c, now, st.push);
    now[static_cast<std::size_t>(st.push.sphere)] = targets[static_cast<std::size_t>(st.target)];
  }
}

TEST(PushPlanner, OccupiedTargetWaitsForItsOccupant) {
  const PlannerConfig c = config();
  // Sphere 0 goes to (300, 0), where sphere 1 sits; sphere 1 goes to (300, 300).
  const std::vector<V> spheres{{0, 0}, {300, 0}};
  const std::vector<V> targets{{300, 0}, {300, 300}};
  Assignment a;
  a.sphere_for_target = {0, 1};
  EXPECT_FALSE(planPush(c, spheres, 0, targets[0], {-100, 0}));
  auto plan = planPattern(c, spheres, targets, a, {-100, 0});
  ASSERT_TRUE(plan) << plan.error().toString();
  ASSERT_EQ(plan->steps.size(), 2u);
  EXPECT_EQ(plan->steps[0].target, 1);
  EXPECT_EQ(plan->steps[1].target, 0);
}

TEST(PushPlanner, CloseNeighboursAndTouchingSpheres) {
  const PlannerConfig c = config();
  // Two spheres touching: sphere 0 can be pushed away from sphere 1 (the probe gets behind it
  // from the free side), and a close-packed target next to a placed sphere is reachable.
  const std::vector<V> spheres{{0, 0}, {70, 0}, {500, 0}};
  auto p = planPush(c, spheres, 0, {-300, 0}, {-300, 200});
  ASSERT_TRUE(p) << p.error().toString();
  expectPushClear(c, spheres, *p);
  auto q = planPush(c, spheres, 0, {430, 0}, {-300, 200});  // touching sphere 2 at the end
  ASSERT_TRUE(q) << q.error().toString();
  expectPushClear(c, spheres, *q);
}

TEST(PushPlanner, Refusals) {
  const PlannerConfig c = config();
  const std::vector<V> spheres{{0, 0}, {300, 0}};
  const double nan = std::numeric_limits<double>::quiet_NaN();
  auto occupied = planPush(c, spheres, 0, {320, 0}, {-100, 0});
  ASSERT_FALSE(occupied);
  EXPECT_NE(occupied.error().message().find("occupied by sphere 1"), std::string::npos)
      << occupied.error().message();
  EXPECT_FALSE(planPush(c, spheres, 2, {0, 300}, {-100, 0}));
  EXPECT_FALSE(planPush(c, spheres, 0, {nan, 300}, {-100, 0}));
  EXPECT_FALSE(planPush(c, {{0, 0}, {nan, 0}}, 0, {0, 300}, {-100, 0}));
  PlannerConfig bad = c;
  bad.sphere_radius_um = -1;
  auto b = planPush(bad, spheres, 0, {0, 300}, {-100, 0});
  ASSERT_FALSE(b);
  EXPECT_NE(b.error().message().find("sphere_radius_um=-1"), std::string::npos);
  bad = c;
  bad.clearance_um = nan;
  EXPECT_FALSE(validateConfig(bad));
  // Probe goal inside a sphere's clearance.
  auto g = planProbePath(c, spheres, {-200, 0}, {310, 0});
  ASSERT_FALSE(g);
  EXPECT_NE(g.error().message().find("sphere 1"), std::string::npos);
  // A sphere walled in by a ring of others cannot be pushed out.
  std::vector<V> ring{{0, 0}};
  for (int k = 0; k < 8; ++k) {
    const double a = k * 2 * 3.14159265358979 / 8;
    ring.emplace_back(85 * std::cos(a), 85 * std::sin(a));
  }
  auto w = planPush(c, ring, 0, {600, 0}, {-400, 0});
  ASSERT_FALSE(w);
  // A spare sphere on a target.
  Assignment as;
  as.sphere_for_target = {0};
  auto s = planPattern(c, spheres, {{300, 10}}, as, {-100, 0});
  ASSERT_FALSE(s);
  EXPECT_NE(s.error().message().find("not in the pattern"), std::string::npos);
  // Outside the workspace.
  PlannerConfig ws = c;
  ws.workspace_um = Eigen::AlignedBox2d(V(-100, -100), V(100, 100));
  EXPECT_FALSE(planPush(ws, spheres, 0, {500, 500}, {-90, 0}));
}

}  // namespace
}  // namespace umanip::plan
