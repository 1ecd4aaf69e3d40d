// SPDX-License-Identifier: GPL-3.0-or-later
// Planning a pattern (issue 17: cost as the work grows): 10, 100 and 500 targets on a square grid
// (pitch four sphere diameters) with 20 % more spheres than targets scattered round it (70 um
// spheres, none touching, none on a target), the probe starting at a corner.
//  - BM_AssignSpheres/N: the assignment alone (Hungarian, core/planning/Pattern.h).
//  - BM_PlanPattern/N: the assignment, the push order and every probe and sphere path
//    (planPattern, core/planning/PushPlanner.h), with the way home.
// Counters: pushes planned, probe travel. One thread.
#include <cmath>
#include <random>
#include <vector>

#include <benchmark/benchmark.h>

#include "core/planning/Pattern.h"
#include "core/planning/PushPlanner.h"

namespace {

using umanip::plan::PlannerConfig;

struct Problem {
  std::vector<Eigen::Vector2d> spheres;
  std::vector<Eigen::Vector2d> targets;
  Eigen::Vector2d probe{0.0, 0.0};
};

Problem problem(int n) {
  const PlannerConfig cfg;
  const double d = 2.0 * cfg.sphere_radius_um;
  const double pitch = 4.0 * d;
  const int side = static_cast<int>(std::ceil(std::sqrt(static_cast<double>(n))));
  Problem p;
  for (int k = 0; k < n; ++k) {
    p.targets.emplace_back((k % side) * pitch, (k / side) * pitch);
  }
  // Spheres in a square twice the grid's side round it.
  const double half = std::max(1.0, static_cast<double>(side)) * pitch;
  const Eigen::Vector2d centre = Eigen::Vector2d::Constant(0.5 * (side - 1) * pitch);
  std::mt19937_64 rng(17);
  std::uniform_real_distribution<double> u(-half, half);
  const int m = n + (n + 4) / 5;
  for (int tries = 0; static_cast<int>(p.spheres.size()) < m && tries < 1000000; ++tries) {
    const Eigen::Vector2d s = centre + Eigen::Vector2d(u(rng), u(rng));
    bool ok = true;
    for (const auto& o : p.spheres) {
      ok = ok && (o - s).norm() >= d + 30.0;
    }
    for (const auto& t : p.targets) {
      ok = ok && (t - s).norm() >= d + 30.0;
    }
    if (ok) {
      p.spheres.push_back(s);
    }
  }
  p.probe = centre + Eigen::Vector2d(-half - 200.0, -half - 200.0);
  return p;
}

void BM_AssignSpheres(benchmark::State& state) {
  const Problem p = problem(static_cast<int>(state.range(0)));
  const PlannerConfig cfg;
  double travel = 0.0;
  for (auto _ : state) {
    auto a = umanip::plan::assignSpheresToTargets(p.spheres, p.targets, 2.0 * cfg.sphere_radius_um);
    travel = a ? a->total_travel_um : -1.0;
    benchmark::DoNotOptimize(travel);
  }
  state.counters["targets"] = static_cast<double>(p.targets.size());
  state.counters["spheres"] = static_cast<double>(p.spheres.size());
  state.counters["sphere_travel_um"] = travel;
}
BENCHMARK(BM_AssignSpheres)->Arg(10)->Arg(100)->Arg(500)->Unit(benchmark::kMillisecond);

void BM_PlanPattern(benchmark::State& state) {
  const Problem p = problem(static_cast<int>(state.range(0)));
  PlannerConfig cfg;
  // A budget of ten plans a target: the order search must not run out on the large patterns.
  cfg.max_plan_evaluations = 10 * static_cast<int>(p.targets.size()) + 100;
  double steps = 0.0;
  double travel = 0.0;
  for (auto _ : state) {
    auto a = umanip::plan::assignSpheresToTargets(p.spheres, p.targets, 2.0 * cfg.sphere_radius_um);
    if (!a) {
      state.SkipWithError(a.error().message().c_str());
      return;
    }
    auto plan = umanip::plan::planPattern(cfg, p.spheres, p.targets, *a, p.probe, p.probe);
    if (!plan) {
      state.SkipWithError(plan.error().message().c_str());
      return;
    }
    steps = static_cast<double>(plan->steps.size());
    travel = plan->probe_travel_um;
    benchmark::DoNotOptimize(plan->steps.data());
  }
  state.counters["targets"] = static_cast<double>(p.targets.size());
  state.counters["pushes"] = steps;
  state.counters["probe_travel_um"] = travel;
}
BENCHMARK(BM_PlanPattern)->Arg(10)->Arg(100)->Arg(500)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
