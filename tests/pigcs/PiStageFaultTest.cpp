// SPDX-License-Identifier: GPL-3.0-or-later
// The PI driver when the controller refuses or fails: the GCS peer injects the controller's error
// codes (5 not referenced, 7 out of limits, 10 stopped, 1 parameter syntax) on a motion command,
// falls silent or drops the connection. Through the Stage interface every refusal stops the axes
// (#24) and names the controller; through the engine each is a device fault that latches the
// safety supervisor, names the stage and the controller, and stops motion.
#include <algorithm>
#include <chrono>
#include <thread>

#include <gtest/gtest.h>

#include "core/engine/Engine.h"
#include "devices/pigcs/PiStage.h"
#include "tests/pigcs/GcsPeer.h"
#include "tests/unit/engine/FakeDevices.h"

namespace umanip::pigcs {
namespace {

DeviceConfig stageConfig(int port) {
  return {{"transport", "tcp"},
          {"host", "127.0.0.1"},
          {"port", port},
          {"timeout_ms", 300},
          {"axes",
           {{{"name", "x"}, {"id", "1"}, {"max_velocity_um_s", 1500}},
            {{"name", "y"}, {"id", "2"}, {"max_velocity_um_s", 1500}},
            {{"name", "z"}, {"id", "3"}, {"max_velocity_um_s", 1500}}}}};
}

bool stopped(test::GcsPeer& peer) {
  for (const char* id : {"1", "2", "3"}) {
    auto a = peer.axis(id);
    if (a.pos != a.target) {
      return false;
    }
  }
  return true;
}

bool sentAfter(const std::vector<std::string>& log, const std::string& first,
               const std::string& then) {
  auto a = std::find_if(log.begin(), log.end(),
                        [&](const std::string& l) { return l.rfind(first, 0) == 0; });
  return a != log.end() && std::find(a, log.end(), then) != log.end();
}

struct Injected {
  int code;
  const char* text;
};
const Injected kCodes[] = {{5, "move without reference"},
                           {7, "position out of limits"},
                           {10, "controller stopped by command"},
                           {1, "parameter syntax error"}};

TEST(PiStageFaultTest, ARefusedMoveStopsTheAxesAndNamesTheController) {
  for (const Injected& k : kCodes) {
    test::GcsPeer peer;
    peer.setReferenced(true);
    PiStage stage("probe");
    ASSERT_TRUE(stage.configure(stageConfig(peer.port())).ok());
    ASSERT_TRUE(stage.activate().ok());
    // Moving in velocity mode (the servo's look-ahead target), then a command is refused: the
    // refused line is not executed, so without a stop the axes would go on to the old target.
    std::vector<double> v{800.0, 0.0, 0.0};
    ASSERT_TRUE(stage.setVelocityUmS(v).ok());
    peer.failNext("MOV", k.code);
    Status s = stage.setVelocityUmS(v);
    ASSERT_FALSE(s.ok()) << k.code;
    EXPECT_NE(s.message().find("controller error " + std::to_string(k.code)), std::string::npos)
        << s.message();
    EXPECT_NE(s.message().find(k.text), std::string::npos) << s.message();
    EXPECT_NE(s.message().find("stage 'probe'"), std::string::npos) << s.message();
    EXPECT_NE(s.message().find("C-884.DB"), std::string::npos) << s.message();  // *IDN?
    EXPECT_NE(s.message().find("motion stopped"), std::string::npos) << s.message();
    EXPECT_TRUE(sentAfter(peer.log(), "MOV", "#24"));
    EXPECT_TRUE(stopped(peer)) << k.code;
    EXPECT_TRUE(stage.shutdown().ok());
  }
}

/// The engine on a lab stage: a fake camera ticks it, the probe stage is the PI driver.
struct EngineRig {
  umanip::testing::FakeWorld world;
  test::GcsPeer peer;
  std::shared_ptr<PiStage> stage = std::make_shared<PiStage>("probe");
  std::unique_ptr<Engine> engine;
  EngineRig() {
    peer.setReferenced(true);
    EXPECT_TRUE(stage->configure(stageConfig(peer.port())).ok());
    EXPECT_TRUE(stage->activate().ok());
    world.ws.stages["probe"] = stage;
    engine = std::make_unique<Engine>(world.ws, EngineConfig{}, nullptr);
    EXPECT_TRUE(engine->initialize().ok());
    EXPECT_TRUE(engine->runTicks(2).ok());
  }
  SnapshotPtr snap() const { return engine->latestSnapshot(); }
};

TEST(PiStageFaultTest, ThroughTheEngineEachRefusalIsADeviceFaultThatStopsMotion) {
  for (const Injected& k : kCodes) {
    EngineRig r;
    ASSERT_FALSE(r.snap()->safety.latched);
    r.peer.failNext("MOV", k.code);
    r.engine->pushCommand(MoveStageCommand{"probe", {7600.0, 7500.0, 7500.0}});
    ASSERT_TRUE(r.engine->runTicks(1).ok());
    auto s = r.snap();
    ASSERT_TRUE(s->safety.latched) << k.code;
    EXPECT_EQ(s->safety.latch_kind, TripKind::DeviceFault);
    EXPECT_NE(s->safety.latch_reason.find("stage 'probe'"), std::string::npos)
        << s->safety.latch_reason;
    EXPECT_NE(s->safety.latch_reason.find("C-884.DB"), std::string::npos);
    EXPECT_NE(s->safety.latch_reason.find(k.text), std::string::npos) << s->safety.latch_reason;
    EXPECT_TRUE(stopped(r.peer));
    // Latched: the next move is not sent until the operator resets.
    const std::size_t sent = r.peer.log().size();
    r.engine->pushCommand(MoveStageCommand{"probe", {7600.0, 7500.0, 7500.0}});
    ASSERT_TRUE(r.engine->runTicks(1).ok());
    auto log = r.peer.log();
    EXPECT_TRUE(std::none_of(log.begin() + static_cast<std::ptrdiff_t>(sent), log.end(),
                             [](const std::string& l) { return l.rfind("MOV", 0) == 0; }));
  }
}

TEST(PiStageFaultTest, ThroughTheEngineSilenceAndDisconnectAreDeviceFaults) {
  for (bool disconnect : {false, true}) {
    EngineRig r;
    if (disconnect) {
      r.peer.disconnect();
    } else {
      r.peer.setSilent(true);
    }
    // The engine reads the encoders every tick: the next bounded wait (300 ms) fails.
    for (int i = 0; i < 5 && !r.snap()->safety.latched; ++i) {
      ASSERT_TRUE(r.engine->runTicks(1).ok());
    }
    auto s = r.snap();
    ASSERT_TRUE(s->safety.latched) << (disconnect ? "disconnect" : "silence");
    EXPECT_EQ(s->safety.latch_kind, TripKind::DeviceFault);
    EXPECT_NE(s->safety.latch_reason.find("stage 'probe'"), std::string::npos)
        << s->safety.latch_reason;
    EXPECT_EQ(r.stage->state(), LifecycleState::Unconfigured);  // re-configure to recover
  }
}

}  // namespace
}  // namespace umanip::pigcs
