// SPDX-License-Identifier: GPL-3.0-or-later
#include <gtest/gtest.h>

#include "core/perception/Perception.h"

namespace umanip {
namespace {

TEST(StageHistory, InterpolatesAParabolaBetweenTicks) {
  StageHistory h;
  // x = 5 t^2 um (t in s, ticks 10 ms apart): the quadratic interpolation is exact.
  for (int k = 0; k < 4; ++k) {
    const double t = 0.01 * k;
    h.record("probe", fromSeconds(t), {5.0 * t * t});
  }
  const auto p = h.positionAt("probe", fromSeconds(0.015));
  ASSERT_TRUE(p);
  EXPECT_NEAR((*p)[0], 5.0 * 0.015 * 0.015, 1e-12);
}

TEST(StageHistory, TwoRecordsANanosecondApartDoNotBlowUpTheInterpolation) {
  // Two ticks 1 ns apart (a duplicate tick) whose encoders differ by their 5 nm noise: the
  // parabola through them would reach ~1e4 um between the ticks before; linear stays within the
  // records.
  StageHistory h;
  const Timestamp t1 = fromSeconds(1.0 / 30.0);
  h.record("probe", Timestamp{0}, {0.0});
  h.record("probe", t1, {1.0});
  h.record("probe", t1 + Duration{1}, {1.005});
  const auto p = h.positionAt("probe", fromSeconds(0.5 / 30.0));
  ASSERT_TRUE(p);
  EXPECT_NEAR((*p)[0], 0.5, 1e-6);
}

}  // namespace
}  // namespace umanip
