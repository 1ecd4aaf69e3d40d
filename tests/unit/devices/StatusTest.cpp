// SPDX-License-Identifier: GPL-3.0-or-later
#include <cmath>
#include <set>
#include <string_view>

#include <gtest/gtest.h>

#include "devices/api/Checks.h"
#include "devices/api/Status.h"

namespace umanip {
namespace {

TEST(StatusTest, DefaultIsOk) {
  Status s;
  EXPECT_TRUE(s.ok());
  EXPECT_TRUE(static_cast<bool>(s));
  EXPECT_EQ(s.code(), ErrorCode::Ok);
  EXPECT_EQ(s.toString(), "ok");
}

TEST(StatusTest, ErrorCarriesCodeAndMessage) {
  Status s(ErrorCode::OutOfRange, "x_um=20000 is outside [0, 15000]");
  EXPECT_FALSE(s.ok());
  EXPECT_EQ(s.code(), ErrorCode::OutOfRange);
  EXPECT_EQ(s.toString(), "out_of_range: x_um=20000 is outside [0, 15000]");
}

TEST(StatusTest, WithContextPrefixesErrorsOnly) {
  Status e(ErrorCode::Timeout, "no answer");
  EXPECT_EQ(e.withContext("stage 'probe'").message(), "stage 'probe': no answer");
  EXPECT_EQ(e.withContext("stage 'probe'").code(), ErrorCode::Timeout);
  EXPECT_TRUE(Status().withContext("stage 'probe'").ok());
  EXPECT_EQ(Status().withContext("x").message(), "");
}

TEST(StatusTest, EveryCodeHasADistinctName) {
  std::set<std::string_view> names;
  for (int c = 0; c <= static_cast<int>(ErrorCode::Internal); ++c) {
    auto n = errorCodeName(static_cast<ErrorCode>(c));
    EXPECT_NE(n, "unknown");
    names.insert(n);
  }
  EXPECT_EQ(names.size(), static_cast<std::size_t>(ErrorCode::Internal) + 1);
}

TEST(StatusTest, MakeErrorRefusesOk) {
  EXPECT_EQ(makeError(ErrorCode::Ok, "x").code(), ErrorCode::Internal);
  EXPECT_EQ(makeError(ErrorCode::Busy, "x").code(), ErrorCode::Busy);
}

TEST(ExpectedTest, HoldsValueOrError) {
  Expected<int> v = 42;
  ASSERT_TRUE(v.hasValue());
  EXPECT_EQ(*v, 42);
  EXPECT_TRUE(v.status().ok());
  Expected<int> e = Status(ErrorCode::NotConnected, "gone");
  ASSERT_FALSE(e.hasValue());
  EXPECT_EQ(e.error().code(), ErrorCode::NotConnected);
  EXPECT_EQ(e.valueOr(7), 7);
  EXPECT_THROW((void)e.value(), std::bad_variant_access);
}

TEST(ExpectedTest, OkStatusBecomesInternalError) {
  Expected<int> e = Status();
  ASSERT_FALSE(e.hasValue());
  EXPECT_EQ(e.error().code(), ErrorCode::Internal);
}

TEST(ChecksTest, NamesFieldAndValue) {
  Status s = checkInRange("stage 'probe'", "x_um", 20000.0, 0.0, 15000.0);
  EXPECT_EQ(s.code(), ErrorCode::OutOfRange);
  EXPECT_EQ(s.message(), "stage 'probe': x_um=20000 is outside [0, 15000]");
  EXPECT_EQ(checkFinite("", "v", std::nan("")).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(checkFinite("", "v", std::nan("")).message(), "v=nan is not a finite number");
  EXPECT_EQ(checkPositive("cam", "exposure_us", 0.0).code(), ErrorCode::InvalidArgument);
  EXPECT_TRUE(checkInRange("", "z", 15000.0, 0.0, 15000.0).ok());
  EXPECT_TRUE(checkPositive("", "e", 0.5).ok());
  EXPECT_TRUE(checkNonNegative("", "lag_s", 0.0).ok());
  EXPECT_EQ(checkNonNegative("gains", "lag_s", -0.001).message(),
            "gains: lag_s=-0.001 must be finite and >= 0");
  EXPECT_EQ(checkNonNegative("", "a", INFINITY).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(formatNumber(0.1), "0.1");
}

}  // namespace
}  // namespace umanip
