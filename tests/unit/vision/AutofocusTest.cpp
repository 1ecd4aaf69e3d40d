// SPDX-License-Identifier: GPL-3.0-or-later
#include <cmath>
#include <limits>
#include <vector>

#include <gtest/gtest.h>

#include "core/vision/Autofocus.h"

namespace umanip::vision {
namespace {

/// The smallest n >= 3 with F_n >= ratio (F_1 = F_2 = 1), computed independently of the search.
int fibonacciIndex(double ratio) {
  long long f1 = 1;
  long long f2 = 2;  // F_2, F_3
  int n = 3;
  while (static_cast<double>(f2) < ratio) {
    const long long f3 = f1 + f2;
    f1 = f2;
    f2 = f3;
    ++n;
  }
  return n;
}

Expected<double> quadraticPeak(double x, double peak) {
  return -(x - peak) * (x - peak);
}

TEST(FibonacciSearch, FindsThePeakOfAParabolaWithinTheResolution) {
  for (double peak : {-3.7, 0.0, 1.23456, 42.0, 99.99}) {
    for (double res : {1.0, 0.1, 0.013}) {
      auto r =
          fibonacciMaximize([peak](double x) { return quadraticPeak(x, peak); }, -10.0, 110.0, res);
      ASSERT_TRUE(r) << r.error().toString();
      EXPECT_LE(std::abs(r->best_x - peak), r->step) << "peak " << peak << " res " << res;
      EXPECT_LE(r->step, res);
      EXPECT_EQ(r->evaluations, fibonacciIndex(120.0 / res) - 2);
      EXPECT_EQ(static_cast<int>(r->history.size()), r->evaluations);
    }
  }
}

TEST(FibonacciSearch, EvaluationCountIsTheFibonacciBound) {
  // 1750 um range at 5 um resolution (the thesis's sweep step): 350 <= F_14 = 377, 12 probes,
  // where the thesis's 5 um sweep takes 351 images.
  auto s = FibonacciSearch::create(0.0, 1750.0, 5.0);
  ASSERT_TRUE(s);
  EXPECT_EQ(s->plannedEvaluations(), 12);
  EXPECT_DOUBLE_EQ(s->stepSize(), 1750.0 / 377.0);
  // Exactly F_n = ratio: n stays at that index (F_6 = 8).
  auto e = FibonacciSearch::create(0.0, 8.0, 1.0);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->plannedEvaluations(), 4);
  EXPECT_DOUBLE_EQ(e->stepSize(), 1.0);
  // A range of at most two resolutions: the centre, one evaluation.
  auto tiny = fibonacciMaximize([](double x) { return quadraticPeak(x, 0.2); }, 0.0, 1.0, 0.6);
  ASSERT_TRUE(tiny);
  EXPECT_EQ(tiny->evaluations, 1);
  EXPECT_DOUBLE_EQ(tiny->best_x, 0.5);
}

TEST(FibonacciSearch, ReusesOneInteriorPointPerIteration) {
  auto s = FibonacciSearch::create(0.0, 1.0, 1.0 / 89.0);  // F_11 = 89: 9 probes
  ASSERT_TRUE(s);
  std::vector<double> probes;
  while (auto x = s->nextProbe()) {
    const auto [lo, hi] = s->interval();
    EXPECT_GE(*x, lo);
    EXPECT_LE(*x, hi);
    probes.push_back(*x);
    ASSERT_TRUE(s->report(*x, std::exp(-(*x - 0.3) * (*x - 0.3))));
  }
  ASSERT_EQ(probes.size(), 9U);
  // The first two probes are the golden-section-like points 34/89 and 55/89.
  EXPECT_NEAR(probes[0], 34.0 / 89.0, 1e-12);
  EXPECT_NEAR(probes[1], 55.0 / 89.0, 1e-12);
  // Every probe is new (one evaluation per bracket, the other point reused).
  for (std::size_t i = 0; i < probes.size(); ++i) {
    for (std::size_t j = i + 1; j < probes.size(); ++j) {
      EXPECT_GT(std::abs(probes[i] - probes[j]), 1e-9) << i << " " << j;
    }
  }
  const auto [lo, hi] = s->interval();
  EXPECT_NEAR(hi - lo, 2.0 / 89.0, 1e-12);
  EXPECT_NEAR(s->best(), 0.5 * (lo + hi), 1e-12);
  EXPECT_LE(std::abs(s->best() - 0.3), 1.0 / 89.0);
  EXPECT_NEAR(s->bestValue(), std::exp(-(s->best() - 0.3) * (s->best() - 0.3)), 1e-15);
}

TEST(FibonacciSearch, AsymmetricAndNonSmoothPeaks) {
  // A skewed peak: steep on the left, shallow on the right; and a cusp |x - p|.
  const double p = 7.31;
  auto skew = [p](double x) -> Expected<double> {
    return x < p ? -50.0 * (p - x) : -0.02 * (x - p) * (x - p);
  };
  auto cusp = [p](double x) -> Expected<double> { return -std::abs(x - p); };
  for (const auto& f : {std::function<Expected<double>(double)>(skew),
                        std::function<Expected<double>(double)>(cusp)}) {
    auto r = fibonacciMaximize(f, 0.0, 30.0, 0.05);
    ASSERT_TRUE(r);
    EXPECT_LE(std::abs(r->best_x - p), r->step);
    EXPECT_EQ(r->evaluations, fibonacciIndex(30.0 / 0.05) - 2);
  }
}

TEST(FibonacciSearch, MaximumAtAnEdge) {
  // Monotonic functions: the maximiser is an end of the interval.
  auto up = fibonacciMaximize([](double x) -> Expected<double> { return x; }, 2.0, 5.0, 0.01);
  ASSERT_TRUE(up);
  EXPECT_LE(5.0 - up->best_x, up->step + 1e-12);
  EXPECT_GE(up->best_x, 2.0);
  auto down = fibonacciMaximize([](double x) -> Expected<double> { return -x; }, 2.0, 5.0, 0.01);
  ASSERT_TRUE(down);
  EXPECT_LE(down->best_x - 2.0, down->step + 1e-12);
  EXPECT_LE(down->best_x, 5.0);
  EXPECT_EQ(up->evaluations, down->evaluations);
}

TEST(FibonacciSearch, FlatFunctionStaysInsideAndCountsTheSame) {
  // Every point is a maximiser; ties keep the upper probe, so the bracket ends at the top.
  auto r = fibonacciMaximize([](double) -> Expected<double> { return 3.0; }, -1.0, 1.0, 0.01);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->evaluations, fibonacciIndex(200.0) - 2);
  EXPECT_DOUBLE_EQ(r->best_value, 3.0);
  EXPECT_NEAR(r->best_x, 1.0 - r->step, 1e-12);
  // A plateau: any point of it is right; the result must be on it.
  auto plateau = fibonacciMaximize(
      [](double x) -> Expected<double> { return std::min(0.0, -(std::abs(x - 0.2) - 0.1)); }, -1.0,
      1.0, 0.01);
  ASSERT_TRUE(plateau);
  EXPECT_LE(std::abs(plateau->best_x - 0.2), 0.1 + plateau->step);
}

