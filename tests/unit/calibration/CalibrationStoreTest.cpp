// SPDX-License-Identifier: GPL-3.0-or-later
// The calibration store: records survive a new session field for field, lookups by zoom, nothing is
// ever overwritten, bad files are refused with their path and left alone, bad input writes nothing,
// and a failed write leaves nothing behind. Each test works in its own temporary directory.
#include <algorithm>
#include <csignal>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <numbers>
#include <optional>
#include <set>
#include <string>
#include <sys/resource.h>
#include <unistd.h>
#include <vector>

#include <gtest/gtest.h>

#include "core/calibration/CalibrationStore.h"
#include "core/calibration/Rotation.h"

namespace umanip::calib {
namespace {

namespace fs = std::filesystem;

constexpr double kDeg = std::numbers::pi / 180.0;

/// A fresh directory per test, removed at the end.
class CalibrationStoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    m_root = fs::temp_directory_path() /
             ("umanip-calibstore-" + std::string(info->name()) + "-" + std::to_string(::getpid()));
    fs::remove_all(m_root);
    ASSERT_TRUE(fs::create_directories(m_root));
  }
  void TearDown() override { fs::remove_all(m_root); }

  const fs::path& root() const { return m_root; }
  fs::path dir() const { return m_root / "calibrations"; }

 private:
  fs::path m_root;
};

/// The fine camera at zoom 2 calibrated on the probe, every field set to something non-default.
CalibrationRecord fullRecord() {
  CalibrationRecord r;
  r.camera = "fine";
  r.stage = "probe";
  r.zoom = 2.0;
  r.method = "virtual-pattern";
  r.date = "2026-12-18T13:46:08Z";
  r.model.M = 2.4000000000000004;
  r.model.kappa1_per_um2 = 1.0e-10 / 3.0;
  r.model.R = rotationFromAngles(2.4 * kDeg, 0.9 * kDeg, -1.3 * kDeg);
  r.model.tx_um = -12.345678901234567;
  r.model.ty_um = 8.1;
  r.model.pixel_um = 4.65;
  r.model.cx_px = 511.5;
  r.model.cy_px = 383.5;
  Eigen::Matrix<double, 2, 3> J;
  J << 0.5161290322580645, -0.0218, 0.0091, 0.0217, 0.5159, -0.0113;
  r.jacobian_px_per_um = J;
  r.residuals.reprojection_mean_px = 0.061;
  r.residuals.reprojection_std_px = 0.032;
  r.residuals.reprojection_max_px = 0.19;
  r.residuals.heldout_rms_px = 0.083;
  r.residuals.points_used = 47;
  r.residuals.points_dropped = 2;
  r.notes = {{"pattern", {{"nx", 7}, {"ny", 7}, {"pitch_um", 60.0}}}, {"operator", "mk"}};
  r.program_version = "0.7.0";
  return r;
}

/// A record of camera/stage at zoom, made at date; the notes say which one it is.
CalibrationRecord recordAt(const std::string& camera, const std::string& stage, double zoom,
                           const std::string& date, const std::string& tag) {
  CalibrationRecord r = fullRecord();
  r.camera = camera;
  r.stage = stage;
  r.zoom = zoom;
  r.model.M = 1.2 * zoom;
  r.date = date;
  r.notes = {{"tag", tag}};
  return r;
}

std::string readBytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void writeBytes(const fs::path& p, const std::string& text) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out << text;
}

/// Every entry of a directory, recursively, by path relative to it.
std::set<std::string> entries(const fs::path& d) {
  std::set<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(d)) {
    out.insert(fs::relative(e.path(), d).string());
  }
  return out;
}

std::string tagOf(const StoredCalibration& s) {
  return s.record.notes.value("tag", std::string());
}

