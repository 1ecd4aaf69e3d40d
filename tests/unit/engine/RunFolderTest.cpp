// SPDX-License-Identifier: GPL-3.0-or-later
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <gtest/gtest.h>

#include "core/engine/RunFolder.h"
#include "tests/common/CommaDecimalLocale.h"

namespace umanip {
namespace {

namespace fs = std::filesystem;

std::string slurp(const fs::path& p) {
  std::ifstream f(p);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

TEST(RunFolderTest, WritesEachLineAsItGoes) {
  fs::path dir = fs::temp_directory_path() / "umanip_runfolder_test";
  fs::remove_all(dir);
  auto rf = RunFolder::create(dir / "nested");
  ASSERT_TRUE(rf) << rf.error().toString();
  RunFolder& f = **rf;
  ASSERT_TRUE(f.appendEvent({{"type", "a"}}).ok());
  // Flushed: another reader sees the line before the folder is closed.
  EXPECT_EQ(slurp(dir / "nested" / "events.jsonl"), "{\"type\":\"a\"}\n");
  ASSERT_TRUE(f.startSamples({"t_s", "u_px"}).ok());
  ASSERT_TRUE(f.appendSample({0.5, 12.25}).ok());
  ASSERT_TRUE(f.appendSample({1.0, std::nan("")}).ok());
  EXPECT_EQ(slurp(dir / "nested" / "samples.csv"), "t_s,u_px\n0.5,12.25\n1,nan\n");
  EXPECT_EQ(f.appendSample({1.0}).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(f.startSamples({"x"}).code(), ErrorCode::InvalidState);
  ASSERT_TRUE(f.writeJson("result.json", {{"ok", true}}).ok());
  EXPECT_FALSE(fs::exists(dir / "nested" / "result.json.tmp"));
  EXPECT_EQ(nlohmann::json::parse(slurp(dir / "nested" / "result.json"))["ok"], true);
  fs::remove_all(dir);
}

TEST(RunFolderTest, SamplesNeedAHeaderFirst) {
  fs::path dir = fs::temp_directory_path() / "umanip_runfolder_test2";
  auto rf = RunFolder::create(dir);
  ASSERT_TRUE(rf);
  EXPECT_EQ((*rf)->appendSample({1.0}).code(), ErrorCode::InvalidState);
  EXPECT_EQ((*rf)->startSamples({}).code(), ErrorCode::InvalidArgument);
  fs::remove_all(dir);
}

TEST(RunFolderTest, NumberedFoldersNeverShareAName) {
  fs::path parent = fs::temp_directory_path() / "umanip_runfolder_numbered";
  fs::remove_all(parent);
  auto a = RunFolder::createNumbered(parent, "2026-12-18T13-46-08Z");
  auto b = RunFolder::createNumbered(parent, "2026-12-18T13-46-08Z");
  auto c = RunFolder::createNumbered(parent, "2026-12-18T13-46-08Z");
  ASSERT_TRUE(a && b && c);
  EXPECT_EQ((*a)->dir().filename(), "2026-12-18T13-46-08Z");
  EXPECT_EQ((*b)->dir().filename(), "2026-12-18T13-46-08Z-2");
  EXPECT_EQ((*c)->dir().filename(), "2026-12-18T13-46-08Z-3");
  fs::remove_all(parent);
}

TEST(RunFolderTest, LongSamplesAreOneRowPerNumberWithoutTheLocale) {
  fs::path dir = fs::temp_directory_path() / "umanip_runfolder_long";
  fs::remove_all(dir);
  auto rf = RunFolder::create(dir);
  ASSERT_TRUE(rf);
  RunFolder& f = **rf;
  // Under a decimal-comma locale (a German desktop), the numbers keep their point.
  testing::CommaDecimalLocale comma;
  ASSERT_EQ(comma.error(), "");
  EXPECT_EQ(f.appendNamedSamples(0.0, 1, 0, {{"a", 1.0}}).code(), ErrorCode::InvalidState);
  ASSERT_TRUE(f.startSamples({"t_s", "tick", "task_id", "name", "value"}).ok());
  ASSERT_TRUE(f.appendNamedSamples(0.5, 3, 7, {{"stage.probe.x_um", 12.25}, {"e", 0.1}}).ok());
  EXPECT_EQ(f.appendNamedSamples(0.5, 3, 7, {{"bad,name", 1.0}}).code(),
            ErrorCode::InvalidArgument);
  EXPECT_EQ(slurp(dir / "samples.csv"),
            "t_s,tick,task_id,name,value\n0.5,3,7,stage.probe.x_um,12.25\n0.5,3,7,e,0.1\n");
  fs::remove_all(dir);
}

TEST(RunFolderTest, UncreatableFolderIsAnIoError) {
  auto rf = RunFolder::create("/proc/umanip_cannot_be_here");
  ASSERT_FALSE(rf);
  EXPECT_EQ(rf.error().code(), ErrorCode::Io);
  EXPECT_NE(rf.error().message().find("/proc/umanip_cannot_be_here"), std::string::npos);
}

}  // namespace
}  // namespace umanip