TEST(FibonacciSearch, BadInputIsAnError) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  for (auto [a, b, res] :
       {std::tuple{1.0, 1.0, 0.1}, std::tuple{2.0, 1.0, 0.1}, std::tuple{0.0, 1.0, 0.0},
        std::tuple{0.0, 1.0, -1.0}, std::tuple{0.0, 1.0, nan}, std::tuple{0.0, 1.0, inf},
        std::tuple{nan, 1.0, 0.1}, std::tuple{0.0, inf, 0.1}, std::tuple{0.0, 1.0, 1e-300}}) {
    auto s = FibonacciSearch::create(a, b, res);
    ASSERT_FALSE(s) << a << " " << b << " " << res;
    EXPECT_EQ(s.error().code(), ErrorCode::InvalidArgument);
  }
  EXPECT_NE(FibonacciSearch::create(2.0, 1.0, 0.1).error().message().find("a=2"),
            std::string::npos);
  EXPECT_NE(FibonacciSearch::create(0.0, 1.0, -1.0).error().message().find("resolution=-1"),
            std::string::npos);

  auto s = FibonacciSearch::create(0.0, 10.0, 0.1);
  ASSERT_TRUE(s);
  const double x = *s->nextProbe();
  // A point that was not asked, and a NaN value: refused, nothing changes.
  Status wrong = s->report(x + 0.5, 1.0);
  EXPECT_EQ(wrong.code(), ErrorCode::InvalidArgument);
  EXPECT_NE(wrong.message().find("asked"), std::string::npos);
  EXPECT_EQ(s->report(x, nan).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(s->report(x, inf).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(s->evaluations(), 0);
  EXPECT_DOUBLE_EQ(*s->nextProbe(), x);
  EXPECT_TRUE(std::isnan(s->bestValue()));
  ASSERT_TRUE(s->report(x, 1.0));
  EXPECT_EQ(s->evaluations(), 1);
  EXPECT_DOUBLE_EQ(s->best(), x);
  // Finish, then a report after the end is refused.
  while (auto p = s->nextProbe()) {
    ASSERT_TRUE(s->report(*p, -std::abs(*p - 4.0)));
  }
  EXPECT_TRUE(s->done());
  EXPECT_EQ(s->report(4.0, 1.0).code(), ErrorCode::InvalidState);
  // An error of the function is passed on with the probe's x.
  auto failed = fibonacciMaximize(
      [](double) -> Expected<double> { return makeError(ErrorCode::Timeout, "no frame"); }, 0.0,
      1.0, 0.1);
  ASSERT_FALSE(failed);
  EXPECT_EQ(failed.error().code(), ErrorCode::Timeout);
  EXPECT_NE(failed.error().message().find("no frame"), std::string::npos);
  auto nan_f = fibonacciMaximize([nan](double) -> Expected<double> { return nan; }, 0.0, 1.0, 0.1);
  ASSERT_FALSE(nan_f);
  EXPECT_EQ(nan_f.error().code(), ErrorCode::InvalidArgument);
}

}  // namespace
}  // namespace umanip::vision