TEST_F(CalibrationStoreTest, EveryFieldSurvivesANewSession) {
  const CalibrationRecord in = fullRecord();
  fs::path file;
  {
    auto store = CalibrationStore::open(dir());
    ASSERT_TRUE(store) << store.error().toString();
    auto saved = store->save(in);
    ASSERT_TRUE(saved) << saved.error().toString();
    file = saved->file;
    EXPECT_EQ(file.parent_path(), dir());
    EXPECT_EQ(file.filename(), "fine-probe-z2.000-20261218T134608Z.json");
  }
  const nlohmann::json onDisk = nlohmann::json::parse(readBytes(file));
  EXPECT_EQ(onDisk.at("format"), "micromanip-calibration");
  EXPECT_EQ(onDisk.at("version"), 1);

  auto store = CalibrationStore::open(dir());
  ASSERT_TRUE(store) << store.error().toString();
  EXPECT_TRUE(store->problems().empty());
  ASSERT_EQ(store->list().size(), 1u);
  const StoredCalibration& got = store->list().front();
  EXPECT_EQ(got.file, file);
  const CalibrationRecord& out = got.record;
  EXPECT_EQ(out.camera, in.camera);
  EXPECT_EQ(out.stage, in.stage);
  EXPECT_EQ(out.zoom, in.zoom);
  EXPECT_EQ(out.method, in.method);
  EXPECT_EQ(out.date, in.date);
  EXPECT_EQ(out.program_version, in.program_version);
  // Numbers are written shortest-round-trip: they come back bit for bit.
  EXPECT_EQ(out.model.M, in.model.M);
  EXPECT_EQ(out.model.kappa1_per_um2, in.model.kappa1_per_um2);
  EXPECT_EQ(out.model.R, in.model.R);
  EXPECT_EQ(out.model.tx_um, in.model.tx_um);
  EXPECT_EQ(out.model.ty_um, in.model.ty_um);
  EXPECT_EQ(out.model.pixel_um, in.model.pixel_um);
  EXPECT_EQ(out.model.cx_px, in.model.cx_px);
  EXPECT_EQ(out.model.cy_px, in.model.cy_px);
  ASSERT_TRUE(out.jacobian_px_per_um.has_value());
  EXPECT_EQ(*out.jacobian_px_per_um, *in.jacobian_px_per_um);
  EXPECT_EQ(out.residuals.reprojection_mean_px, in.residuals.reprojection_mean_px);
  EXPECT_EQ(out.residuals.reprojection_std_px, in.residuals.reprojection_std_px);
  EXPECT_EQ(out.residuals.reprojection_max_px, in.residuals.reprojection_max_px);
  EXPECT_EQ(out.residuals.heldout_rms_px, in.residuals.heldout_rms_px);
  EXPECT_EQ(out.residuals.points_used, 47);
  EXPECT_EQ(out.residuals.points_dropped, 2);
  EXPECT_EQ(out.notes, in.notes);
  EXPECT_EQ(out.toJson(), in.toJson());
}

TEST_F(CalibrationStoreTest, OptionalFieldsStayAbsentAndAnEmptyDateBecomesNow) {
  CalibrationRecord in = fullRecord();
  in.jacobian_px_per_um.reset();
  in.residuals.heldout_rms_px.reset();
  in.date.clear();
  auto store = CalibrationStore::open(dir());
  ASSERT_TRUE(store);
  auto saved = store->save(in);
  ASSERT_TRUE(saved) << saved.error().toString();
  const std::string& date = saved->record.date;
  // The store's clock, to the second, in the fixed form (checkCalibrationRecord accepts it).
  ASSERT_EQ(date.size(), 20u) << date;
  EXPECT_TRUE(checkCalibrationRecord(saved->record)) << date;
  const std::time_t now = std::time(nullptr);
  std::tm utc{};
  gmtime_r(&now, &utc);
  EXPECT_EQ(std::stoi(date.substr(0, 4)), utc.tm_year + 1900) << date;
  const std::string stamp = date.substr(0, 4) + date.substr(5, 2) + date.substr(8, 2) + "T" +
                            date.substr(11, 2) + date.substr(14, 2) + date.substr(17, 2) + "Z";
  EXPECT_EQ(saved->file.filename(), "fine-probe-z2.000-" + stamp + ".json");

  auto again = CalibrationStore::open(dir());
  ASSERT_TRUE(again);
  ASSERT_EQ(again->list().size(), 1u);
  const CalibrationRecord& out = again->list().front().record;
  EXPECT_FALSE(out.jacobian_px_per_um.has_value());
  EXPECT_FALSE(out.residuals.heldout_rms_px.has_value());
  EXPECT_EQ(out.date, date);
  const nlohmann::json j = nlohmann::json::parse(readBytes(saved->file));
  EXPECT_TRUE(j.at("jacobian_px_per_um").is_null());
  EXPECT_TRUE(j.at("residuals").at("heldout_rms_px").is_null());
}

