// SPDX-License-Identifier: GPL-3.0-or-later
#include <cmath>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "devices/api/Clock.h"

namespace umanip {
namespace {

TEST(ManualClockTest, StartsWhereToldAndIsManual) {
  ManualClock c(Timestamp{5});
  EXPECT_EQ(c.now().count(), 5);
  EXPECT_TRUE(c.isManual());
  EXPECT_EQ(ManualClock().now().count(), 0);
}

TEST(ManualClockTest, AdvancesExactly) {
  ManualClock c;
  ASSERT_TRUE(c.advance(Duration{1'000'000}).ok());
  ASSERT_TRUE(c.advanceSeconds(0.5).ok());
  EXPECT_EQ(c.now().count(), 501'000'000);
  EXPECT_DOUBLE_EQ(c.nowSeconds(), 0.501);
  // 30 Hz for 3000 ticks sums without drift: integer nanoseconds.
  ManualClock d;
  const Duration period = fromSeconds(1.0 / 30.0);
  for (int i = 0; i < 3000; ++i) {
    ASSERT_TRUE(d.advance(period).ok());
  }
  EXPECT_EQ(d.now().count(), 3000 * period.count());
}

TEST(ManualClockTest, RefusesToGoBack) {
  ManualClock c(Timestamp{100});
  EXPECT_EQ(c.advance(Duration{-1}).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(c.advanceSeconds(-0.1).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(c.advanceSeconds(std::nan("")).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(c.set(Timestamp{99}).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(c.now().count(), 100);
  ASSERT_TRUE(c.set(Timestamp{100}).ok());
  ASSERT_TRUE(c.set(Timestamp{250}).ok());
  EXPECT_EQ(c.now().count(), 250);
}

TEST(ManualClockTest, ConcurrentAdvancesAreNotLost) {
  ManualClock c;
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&c] {
      for (int i = 0; i < 10000; ++i) {
        (void)c.advance(Duration{1});
      }
    });
  }
  for (auto& t : threads) {
    t.join();
  }
  EXPECT_EQ(c.now().count(), 40000);
}

TEST(SteadyClockTest, IsMonotonicAndNotManual) {
  SteadyClock c;
  EXPECT_FALSE(c.isManual());
  Timestamp a = c.now();
  Timestamp b = c.now();
  EXPECT_GE(b.count(), a.count());
  EXPECT_GE(a.count(), 0);
}

TEST(ClockTest, SecondsConversionsRoundTrip) {
  EXPECT_EQ(fromSeconds(1.5).count(), 1'500'000'000);
  EXPECT_DOUBLE_EQ(toSeconds(Duration{250'000'000}), 0.25);
  EXPECT_EQ(fromSeconds(1e-9).count(), 1);
}

}  // namespace
}  // namespace umanip
