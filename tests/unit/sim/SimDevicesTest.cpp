// SPDX-License-Identifier: GPL-3.0-or-later
// The sim devices through devices/api: frame latency and the mailbox, config errors, faults on
// demand (dropped frames, disconnect, stall, controller error, saturation, frozen sensor).
#include <cmath>
#include <fstream>

#include <gtest/gtest.h>

#include "tests/unit/sim/SimTestUtil.h"

namespace umanip::sim::test {
namespace {

TEST(SimCamera, FramesAreStampedMidExposureAndArriveOnePeriodLater) {
  auto rig = makeRig({}, 3, true);
  Camera& cam = rig->camera("fine");
  ASSERT_TRUE(rig->camera("coarse").stopStream().ok());
  ASSERT_TRUE(rig->camera("side").stopStream().ok());
  rig->run(1.0 / 30.0, 1.0 / 30.0);  // t = 33.3 ms: frame 1 exposed at 16.7 ms, due at 50 ms
  EXPECT_EQ(cam.latestFrame(), nullptr);
  rig->run(1.0 / 30.0, 1.0 / 30.0);  // t = 66.7 ms
  FramePtr f = cam.latestFrame();
  ASSERT_TRUE(f);
  EXPECT_EQ(f->sequence, 1u);
  EXPECT_NEAR(toSeconds(f->timestamp), 0.5 / 30.0, 1e-9);
  EXPECT_EQ(f->image.cols, 1024);
  EXPECT_EQ(f->image.rows, 768);
  EXPECT_EQ(f->image.type(), CV_8UC1);
  EXPECT_EQ(cam.latestFrame(), nullptr);  // taken
  rig->run(0.5, 0.5);                     // many frames arrive, only the newest is kept
  FramePtr g = cam.latestFrame();
  ASSERT_TRUE(g);
  EXPECT_GT(g->sequence, 10u);
  EXPECT_LE(toSeconds(g->timestamp), toSeconds(rig->clock->now()) - 1.0 / 30.0 + 1e-9);
  StreamStats st = cam.streamStats();
  EXPECT_EQ(st.delivered, 2u);
  EXPECT_EQ(st.dropped, g->sequence - 2);
}

TEST(SimCamera, FrameTruthIsTheStateAtMidExposure) {
  auto rig = makeRig({}, 3, true);
  std::vector<double> v{300, 0, 0};
  ASSERT_TRUE(rig->stage("probe").setVelocityUmS(v).ok());
  rig->run(1.0);  // 30 frames: the first ones are no longer kept
  FramePtr f = rig->camera("fine").latestFrame();
  ASSERT_TRUE(f);
  nlohmann::json t = rig->world().frameTruthJson("fine", f->sequence);
  ASSERT_FALSE(t.is_null());
  EXPECT_NEAR(t["t_s"].get<double>(), toSeconds(f->timestamp), 1e-9);
  // The probe has moved on since: about 300 um/s x (latency 33 ms + up to one tick).
  double lag = rig->world().probeTipUm().x() - t["probe_tip"]["x_um"].get<double>();
  EXPECT_GT(lag, 300 * 0.03);
  EXPECT_LT(lag, 300 * 0.07);
  EXPECT_TRUE(rig->world().frameTruthJson("fine", 1).is_null());  // too old
}

TEST(SimCamera, ExposureAndLightSetTheBackground) {
  auto rig = makeRig();
  rig->world().setToolsVisible(false);
  cv::Mat a = rig->world().renderNow("fine", false);
  ASSERT_TRUE(rig->ws.devices.light->setIntensity(0.4).ok());
  cv::Mat b = rig->world().renderNow("fine", false);
  EXPECT_NEAR(a.at<std::uint8_t>(10, 512), 235, 8);
  EXPECT_NEAR(b.at<std::uint8_t>(10, 512), a.at<std::uint8_t>(10, 512) / 2.0, 1.0);
  EXPECT_EQ(rig->camera("fine").setExposureUs(50000).code(), ErrorCode::OutOfRange);
}

TEST(SimConfig, BadValuesNameTheKeyAndTheValue) {
  auto clock = std::make_shared<ManualClock>();
  auto ws =
      makeSimWorkstation({{"sim", {{"cameras", {{"fine", {{"pixel_um", -1.0}}}}}}}}, 1, clock);
  ASSERT_FALSE(ws);
  EXPECT_NE(ws.error().message().find("sim.cameras.fine.pixel_um=-1"), std::string::npos)
      << ws.error().message();
  auto ws2 = makeSimWorkstation({{"sim", {{"scene", {{"calibration_glass", "dots"}}}}}}, 1, clock);
  ASSERT_FALSE(ws2);
  EXPECT_NE(ws2.error().message().find("sim.scene.calibration_glass"), std::string::npos);
  auto ws3 =
      makeSimWorkstation({{"sim", {{"stages", {{"probe", {{"initial_um", {1, 2}}}}}}}}}, 1, clock);
  ASSERT_FALSE(ws3);
  EXPECT_NE(ws3.error().message().find("sim.stages.probe.initial_um"), std::string::npos);
}

TEST(SimConfig, UnknownKeysAreRefused) {
  auto clock = std::make_shared<ManualClock>();
  auto ws = makeSimWorkstation({{"sim", {{"cameras", {{"fine", {{"pixle_um", 4.0}}}}}}}}, 1, clock);
  ASSERT_FALSE(ws);
  EXPECT_NE(ws.error().message().find("sim.cameras.fine.pixle_um is not a known key"),
            std::string::npos)
      << ws.error().message();
  auto ws2 =
      makeSimWorkstation({{"sim", {{"stages", {{"probe", {{"theta_max_deg", 3.0}}}}}}}}, 1, clock);
  ASSERT_FALSE(ws2);
}

TEST(SimConfig, TheShippedConfigHoldsTheCodeDefaults) {
  // The source tree from the build's definition (not __FILE__: a compiler cache with base_dir
  // makes that relative to the build directory, which ctest does not run in).
  const std::string root = UMANIP_SOURCE_DIR;
  std::ifstream f(root + "/resources/configs/workstation.sim.json");
  ASSERT_TRUE(f) << root;
  nlohmann::json cfg = nlohmann::json::parse(f);
  ASSERT_TRUE(cfg.contains("sim"));
  auto a = makeRig(cfg["sim"], 9, false);
  auto b = makeRig(nlohmann::json::object(), 9, false);
  ASSERT_TRUE(a && b);
  for (const char* cam : {"fine", "coarse", "side"}) {
    EXPECT_EQ(a->world().truthJson(cam).dump(), b->world().truthJson(cam).dump()) << cam;
    EXPECT_EQ(
        cv::norm(a->world().renderNow(cam, true), b->world().renderNow(cam, true), cv::NORM_INF),
        0.0)
        << cam;
  }
}

TEST(SimFaults, DroppedFramesAreCounted) {
  auto rig = makeRig({{"faults", {{"cameras", {{"fine", {{"drop_rate", 0.5}}}}}}}}, 5, true);
  ASSERT_TRUE(rig->camera("coarse").stopStream().ok());
  ASSERT_TRUE(rig->camera("side").stopStream().ok());
  std::uint64_t got = 0;
  for (int i = 0; i < 60; ++i) {
    rig->run(1.0 / 30.0, 1.0 / 30.0);
    if (rig->camera("fine").latestFrame()) {
      ++got;
    }
  }
  StreamStats st = rig->camera("fine").streamStats();
  EXPECT_GT(st.dropped, 15u);
  EXPECT_LT(st.dropped, 45u);
  EXPECT_EQ(st.delivered, got);
}

TEST(SimFaults, CameraDisconnectsAtT) {
  auto rig = makeRig({}, 5, true);
  ASSERT_TRUE(rig->world().disconnectCameraAt("side", fromSeconds(0.2)).ok());
  rig->run(0.1);
  EXPECT_TRUE(rig->camera("side").isActive());
  rig->run(0.2);
  Camera& c = rig->camera("side");
  EXPECT_EQ(c.state(), LifecycleState::Unconfigured);
  EXPECT_EQ(c.lastError().code(), ErrorCode::NotConnected);
  EXPECT_EQ(c.latestFrame(), nullptr);
  EXPECT_EQ(c.configure({}).code(), ErrorCode::NotConnected);
  EXPECT_TRUE(rig->camera("fine").isActive());
}

TEST(SimFaults, StalledStageReportsAFollowingError) {
  auto rig = makeRig();
  ASSERT_TRUE(rig->world().stallStageAt("probe", fromSeconds(0.1)).ok());
  std::vector<double> v{500, 0, 0};
  ASSERT_TRUE(rig->stage("probe").setVelocityUmS(v).ok());
  rig->run(0.2, 0.01);
  double x_stall = rig->world().stageTruthUm("probe")[0];
  rig->run(0.5, 0.01);
  EXPECT_EQ(rig->world().stageTruthUm("probe")[0], x_stall);
  Stage& s = rig->stage("probe");
  EXPECT_EQ(s.state(), LifecycleState::Unconfigured);
  EXPECT_EQ(s.lastError().code(), ErrorCode::HardwareFault);
  EXPECT_NE(s.lastError().message().find("following error"), std::string::npos);
  // Re-configure recovers.
  ASSERT_TRUE(s.configure({}).ok());
  ASSERT_TRUE(s.activate().ok());
  ASSERT_TRUE(s.setVelocityUmS(v).ok());
  rig->run(0.2, 0.01);
  EXPECT_GT(rig->world().stageTruthUm("probe")[0], x_stall + 10);
}

TEST(SimFaults, StageControllerErrorAtT) {
  auto rig = makeRig({{"faults", {{"stages", {{"sample", {{"error_at_s", 0.3}}}}}}}});
  rig->run(0.2, 0.01);
  EXPECT_TRUE(rig->stage("sample").isActive());
  rig->run(0.2, 0.01);
  EXPECT_EQ(rig->stage("sample").lastError().code(), ErrorCode::HardwareFault);
  EXPECT_FALSE(rig->stage("sample").isActive());
}

TEST(SimFaults, ForceSensorSaturatesOrFreezes) {
  auto rig = makeRig();
  ASSERT_TRUE(rig->world().saturateForceAt("probe", fromSeconds(0.1)).ok());
  ASSERT_TRUE(rig->world().freezeForceAt("gripper", fromSeconds(0.1)).ok());
  rig->run(0.1, 0.01);
  (void)rig->force("probe").takeSamples();
  (void)rig->force("gripper").takeSamples();
  rig->run(0.1, 0.01);
  auto p = *rig->force("probe").takeSamples();
  ASSERT_FALSE(p.empty());
  EXPECT_TRUE(p.back().saturated);
  EXPECT_EQ(p.back().force_uN, 2000.0);
  auto g = *rig->force("gripper").takeSamples();
  EXPECT_TRUE(g.empty());  // stopped updating
  EXPECT_LE(toSeconds(rig->force("gripper").latestSample()->t), 0.1 + 1e-9);
}

TEST(SimTruth, SnapshotTruthJsonHasTheIssueSchema) {
  auto rig = makeRig();
  nlohmann::json t = rig->world().truthJson("fine");
  for (const char* k : {"name", "width", "height", "pixel_um", "M", "kappa1_per_um2", "alpha_deg",
                        "beta_deg", "gamma_deg", "tx_um", "ty_um", "focus_z_um"}) {
    EXPECT_TRUE(t["camera"].contains(k)) << k;
  }
  ASSERT_FALSE(t["spheres"].empty());
  for (const char* k :
       {"id", "u_px", "v_px", "radius_px", "x_um", "y_um", "diameter_um", "in_cluster"}) {
    EXPECT_TRUE(t["spheres"][0].contains(k)) << k;
  }
  for (const char* k : {"u_px", "v_px", "apex_u_px", "apex_v_px", "x_um", "y_um", "z_um"}) {
    EXPECT_TRUE(t["probe_tip"].contains(k)) << k;
  }
  bool cluster = false;
  for (const auto& s : rig->world().spheres()) {
    cluster = cluster || s.in_cluster;
  }
  EXPECT_TRUE(cluster);  // the default scene has touching clusters
}

}  // namespace
}  // namespace umanip::sim::test