TEST_F(CalibrationStoreTest, LatestTakesTheNewestAtThatZoomAndNearestFallsBack) {
  auto store = CalibrationStore::open(dir());
  ASSERT_TRUE(store);
  // Saved out of date order on purpose: "newest" is the record's date, not the order of saves.
  for (const CalibrationRecord& r : {
           recordAt("fine", "probe", 2.0, "2026-01-02T10:00:00Z", "z2-jan2"),
           recordAt("fine", "probe", 2.0, "2026-01-05T10:00:00Z", "z2-jan5"),
           recordAt("fine", "probe", 2.0, "2026-01-03T10:00:00Z", "z2-jan3"),
           recordAt("fine", "probe", 1.0, "2026-01-01T10:00:00Z", "z1"),
           recordAt("fine", "probe", 4.0, "2026-01-04T10:00:00Z", "z4-jan4"),
           recordAt("fine", "gripper", 3.0, "2026-01-09T10:00:00Z", "gripper-z3"),
           recordAt("coarse", "probe", 2.0, "2026-01-09T10:00:00Z", "coarse-z2"),
       }) {
    auto s = store->save(r);
    ASSERT_TRUE(s) << s.error().toString();
  }
  auto check = [](const CalibrationStore& st) {
    auto l = st.latest("fine", "probe", 2.0);
    ASSERT_TRUE(l);
    EXPECT_EQ(tagOf(*l), "z2-jan5");
    auto l2 = st.latest("fine", "probe", 2.0005);  // within the default 1e-3
    ASSERT_TRUE(l2);
    EXPECT_EQ(tagOf(*l2), "z2-jan5");
    EXPECT_FALSE(st.latest("fine", "probe", 2.01));
    EXPECT_FALSE(st.latest("fine", "probe", 3.0));
    EXPECT_FALSE(st.latest("side", "probe", 2.0));
    auto gr = st.latest("fine", "gripper", 3.0);
    ASSERT_TRUE(gr);
    EXPECT_EQ(tagOf(*gr), "gripper-z3");

    // At a zoom that has a record, nearest is latest, difference ~0.
    auto n2 = st.nearest("fine", "probe", 2.0005);
    ASSERT_TRUE(n2);
    EXPECT_EQ(tagOf(n2->stored), "z2-jan5");
    EXPECT_NEAR(n2->zoom_difference, -0.0005, 1e-12);
    // 1.2x: the 1.00x record, 0.2 below.
    auto n12 = st.nearest("fine", "probe", 1.2);
    ASSERT_TRUE(n12);
    EXPECT_EQ(tagOf(n12->stored), "z1");
    EXPECT_NEAR(n12->zoom_difference, -0.2, 1e-12);
    // 3.5x: the 4.00x record although the 2.00x ones are newer.
    auto n35 = st.nearest("fine", "probe", 3.5);
    ASSERT_TRUE(n35);
    EXPECT_EQ(tagOf(n35->stored), "z4-jan4");
    EXPECT_NEAR(n35->zoom_difference, 0.5, 1e-12);
    // 3.0x is 1.0 from both 2x and 4x: the newest of all those wins (2x of Jan 5 over 4x of Jan 4).
    auto n3 = st.nearest("fine", "probe", 3.0);
    ASSERT_TRUE(n3);
    EXPECT_EQ(tagOf(n3->stored), "z2-jan5");
    EXPECT_NEAR(n3->zoom_difference, -1.0, 1e-12);
    // Another camera or stage is never a fallback.
    auto ng = st.nearest("fine", "gripper", 1.0);
    ASSERT_TRUE(ng);
    EXPECT_EQ(tagOf(ng->stored), "gripper-z3");
    EXPECT_NEAR(ng->zoom_difference, 2.0, 1e-12);
    EXPECT_FALSE(st.nearest("side", "probe", 2.0));
    EXPECT_FALSE(st.nearest("fine", "sample", 2.0));
    EXPECT_FALSE(st.nearest("fine", "probe", std::numeric_limits<double>::quiet_NaN()));
  };
  check(*store);  // as saved
  auto reopened = CalibrationStore::open(dir());
  ASSERT_TRUE(reopened);
  EXPECT_EQ(reopened->list().size(), 7u);
  check(*reopened);  // as loaded: the same answers

  // A newer 4x record breaks the 3.0x tie the other way.
  auto s = reopened->save(recordAt("fine", "probe", 4.0, "2026-01-06T10:00:00Z", "z4-jan6"));
  ASSERT_TRUE(s);
  auto n3 = reopened->nearest("fine", "probe", 3.0);
  ASSERT_TRUE(n3);
  EXPECT_EQ(tagOf(n3->stored), "z4-jan6");
  EXPECT_NEAR(n3->zoom_difference, 1.0, 1e-12);

  // list() is oldest first.
  const auto& all = reopened->list();
  EXPECT_TRUE(std::is_sorted(all.begin(), all.end(), [](const auto& a, const auto& b) {
    return a.record.date < b.record.date;
  }));
}

