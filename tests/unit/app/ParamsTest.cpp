// SPDX-License-Identifier: GPL-3.0-or-later
#include <gtest/gtest.h>

#include "app/session/Params.h"

namespace umanip {
namespace {

std::vector<ParamSpec> specs() {
  return {
      {"zoom", ParamType::Number, 1.0, 0.75, 11.25, {}, "", "total zoom"},
      {"frames", ParamType::Integer, 100, 1, 100000, {}, "", "frames"},
      {"axis", ParamType::Text, "x", -INFINITY, INFINITY, {"x", "y", "xy"}, "", ""},
      {"noise", ParamType::Bool, true, -INFINITY, INFINITY, {}, "", ""},
  };
}

TEST(ParamsTest, DefaultsFillUnsetKeys) {
  auto p = parseParams(specs(), {});
  ASSERT_TRUE(p) << p.error().toString();
  EXPECT_DOUBLE_EQ(p->number("zoom"), 1.0);
  EXPECT_EQ(p->integer("frames"), 100);
  EXPECT_EQ(p->text("axis"), "x");
  EXPECT_TRUE(p->flag("noise"));
  EXPECT_FALSE(p->wasSet("zoom"));
}

TEST(ParamsTest, ParsesEachType) {
  auto p = parseParams(specs(), {"zoom=4", "frames=20", "axis=xy", "noise=false"});
  ASSERT_TRUE(p) << p.error().toString();
  EXPECT_DOUBLE_EQ(p->number("zoom"), 4.0);
  EXPECT_EQ(p->integer("frames"), 20);
  EXPECT_EQ(p->text("axis"), "xy");
  EXPECT_FALSE(p->flag("noise"));
  EXPECT_TRUE(p->wasSet("zoom"));
  EXPECT_EQ(p->toJson()["frames"], 20);
}

TEST(ParamsTest, UnknownKeyNamesKeyAndKnownOnes) {
  auto p = parseParams(specs(), {"zom=4"});
  ASSERT_FALSE(p);
  EXPECT_EQ(p.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(p.error().message().find("unknown key 'zom'"), std::string::npos);
  EXPECT_NE(p.error().message().find("zoom"), std::string::npos);
}

TEST(ParamsTest, OutOfRangeNamesKeyValueAndRange) {
  auto p = parseParams(specs(), {"zoom=12"});
  ASSERT_FALSE(p);
  EXPECT_EQ(p.error().code(), ErrorCode::OutOfRange);
  EXPECT_EQ(p.error().message(), "--set zoom=12: out of range [0.75, 11.25]");
}

TEST(ParamsTest, WrongTypesAreRefused) {
  for (const char* bad : {"zoom=abc", "zoom=", "zoom=1.5x", "zoom=nan", "frames=2.5", "axis=z",
                          "noise=maybe", "=3", "zoom"}) {
    auto p = parseParams(specs(), {bad});
    ASSERT_FALSE(p) << bad;
    EXPECT_NE(p.error().code(), ErrorCode::Ok);
    EXPECT_NE(p.error().message().find("--set"), std::string::npos) << p.error().message();
  }
}

TEST(ParamsTest, DescribeListsEveryParameter) {
  std::string d = describeParams(specs());
  EXPECT_NE(d.find("zoom  number in [0.75, 11.25]"), std::string::npos) << d;
  EXPECT_NE(d.find("axis  text one of x|y|xy"), std::string::npos) << d;
}

}  // namespace
}  // namespace umanip
