// SPDX-License-Identifier: GPL-3.0-or-later
// Sphere-to-target assignment: optimal against brute force, and the refusals.
#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>

#include <gtest/gtest.h>

#include "core/planning/Pattern.h"

namespace umanip::plan {
namespace {

double bruteForce(const std::vector<Eigen::Vector2d>& spheres,
                  const std::vector<Eigen::Vector2d>& targets) {
  // Every injective map targets -> spheres: permutations of the spheres, first n entries.
  std::vector<int> idx(spheres.size());
  std::iota(idx.begin(), idx.end(), 0);
  double best = std::numeric_limits<double>::infinity();
  do {
    double c = 0.0;
    for (std::size_t t = 0; t < targets.size(); ++t) {
      c += (targets[t] - spheres[static_cast<std::size_t>(idx[t])]).norm();
    }
    best = std::min(best, c);
  } while (std::next_permutation(idx.begin(), idx.end()));
  return best;
}

TEST(Pattern, AssignmentMatchesBruteForceOnRandomCases) {
  std::mt19937 rng(20261212);
  std::uniform_real_distribution<double> pos(0.0, 1000.0);
  std::uniform_int_distribution<int> count(1, 7);
  for (int trial = 0; trial < 300; ++trial) {
    const int m = count(rng);
    const int n = std::uniform_int_distribution<int>(1, m)(rng);
    std::vector<Eigen::Vector2d> spheres, targets;
    for (int i = 0; i < m; ++i) {
      spheres.emplace_back(pos(rng), pos(rng));
    }
    while (static_cast<int>(targets.size()) < n) {
      const Eigen::Vector2d t(pos(rng), pos(rng));
      if (std::all_of(targets.begin(), targets.end(),
                      [&](const Eigen::Vector2d& o) { return (o - t).norm() >= 70.0; })) {
        targets.push_back(t);
      }
    }
    auto a = assignSpheresToTargets(spheres, targets, 70.0);
    ASSERT_TRUE(a) << a.error().toString();
    ASSERT_EQ(a->sphere_for_target.size(), targets.size());
    std::vector<int> used = a->sphere_for_target;
    std::sort(used.begin(), used.end());
    EXPECT_EQ(std::adjacent_find(used.begin(), used.end()), used.end()) << "a sphere used twice";
    double c = 0.0;
    for (std::size_t t = 0; t < targets.size(); ++t) {
      c += (targets[t] - spheres[static_cast<std::size_t>(a->sphere_for_target[t])]).norm();
    }
    EXPECT_NEAR(c, a->total_travel_um, 1e-9);
    EXPECT_NEAR(a->total_travel_um, bruteForce(spheres, targets), 1e-7) << "trial " << trial;
  }
}

TEST(Pattern, BeatsClosestFirstGreedy) {
  // Greedy "closest pair first" takes sphere 0 -> target 0 (95 um), then sphere 1 -> target 1
  // (300 um): 395 um. The optimum swaps them: 105 + 100 = 205 um.
  const std::vector<Eigen::Vector2d> spheres{{0, 0}, {200, 0}};
  const std::vector<Eigen::Vector2d> targets{{95, 0}, {-100, 0}};
  auto a = assignSpheresToTargets(spheres, targets, 70.0);
  ASSERT_TRUE(a);
  EXPECT_EQ(a->sphere_for_target, (std::vector<int>{1, 0}));
  EXPECT_NEAR(a->total_travel_um, 205.0, 1e-9);
}

TEST(Pattern, NoTargetsIsAnEmptyAssignment) {
  auto a = assignSpheresToTargets({{0, 0}}, {}, 70.0);
  ASSERT_TRUE(a);
  EXPECT_TRUE(a->sphere_for_target.empty());
}

TEST(Pattern, RefusesMoreTargetsThanSpheres) {
  auto a = assignSpheresToTargets({{0, 0}}, {{0, 0}, {200, 0}}, 70.0);
  ASSERT_FALSE(a);
  EXPECT_EQ(a.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(a.error().message().find("2 targets but only 1 spheres"), std::string::npos)
      << a.error().message();
}

TEST(Pattern, RefusesTargetsCloserThanADiameter) {
  auto a = assignSpheresToTargets({{0, 0}, {500, 0}}, {{0, 0}, {60, 0}}, 70.0);
  ASSERT_FALSE(a);
  EXPECT_NE(a.error().message().find("targets 0"), std::string::npos) << a.error().message();
  EXPECT_NE(a.error().message().find("closer than a sphere diameter"), std::string::npos);
  // Exactly touching is a legal (close-packed) pattern.
  EXPECT_TRUE(assignSpheresToTargets({{0, 0}, {500, 0}}, {{0, 0}, {70, 0}}, 70.0));
}

TEST(Pattern, RefusesNonFiniteInput) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  auto a = assignSpheresToTargets({{0, 0}, {nan, 0}}, {{0, 0}}, 70.0);
  ASSERT_FALSE(a);
  EXPECT_NE(a.error().message().find("sphere 1 is not finite"), std::string::npos);
  auto b = assignSpheresToTargets({{0, 0}}, {{0, std::numeric_limits<double>::infinity()}}, 70.0);
  ASSERT_FALSE(b);
  EXPECT_NE(b.error().message().find("target 0 is not finite"), std::string::npos);
  auto c = assignSpheresToTargets({{0, 0}}, {{0, 0}}, nan);
  ASSERT_FALSE(c);
  EXPECT_NE(c.error().message().find("sphere_diameter_um"), std::string::npos);
  EXPECT_FALSE(assignSpheresToTargets({{0, 0}}, {{0, 0}}, 0.0));
}

}  // namespace
}  // namespace umanip::plan