TEST_F(CalibrationStoreTest, SavingAgainAtTheSameKeyNeverOverwrites) {
  auto store = CalibrationStore::open(dir());
  ASSERT_TRUE(store);
  // Eleven saves of the same camera, stage, zoom and second: eleven files, each one intact.
  std::vector<fs::path> files;
  std::vector<std::string> bytes;
  for (int i = 0; i < 11; ++i) {
    auto s = store->save(
        recordAt("fine", "probe", 2.0, "2026-12-18T13:46:08Z", "save-" + std::to_string(i)));
    ASSERT_TRUE(s) << s.error().toString();
    files.push_back(s->file);
    bytes.push_back(readBytes(s->file));
    auto l = store->latest("fine", "probe", 2.0);
    ASSERT_TRUE(l);
    EXPECT_EQ(tagOf(*l), "save-" + std::to_string(i));  // the last save of a second is the newest
  }
  EXPECT_EQ(files[0].filename(), "fine-probe-z2.000-20261218T134608Z.json");
  EXPECT_EQ(files[1].filename(), "fine-probe-z2.000-20261218T134608Z-2.json");
  EXPECT_EQ(files[10].filename(), "fine-probe-z2.000-20261218T134608Z-11.json");
  EXPECT_EQ(std::set<fs::path>(files.begin(), files.end()).size(), 11u);
  for (std::size_t i = 0; i < files.size(); ++i) {
    EXPECT_EQ(readBytes(files[i]), bytes[i]) << files[i];
  }
  // No temporary file left over.
  EXPECT_EQ(entries(dir()).size(), 11u);

  auto reopened = CalibrationStore::open(dir());
  ASSERT_TRUE(reopened);
  ASSERT_EQ(reopened->list().size(), 11u);
  auto l = reopened->latest("fine", "probe", 2.0);
  ASSERT_TRUE(l);
  EXPECT_EQ(tagOf(*l), "save-10");  // "-11" sorts after "-9" and after the first, unnumbered one
  for (std::size_t i = 0; i < 11; ++i) {
    EXPECT_EQ(tagOf(reopened->list()[i]), "save-" + std::to_string(i));
  }
}

TEST_F(CalibrationStoreTest, ACorruptFileIsRefusedWithPathAndLineAndNeverTouched) {
  const CalibrationRecord rec = fullRecord();
  fs::path truncated;
  std::string truncatedBytes;
  {
    auto store = CalibrationStore::open(dir());
    ASSERT_TRUE(store);
    auto s = store->save(rec);
    ASSERT_TRUE(s);
    truncated = s->file;
    // Cut the file as a crash of another writer (or a bad copy) would: in the middle of line 9.
    const std::string full = readBytes(truncated);
    std::size_t cut = 0;
    for (int line = 1; line < 9; ++line) {
      cut = full.find('\n', cut) + 1;
    }
    cut += 6;
    truncatedBytes = full.substr(0, cut);
    writeBytes(truncated, truncatedBytes);
  }
  // A syntax error at a known place: line 4, column 15 (the second comma).
  const fs::path syntax = dir() / "fine-probe-z3.000-20261218T000000Z.json";
  const std::string syntaxBytes =
      "{\n  \"format\": \"micromanip-calibration\",\n  \"version\": 1,\n  \"zoom\": 3.0,,\n}\n";
  writeBytes(syntax, syntaxBytes);

  auto store = CalibrationStore::open(dir());
  ASSERT_TRUE(store) << store.error().toString();
  EXPECT_TRUE(store->list().empty());
  ASSERT_EQ(store->problems().size(), 2u);
  const RefusedCalibrationFile& p0 = store->problems()[0];  // sorted by name: z2 then z3
  EXPECT_EQ(p0.file, truncated);
  // The end of input: the last line of the cut text, one past its last character.
  const auto lines = std::count(truncatedBytes.begin(), truncatedBytes.end(), '\n') + 1;
  EXPECT_EQ(lines, 9);
  EXPECT_EQ(p0.message.rfind(truncated.string() + ":9:7: not valid JSON: ", 0), 0u) << p0.message;
  EXPECT_NE(p0.message.find("unexpected end of input"), std::string::npos) << p0.message;
  const RefusedCalibrationFile& p1 = store->problems()[1];
  EXPECT_EQ(p1.file, syntax);
  EXPECT_EQ(p1.message.rfind(syntax.string() + ":4:15: not valid JSON: ", 0), 0u) << p1.message;

  // The same record again: a new file; the refused ones keep every byte.
  auto s = store->save(rec);
  ASSERT_TRUE(s) << s.error().toString();
  EXPECT_NE(s->file, truncated);
  EXPECT_EQ(s->file.filename(), "fine-probe-z2.000-20261218T134608Z-2.json");
  EXPECT_EQ(readBytes(truncated), truncatedBytes);
  EXPECT_EQ(readBytes(syntax), syntaxBytes);
  // Even when the operator has moved a refused file away meanwhile, its name is not reused.
  fs::remove(truncated);
  auto s3 = store->save(rec);
  ASSERT_TRUE(s3);
  EXPECT_EQ(s3->file.filename(), "fine-probe-z2.000-20261218T134608Z-3.json");
  EXPECT_FALSE(fs::exists(truncated));

  // The listing of the CLI carries both.
  const nlohmann::json j = store->toJson();
  EXPECT_EQ(j.at("directory"), dir().string());
  ASSERT_EQ(j.at("calibrations").size(), 2u);
  EXPECT_EQ(j.at("calibrations")[0].at("file"), s->file.string());
  EXPECT_EQ(j.at("calibrations")[0].at("calibration").at("camera"), "fine");
  EXPECT_EQ(j.at("calibrations")[1].at("file"), s3->file.string());
  ASSERT_EQ(j.at("problems").size(), 2u);
  EXPECT_EQ(j.at("problems")[1].at("file"), syntax.string());
  EXPECT_EQ(j.at("problems")[1].at("message"), p1.message);
}

