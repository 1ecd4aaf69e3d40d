// SPDX-License-Identifier: GPL-3.0-or-later
// The Session on the simulated workstation (issue 10): it finds the probe tip from its images
// alone; it keeps every accepted calibration in the store, loads it at start and after a zoom
// change (falling back to the nearest zoom, and saying so), and refuses a corrupt file without
// touching it; it records every session in a run folder that holds the version and the commit, and
// never overwrites another run; a config value of the wrong type is refused naming its key. The
// simulator's truth is read by the test only, to score.
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <gtest/gtest.h>

#include "app/DefaultConfig.h"
#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"
#include "app/workstation/WorkstationFactory.h"
#include "core/calibration/CalibrationStore.h"

namespace umanip {
namespace {

namespace fs = std::filesystem;

nlohmann::json config() {
  return nlohmann::json::parse(kDefaultWorkstationConfigJson);
}

/// A fresh directory under the system's temporary one, removed at the end of the test.
struct TempDir {
  fs::path path;
  explicit TempDir(const std::string& name) : path(fs::temp_directory_path() / name) {
    fs::remove_all(path);
    fs::create_directories(path);
  }
  ~TempDir() { fs::remove_all(path); }
};

std::string slurp(const fs::path& p) {
  std::ifstream f(p);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

const EngineEvent* findEvent(const Snapshot& s, const std::string& type) {
  for (const auto& e : s.recent_events) {
    if (e.type == type) {
      return &e;
    }
  }
  return nullptr;
}

/// A clear scene at a zoom, the tip at the view's centre, the session on a store.
std::unique_ptr<SimBench> bench(double zoom, const fs::path& store) {
  SimBenchOptions o;
  o.zoom = zoom;
  o.store_dir = store;
  o.scene = probeAtViewCentre(zoom, 0.0, true);
  auto b = openSimBench(config(), 3, o);
  EXPECT_TRUE(b) << b.status().toString();
  return b ? std::make_unique<SimBench>(std::move(*b)) : nullptr;
}

TEST(SessionSim, FindsTheProbeTipWhereTheConfigPutsItFromTheImageAlone) {
  // Nothing placed: the default config's probe, somewhere in the fine view at its 3x zoom.
  SimBenchOptions o;
  o.find_probe_tip = false;
  auto b = openSimBench(config(), 1, o);
  ASSERT_TRUE(b) << b.status().toString();
  ASSERT_TRUE(b->session->waitForFeature("probe_tip", 5.0));
  auto s = b->engine().latestSnapshot();
  ASSERT_NE(findEvent(*s, "probe_tip_found"), nullptr);
  const FeatureState& f = s->features.at("probe_tip");
  auto truth = b->truthTipPx();
  ASSERT_TRUE(truth);
  // The detector's error at 3x is a few hundredths of a pixel (`detect`); the feature is the raw
  // detection (no Jacobian yet), one frame old while the probe stands still.
  EXPECT_NEAR(f.position.u_px, truth->u_px, 0.3);
  EXPECT_NEAR(f.position.v_px, truth->v_px, 0.3);
  EXPECT_TRUE(s->jacobians.empty());  // no store: nothing is known about the optics
}

TEST(SessionSim, KeepsAnAcceptedCalibrationAndTheNextSessionLoadsIt) {
  TempDir store("umanip-session-store-1");
  ImageJacobian j_saved;
  {
    auto b = bench(2.0, store.path);
    ASSERT_TRUE(b);
    auto st = b->session->run("calibrate", {{"grid", 4}, {"frames_per_point", 1}});
    ASSERT_TRUE(st) << st.status().toString();
    ASSERT_EQ(st->phase, TaskPhase::Succeeded) << st->message;
    ASSERT_TRUE(st->result.contains("saved_to")) << st->result.dump();
    EXPECT_TRUE(fs::exists(st->result["saved_to"].get<std::string>()));
    j_saved = b->engine().latestSnapshot()->jacobians.at({"fine", "probe"});
  }
  const nlohmann::json listing = calib::CalibrationStore::open(store.path)->toJson();
  ASSERT_EQ(listing["calibrations"].size(), 1u);
  const nlohmann::json& rec = listing["calibrations"][0]["calibration"];
  EXPECT_EQ(rec["stage"], "probe");
  EXPECT_EQ(rec["method"], "virtual-pattern");
  EXPECT_NEAR(rec["zoom"].get<double>(), 2.0, 1e-9);
  EXPECT_NE(rec["camera"].get<std::string>().find("fine@"), std::string::npos);
  // A new session on the same store, at the same zoom: the calibration is there from the start.
  auto b = bench(2.0, store.path);
  ASSERT_TRUE(b);
  ASSERT_TRUE(b->session->tick(1));
  auto s = b->engine().latestSnapshot();
  ASSERT_TRUE(s->jacobians.count({"fine", "probe"}));
  const ImageJacobian& j = s->jacobians.at({"fine", "probe"});
  EXPECT_LT((j.leftCols(2) - j_saved.leftCols(2)).norm(), 1e-12 * j_saved.norm());
  bool loaded = false;
  for (const auto& e : s->recent_events) {
    loaded = loaded || e.type == "calibration_loaded";
  }
  EXPECT_TRUE(loaded);
}

TEST(SessionSim, AnotherZoomFallsBackToTheNearestCalibrationSaysSoAndStillServoes) {
  TempDir store("umanip-session-store-2");
  {
    auto b = bench(2.0, store.path);
    ASSERT_TRUE(b);
    auto st = b->session->run("calibrate", {{"grid", 4}, {"frames_per_point", 1}});
    ASSERT_TRUE(st && st->phase == TaskPhase::Succeeded);
  }
  auto b = bench(2.0, store.path);
  ASSERT_TRUE(b);
  ASSERT_TRUE(b->session->tick(1));
  const ImageJacobian j2 = b->engine().latestSnapshot()->jacobians.at({"fine", "probe"});
  b->engine().pushCommand(SetZoomCommand{3.0});
  // The drive turns at 1.5 zoom per second: 2 -> 3 in about 20 ticks.
  auto arrived = b->engine().runUntil(
      [](const Snapshot& s) { return s.optics && !s.optics->zoom_moving && s.optics->zoom > 2.9; },
      120);
  ASSERT_TRUE(arrived && *arrived);
  ASSERT_TRUE(b->session->tick(2));
  auto s = b->engine().latestSnapshot();
  const EngineEvent* e = findEvent(*s, "calibration_fallback");
  ASSERT_NE(e, nullptr);
  EXPECT_NE(e->message.find("no calibration at 3x"), std::string::npos) << e->message;
  EXPECT_NE(e->message.find("made at 2x"), std::string::npos) << e->message;
  const ImageJacobian& j3 = s->jacobians.at({"fine", "probe"});
  EXPECT_LT((j3 - 1.5 * j2).norm(), 1e-12 * j3.norm());
  // The scaled Jacobian against the simulator's at 3x: the magnification is proportional to the
  // zoom there, so it is right to the calibration's own error (well under 1 %).
  const ImageJacobian jt = trueProbeJacobian(*b->world);
  EXPECT_LT((j3.leftCols(2) - jt.leftCols(2)).norm(), 0.01 * jt.leftCols(2).norm());
  // And the servo works with it: a 40 px step, by the truth.
  ASSERT_TRUE(b->session->waitForFeature("probe_tip", 2.0));
  const PointPx t0 = *b->truthTipPx();
  auto st = b->session->run("servo", {{"u_px", t0.u_px + 40}, {"v_px", t0.v_px}});
  ASSERT_TRUE(st);
  EXPECT_EQ(st->phase, TaskPhase::Succeeded) << st->message;
  EXPECT_NEAR(b->truthTipPx()->u_px, t0.u_px + 40, 1.0);
}

TEST(SessionSim, ACorruptCalibrationFileIsRefusedNamingItAndLeftAlone) {
  TempDir store("umanip-session-store-3");
  const fs::path bad = store.path / "fine-probe-z2.000-20260101T000000Z.json";
  {
    std::ofstream f(bad);
    f << "{\n  \"format\": \"micromanip-calibration\",\n  \"version\": 1,,\n}\n";
  }
  const std::string before = slurp(bad);
  TempDir run("umanip-session-run-3");
  auto folder = RunFolder::create(run.path);
  ASSERT_TRUE(folder);
  SimBenchOptions o;
  o.zoom = 2.0;
  o.store_dir = store.path;
  o.run = folder->get();
  o.find_probe_tip = false;
  auto b = openSimBench(config(), 3, o);
  ASSERT_TRUE(b) << b.status().toString();
  const std::string events = slurp(run.path / "events.jsonl");
  EXPECT_NE(events.find("calibration_refused"), std::string::npos) << events;
  EXPECT_NE(events.find(bad.string() + ":3:"), std::string::npos) << events;  // path and line
  EXPECT_EQ(slurp(bad), before);
}

TEST(SessionSim, TheRecordHoldsTheVersionTheCommitAndTheConfigAndIsNeverOverwritten) {
  TempDir dir("umanip-session-record");
  const fs::path rec = dir.path / "run";
  auto open = [&](bool overwrite) {
    auto ws = buildWorkstation(config(), 1, clockFor(config()));
    EXPECT_TRUE(ws);
    SessionOptions so;
    so.pacing = SessionOptions::Pacing::Lockstep;
    so.record = SessionOptions::Record::Folder;
    so.record_dir = rec;
    so.overwrite_record = overwrite;
    so.store = SessionOptions::Store::None;
    so.track_probe = false;
    return Session::open(config(), std::move(ws->devices), so);
  };
  {
    auto s = open(false);
    ASSERT_TRUE(s) << s.status().toString();
    ASSERT_TRUE((*s)->tick(3));
    EXPECT_EQ((*s)->recordDir(), rec);
  }
  const nlohmann::json cfg = nlohmann::json::parse(slurp(rec / "config.json"));
  EXPECT_EQ(cfg["program"], "micromanip");
  EXPECT_FALSE(cfg["version"].get<std::string>().empty());
  EXPECT_FALSE(cfg["git_commit"].get<std::string>().empty());
  EXPECT_EQ(cfg["simulated"], true);
  EXPECT_EQ(cfg["workstation"]["workstation"]["backend"], "sim");
  const std::string events = slurp(rec / "events.jsonl");
  EXPECT_NE(events.find("session_opened"), std::string::npos);
  EXPECT_NE(events.find("session_closed"), std::string::npos);
  // A second session into the same folder is refused, naming it; with overwrite it may.
  auto again = open(false);
  ASSERT_FALSE(again);
  EXPECT_EQ(again.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(again.error().message().find(rec.string()), std::string::npos);
  EXPECT_NE(again.error().message().find("already holds a run"), std::string::npos);
  EXPECT_EQ(nlohmann::json::parse(slurp(rec / "config.json"))["started_utc"], cfg["started_utc"]);
  auto over = open(true);
  EXPECT_TRUE(over) << over.status().toString();
}

TEST(SessionSim, TheDefaultRecordGoesUnderTheXdgDataDirectoryOneFolderASession) {
  TempDir data("umanip-session-xdg");
  const char* old = std::getenv("XDG_DATA_HOME");
  const std::string saved = old ? old : "";
  ::setenv("XDG_DATA_HOME", data.path.c_str(), 1);
  std::vector<fs::path> dirs;
  for (int i = 0; i < 2; ++i) {
    auto ws = buildWorkstation(config(), 1, clockFor(config()));
    ASSERT_TRUE(ws);
    SessionOptions so;
    so.pacing = SessionOptions::Pacing::Lockstep;
    so.store = SessionOptions::Store::None;
    so.track_probe = false;
    auto s = Session::open(config(), std::move(ws->devices), so);
    ASSERT_TRUE(s) << s.status().toString();
    dirs.push_back((*s)->recordDir());
  }
  if (old) {
    ::setenv("XDG_DATA_HOME", saved.c_str(), 1);
  } else {
    ::unsetenv("XDG_DATA_HOME");
  }
  ASSERT_EQ(dirs.size(), 2u);
  EXPECT_NE(dirs[0], dirs[1]);  // the same second: numbered, not shared
  for (const auto& d : dirs) {
    EXPECT_EQ(d.parent_path(), data.path / "micromanip" / "runs");
    EXPECT_TRUE(fs::exists(d / "config.json"));
  }
}

TEST(SessionSim, ASessionSettingOfTheWrongTypeIsRefusedNamingItsKey) {
  nlohmann::json cfg = config();
  cfg["session"] = {{"tick_camera", 5}};
  auto ws = buildWorkstation(cfg, 1, clockFor(cfg));
  ASSERT_TRUE(ws);
  SessionOptions so;
  so.pacing = SessionOptions::Pacing::Lockstep;
  so.record = SessionOptions::Record::None;
  so.store = SessionOptions::Store::None;
  auto s = Session::open(cfg, std::move(ws->devices), so);
  ASSERT_FALSE(s);
  EXPECT_EQ(s.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(s.error().message().find("session.tick_camera=5"), std::string::npos)
      << s.error().message();
  cfg["session"] = {{"tick_camra", "fine"}};
  auto ws2 = buildWorkstation(cfg, 1, clockFor(cfg));
  ASSERT_TRUE(ws2);
  auto s2 = Session::open(cfg, std::move(ws2->devices), so);
  ASSERT_FALSE(s2);
  EXPECT_NE(s2.error().message().find("session.tick_camra is not a setting"), std::string::npos)
      << s2.error().message();
}

}  // namespace
}  // namespace umanip
