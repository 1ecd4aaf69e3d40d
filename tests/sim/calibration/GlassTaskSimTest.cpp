// SPDX-License-Identifier: GPL-3.0-or-later
// The session's glass calibration task (thesis 4.2.1) on the simulated workstation: a glass of
// circles under the fine camera, in focus, recovers the camera and is saved for stage "glass"
// with its held-out error (features never used in the fit); with no glass in view the pattern is
// not found, the error says so and the store is untouched.
#include <cmath>
#include <filesystem>
#include <unistd.h>

#include <gtest/gtest.h>

#include "app/DefaultConfig.h"
#include "app/experiments/SimBench.h"
#include "core/calibration/CalibrationStore.h"

namespace umanip {
namespace {

constexpr double kZoom = 2.0;
constexpr double kPitch = 100.0;

/// The bench: the glass (or none) on the sample, the fine camera focused on it, tools out of view.
std::unique_ptr<SimBench> bench(const std::filesystem::path& store, bool glass) {
  nlohmann::json cfg = nlohmann::json::parse(kDefaultWorkstationConfigJson);
  nlohmann::json simc = cfg["sim"];
  simc["zoom_focus"]["zoom"] = kZoom;
  auto w = sim::SimWorld::create(simc, 3);
  EXPECT_TRUE(w) << w.status().toString();
  const auto focus = (*w)->focusForUm("fine", {0, 0, 0});
  EXPECT_TRUE(focus);
  SimBenchOptions o;
  o.zoom = kZoom;
  o.find_probe_tip = false;
  o.store_dir = store;
  o.config_patch = {{"sim", {{"zoom_focus", {{"focus_um", *focus}}}}}};
  o.scene = [glass](sim::SimWorld& world) -> Status {
    world.setSpheres({});
    world.clearDust();
    world.setToolsVisible(false);
    return glass ? world.setCalibrationGlass("circles", kPitch, 0.5 * kPitch) : Status();
  };
  auto b = openSimBench(cfg, 3, o);
  EXPECT_TRUE(b) << b.status().toString();
  return b ? std::make_unique<SimBench>(std::move(*b)) : nullptr;
}

std::filesystem::path storeDir(const char* what) {
  auto d = std::filesystem::temp_directory_path() /
           ("umanip-glass-task-" + std::to_string(::getpid()) + "-" + what);
  std::filesystem::remove_all(d);
  return d;
}

TEST(GlassTaskSim, CirclesRecoverTheCameraAndAreStoredWithTheirHeldOutError) {
  const auto store = storeDir("circles");
  auto r = bench(store, true);
  ASSERT_TRUE(r);
  auto st = r->session->run("calibrate-glass", {{"kind", "circles"}, {"pitch_um", kPitch}});
  ASSERT_TRUE(st) << st.status().toString();
  ASSERT_EQ(st->phase, TaskPhase::Succeeded) << st->message;
  const sim::CameraTruth t = r->world->cameraTruth("fine");
  const nlohmann::json& res = st->result;
  // Dozens of disc centres at about 0.01 px over the view (PatternSimTest): M to 1e-5; 1e-4 here.
  const double M = res["calibration"]["model"]["M"].get<double>();
  EXPECT_NEAR(M, t.M, 1e-4 * t.M);
  EXPECT_NEAR(res["calibration"]["model"]["alpha_deg"].get<double>(), t.alpha_deg, 0.01);
  ASSERT_TRUE(res["heldout_rms_px"].is_number());
  EXPECT_LT(res["heldout_rms_px"].get<double>(), 0.05);
  EXPECT_GT(res["heldout_points"].get<int>(), 5);
  // The uncertainty of M explains its error (5 sigma).
  const double sM = res["calibration"]["uncertainty"]["M"].get<double>();
  EXPECT_GT(sM, 0.0);
  EXPECT_LT(std::abs(M - t.M), 5.0 * sM + 1e-9);
  auto s = calib::CalibrationStore::open(store);
  ASSERT_TRUE(s);
  ASSERT_EQ(s->list().size(), 1u);
  const auto& rec = s->list().front().record;
  EXPECT_EQ(rec.stage, "glass");
  EXPECT_EQ(rec.method, "glass-circles");
  EXPECT_FALSE(rec.jacobian_px_per_um);
  ASSERT_TRUE(rec.residuals.heldout_rms_px);
  r.reset();
  std::filesystem::remove_all(store);
}

TEST(GlassTaskSim, NoPatternInViewFailsNamingItAndStoresNothing) {
  const auto store = storeDir("none");
  auto r = bench(store, false);
  ASSERT_TRUE(r);
  auto st = r->session->run("calibrate-glass", {{"kind", "circles"}, {"pitch_um", kPitch}});
  ASSERT_TRUE(st) << st.status().toString();
  EXPECT_EQ(st->phase, TaskPhase::Failed);
  EXPECT_NE(st->message.find("grid (100 um pitch, 50 um features) was not found in camera 'fine'"),
            std::string::npos)
      << st->message;
  EXPECT_FALSE(std::filesystem::exists(store) && !std::filesystem::is_empty(store));
  r.reset();
  std::filesystem::remove_all(store);
}

}  // namespace
}  // namespace umanip