TEST_F(CalibrationStoreTest, AnotherFormatOrANewerVersionIsRefusedNamingThePath) {
  const nlohmann::json good = fullRecord().toJson();
  ASSERT_TRUE(fs::create_directories(dir()));
  struct Case {
    std::string name;
    nlohmann::json j;
    std::string expect;
  };
  std::vector<Case> cases;
  auto with = [&](const char* key, nlohmann::json v) {
    nlohmann::json j = good;
    j[key] = std::move(v);
    return j;
  };
  nlohmann::json noFormat = good;
  noFormat.erase("format");
  nlohmann::json noVersion = good;
  noVersion.erase("version");
  cases.push_back({"other-format.json", with("format", "micromanip-run"),
                   "field 'format' is \"micromanip-run\", not \"micromanip-calibration\""});
  cases.push_back({"no-format.json", noFormat, "field 'format' is missing"});
  cases.push_back({"newer.json", with("version", 2), "version 2 was written by a newer program"});
  cases.push_back({"version-zero.json", with("version", 0), "version 0 is not a known version"});
  cases.push_back({"version-text.json", with("version", "1"), "field 'version' is not an integer"});
  cases.push_back({"no-version.json", noVersion, "field 'version' is missing"});
  cases.push_back({"array.json", nlohmann::json::array({good}), "not a JSON object"});
  for (const Case& c : cases) {
    writeBytes(dir() / c.name, c.j.dump(2));
  }
  writeBytes(dir() / "good.json", good.dump(2));
  // Not *.json, a directory, a leftover temporary file: not records, not problems either.
  writeBytes(dir() / "README.txt", "calibrations of the lab\n");
  fs::create_directories(dir() / "old.json");
  writeBytes(dir() / ".fine-probe-z2.000-20261218T134608Z-Ab12Cd.tmp", "{\"format\": ");

  auto store = CalibrationStore::open(dir());
  ASSERT_TRUE(store);
  ASSERT_EQ(store->list().size(), 1u);
  EXPECT_EQ(store->list()[0].file, dir() / "good.json");
  ASSERT_EQ(store->problems().size(), cases.size());
  for (const Case& c : cases) {
    const fs::path p = dir() / c.name;
    auto it = std::find_if(store->problems().begin(), store->problems().end(),
                           [&](const auto& r) { return r.file == p; });
    ASSERT_NE(it, store->problems().end()) << c.name;
    EXPECT_EQ(it->message.rfind(p.string() + ": ", 0), 0u) << it->message;
    EXPECT_NE(it->message.find(c.expect), std::string::npos) << it->message;
  }
}

TEST_F(CalibrationStoreTest, AMissingOrBadFieldIsRefusedNamingTheField) {
  const nlohmann::json good = fullRecord().toJson();
  ASSERT_TRUE(fs::create_directories(dir()));
  struct Case {
    std::string name;
    nlohmann::json j;
    std::string expect;
  };
  std::vector<Case> cases;
  auto edit = [&](auto f) {
    nlohmann::json j = good;
    f(j);
    return j;
  };
  cases.push_back({"fine-probe-z2.000-a.json", edit([](auto& j) { j["zoom"] = "2"; }),
                   "field 'zoom' is not a number (\"2\")"});
  cases.push_back({"b.json", edit([](auto& j) { j.erase("zoom"); }), "field 'zoom' is missing"});
  cases.push_back({"c.json", edit([](auto& j) { j["zoom"] = -2.0; }),
                   "field 'zoom' = -2 must be finite and > 0"});
  cases.push_back(
      {"d.json", edit([](auto& j) { j["camera"] = 3; }), "field 'camera' is not a string (3)"});
  cases.push_back({"e.json", edit([](auto& j) { j["residuals"].erase("points_used"); }),
                   "field 'residuals.points_used' is missing"});
  cases.push_back({"f.json", edit([](auto& j) { j["residuals"]["points_dropped"] = 1.5; }),
                   "field 'residuals.points_dropped' is not an integer"});
  cases.push_back({"g.json", edit([](auto& j) { j["model"]["M"] = 0.0; }),
                   "field 'model': weak-perspective model: field \"M\" = 0 must be > 0"});
  cases.push_back({"h.json", edit([](auto& j) { j["jacobian_px_per_um"][1][2] = "x"; }),
                   "field 'jacobian_px_per_um[1][2]' is not a number"});
  cases.push_back({"i.json", edit([](auto& j) {
                     j["jacobian_px_per_um"] = {1, 2, 3};
                   }),
                   "field 'jacobian_px_per_um' is not a 2x3 array"});
  cases.push_back({"j.json", edit([](auto& j) { j["date"] = "18/12/2026"; }),
                   "field 'date' = '18/12/2026' is not an ISO 8601 UTC time"});
  cases.push_back(
      {"k.json", edit([](auto& j) { j["notes"] = "none"; }), "field 'notes' is not a JSON object"});
  cases.push_back({"l.json", edit([](auto& j) { j["residuals"]["heldout_rms_px"] = -0.1; }),
                   "field 'residuals.heldout_rms_px' = -0.1 must be finite and >= 0"});
  for (const Case& c : cases) {
    writeBytes(dir() / c.name, c.j.dump(2));
  }
  auto store = CalibrationStore::open(dir());
  ASSERT_TRUE(store);
  EXPECT_TRUE(store->list().empty());
  ASSERT_EQ(store->problems().size(), cases.size());
  for (const Case& c : cases) {
    const fs::path p = dir() / c.name;
    auto it = std::find_if(store->problems().begin(), store->problems().end(),
                           [&](const auto& r) { return r.file == p; });
    ASSERT_NE(it, store->problems().end()) << c.name;
    EXPECT_EQ(it->message.rfind(p.string() + ": ", 0), 0u) << it->message;
    EXPECT_NE(it->message.find(c.expect), std::string::npos) << it->message;
  }
}

TEST_F(CalibrationStoreTest, BadInputIsRefusedNamingFieldAndValueAndNothingIsWritten) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  struct Case {
    std::string expect;
    CalibrationRecord r;
  };
  std::vector<Case> cases;
  auto edit = [&](auto f) {
    CalibrationRecord r = fullRecord();
    f(r);
    return r;
  };
  cases.push_back({"field 'camera' is empty", edit([](auto& r) { r.camera.clear(); })});
  cases.push_back({"field 'stage' is empty", edit([](auto& r) { r.stage.clear(); })});
  cases.push_back({"field 'method' is empty", edit([](auto& r) { r.method.clear(); })});
  cases.push_back(
      {"field 'zoom' = nan must be finite and > 0", edit([&](auto& r) { r.zoom = nan; })});
  cases.push_back(
      {"field 'zoom' = inf must be finite and > 0", edit([&](auto& r) { r.zoom = inf; })});
  cases.push_back({"field 'zoom' = 0 must be finite and > 0", edit([](auto& r) { r.zoom = 0.0; })});
  cases.push_back(
      {"field 'zoom' = -1.5 must be finite and > 0", edit([](auto& r) { r.zoom = -1.5; })});
  cases.push_back(
      {"field 'model.M' = 0 must be finite and > 0", edit([](auto& r) { r.model.M = 0; })});
  cases.push_back(
      {"field 'model.M' = -2 must be finite and > 0", edit([](auto& r) { r.model.M = -2; })});
  cases.push_back({"field 'model.pixel_um' = 0 must be finite and > 0",
                   edit([](auto& r) { r.model.pixel_um = 0; })});
  cases.push_back(
      {"field 'model.tx_um' = nan is not finite", edit([&](auto& r) { r.model.tx_um = nan; })});
  cases.push_back(
      {"field 'model.R' is not a rotation", edit([](auto& r) { r.model.R(0, 0) = 2.0; })});
  cases.push_back({"field 'jacobian_px_per_um[1][2]' = nan is not finite",
                   edit([&](auto& r) { (*r.jacobian_px_per_um)(1, 2) = nan; })});
  cases.push_back({"field 'jacobian_px_per_um[0][0]' = -inf is not finite",
                   edit([&](auto& r) { (*r.jacobian_px_per_um)(0, 0) = -inf; })});
  cases.push_back({"field 'date' = '2026-13-01T00:00:00Z' is not an ISO 8601 UTC time",
                   edit([](auto& r) { r.date = "2026-13-01T00:00:00Z"; })});
  cases.push_back({"field 'date' = '2026-02-30T00:00:00Z' is not an ISO 8601 UTC time",
                   edit([](auto& r) { r.date = "2026-02-30T00:00:00Z"; })});
  cases.push_back({"field 'date' = '2026-12-18 13:46:08' is not an ISO 8601 UTC time",
                   edit([](auto& r) { r.date = "2026-12-18 13:46:08"; })});
  cases.push_back({"field 'residuals.reprojection_max_px' = nan must be finite and >= 0",
                   edit([&](auto& r) { r.residuals.reprojection_max_px = nan; })});
  cases.push_back({"field 'residuals.points_dropped' = -1 must be >= 0",
                   edit([](auto& r) { r.residuals.points_dropped = -1; })});
  cases.push_back({"field 'notes' is not a JSON object ([1,2])", edit([](auto& r) {
                     r.notes = nlohmann::json::array({1, 2});
                   })});
  cases.push_back({"invalid UTF-8", edit([](auto& r) { r.method = "glass\xff"; })});

  auto store = CalibrationStore::open(dir());
  ASSERT_TRUE(store);
  for (const Case& c : cases) {
    auto s = store->save(c.r);
    ASSERT_FALSE(s) << c.expect;
    EXPECT_EQ(s.error().code(), ErrorCode::InvalidArgument);
    EXPECT_EQ(s.error().message().rfind("calibration record: ", 0), 0u) << s.error().message();
    EXPECT_NE(s.error().message().find(c.expect), std::string::npos) << s.error().message();
  }
  // Not even the directory was created; the store holds nothing.
  EXPECT_FALSE(fs::exists(dir()));
  EXPECT_TRUE(store->list().empty());
  // The same checks are public, and a good record passes them.
  EXPECT_TRUE(checkCalibrationRecord(fullRecord()));
  EXPECT_FALSE(checkCalibrationRecord(cases.front().r));
}

TEST_F(CalibrationStoreTest, TheDirectoryIsCreatedOnTheFirstSave) {
  const fs::path deep = root() / "data" / "micromanip" / "calibrations";
  auto store = CalibrationStore::open(deep);
  ASSERT_TRUE(store) << store.error().toString();
  EXPECT_TRUE(store->list().empty());
  EXPECT_TRUE(store->problems().empty());
  EXPECT_FALSE(fs::exists(root() / "data"));  // opening creates nothing
  auto s = store->save(fullRecord());
  ASSERT_TRUE(s) << s.error().toString();
  EXPECT_TRUE(fs::is_directory(deep));
  EXPECT_EQ(s->file.parent_path(), deep);
  EXPECT_TRUE(fs::is_regular_file(s->file));
  EXPECT_EQ(store->directory(), deep);
}

TEST_F(CalibrationStoreTest, AFailedWriteLeavesNothingBehind) {
  // Root ignores permissions, so the directory is made impossible instead: its parent is a file.
  const fs::path blocker = root() / "not-a-directory";
  writeBytes(blocker, "a regular file\n");
  const fs::path bad = blocker / "calibrations";
  auto store = CalibrationStore::open(bad);
  ASSERT_TRUE(store) << store.error().toString();  // not there yet, as on a first start
  auto s = store->save(fullRecord());
  ASSERT_FALSE(s);
  EXPECT_EQ(s.error().code(), ErrorCode::Io);
  EXPECT_NE(s.error().message().find(bad.string()), std::string::npos) << s.error().message();
  EXPECT_NE(s.error().message().find("Not a directory"), std::string::npos) << s.error().message();
  EXPECT_EQ(entries(root()), std::set<std::string>{"not-a-directory"});
  EXPECT_EQ(readBytes(blocker), "a regular file\n");
  EXPECT_TRUE(store->list().empty());

  // A store whose directory is a file is refused at open, naming it.
  auto onFile = CalibrationStore::open(blocker);
  ASSERT_FALSE(onFile);
  EXPECT_EQ(onFile.error().code(), ErrorCode::Io);
  EXPECT_NE(onFile.error().message().find(blocker.string()), std::string::npos);
}

TEST_F(CalibrationStoreTest, AWriteThatFailsMidwayLeavesNeitherTemporaryNorFinalFile) {
  // A file size limit (which binds root too) makes write(2) fail with EFBIG once 64 bytes are in
  // the temporary file: the partial file must go.
  auto store = CalibrationStore::open(dir());
  ASSERT_TRUE(store);
  auto first = store->save(fullRecord());  // creates the directory
  ASSERT_TRUE(first);
  const std::set<std::string> before = entries(dir());

  rlimit old{};
  ASSERT_EQ(::getrlimit(RLIMIT_FSIZE, &old), 0);
  auto oldHandler = std::signal(SIGXFSZ, SIG_IGN);
  rlimit small = old;
  small.rlim_cur = 64;
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &small), 0);
  auto s = store->save(recordAt("fine", "probe", 3.0, "2026-12-18T13:50:00Z", "too-big"));
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &old), 0);
  std::signal(SIGXFSZ, oldHandler);

  ASSERT_FALSE(s);
  EXPECT_EQ(s.error().code(), ErrorCode::Io);
  const std::string meant = (dir() / "fine-probe-z3.000-20261218T135000Z.json").string();
  EXPECT_EQ(s.error().message().rfind(meant + ": cannot be saved: write of ", 0), 0u)
      << s.error().message();
  EXPECT_NE(s.error().message().find(": File too large"), std::string::npos) << s.error().message();
  EXPECT_EQ(entries(dir()), before);
  EXPECT_EQ(store->list().size(), 1u);
  EXPECT_FALSE(store->latest("fine", "probe", 3.0));
}

/// Sets or unsets an environment variable for one scope, and puts the old value back.
class ScopedEnv {
 public:
  ScopedEnv(const char* name, const char* value) : m_name(name) {
    if (const char* v = std::getenv(name)) {
      m_old = v;
    }
    value ? ::setenv(name, value, 1) : ::unsetenv(name);
  }
  ~ScopedEnv() { m_old ? ::setenv(m_name, m_old->c_str(), 1) : ::unsetenv(m_name); }
  ScopedEnv(const ScopedEnv&) = delete;
  ScopedEnv& operator=(const ScopedEnv&) = delete;

 private:
  const char* m_name;
  std::optional<std::string> m_old;
};

TEST(CalibrationStoreDirectoryTest, DefaultDirectoryFollowsTheXdgBaseDirectorySpec) {
  {
    ScopedEnv xdg("XDG_DATA_HOME", "/srv/lab/data");
    ScopedEnv home("HOME", "/home/op");
    auto d = defaultStoreDirectory();
    ASSERT_TRUE(d);
    EXPECT_EQ(*d, fs::path("/srv/lab/data/micromanip/calibrations"));
  }
  {
    ScopedEnv xdg("XDG_DATA_HOME", nullptr);
    ScopedEnv home("HOME", "/home/op");
    auto d = defaultStoreDirectory();
    ASSERT_TRUE(d);
    EXPECT_EQ(*d, fs::path("/home/op/.local/share/micromanip/calibrations"));
  }
  {
    ScopedEnv xdg("XDG_DATA_HOME", "relative/data");  // invalid by the spec: ignored
    ScopedEnv home("HOME", "/home/op");
    auto d = defaultStoreDirectory();
    ASSERT_TRUE(d);
    EXPECT_EQ(*d, fs::path("/home/op/.local/share/micromanip/calibrations"));
  }
  {
    ScopedEnv xdg("XDG_DATA_HOME", nullptr);
    ScopedEnv home("HOME", nullptr);
    auto d = defaultStoreDirectory();
    ASSERT_FALSE(d);
    EXPECT_NE(d.error().message().find("XDG_DATA_HOME"), std::string::npos);
    EXPECT_NE(d.error().message().find("HOME"), std::string::npos);
  }
}

}  // namespace
}  // namespace umanip::calib
