// SPDX-License-Identifier: GPL-3.0-or-later
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include <gtest/gtest.h>

#include "core/engine/Engine.h"
#include "core/engine/RunFolder.h"
#include "core/tasks/ServoTask.h"
#include "tests/unit/engine/FakeDevices.h"

namespace umanip {
namespace {

using testing::CentroidPerception;
using testing::FakeWorld;

/// Moves a stage at a constant velocity forever (for the force and limit trips).
class ConstantVelocityTask final : public Task {
 public:
  ConstantVelocityTask(std::string stage, std::vector<double> v)
      : m_stage(std::move(stage)), m_v(std::move(v)) {}
  std::string name() const override { return "constant-velocity"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext&) override {
    return std::vector<PlannedTarget>{};
  }
  TaskStep step(const TaskContext&) override {
    TaskStep s;
    s.commands.push_back({m_stage, StageCommand::Kind::Velocity, m_v});
    return s;
  }
  std::vector<std::string> stages() const override { return {m_stage}; }

 private:
  std::string m_stage;
  std::vector<double> m_v;
};

struct Rig {
  FakeWorld world;
  std::unique_ptr<Engine> engine;
  explicit Rig(EngineConfig cfg = {}, RunFolder* run = nullptr) {
    cfg.jacobians = world.jacobians();
    engine = std::make_unique<Engine>(world.ws, std::move(cfg),
                                      std::make_shared<CentroidPerception>(), run);
    EXPECT_TRUE(engine->initialize());
    EXPECT_TRUE(engine->runTicks(2));  // first frames arrive
  }
  SnapshotPtr snap() const { return engine->latestSnapshot(); }
  bool hasEvent(const std::string& type) const {
    for (const auto& e : snap()->recent_events) {
      if (e.type == type) {
        return true;
      }
    }
    return false;
  }
};

StartTaskCommand servoTo(double u, double v, ServoLawKind law = ServoLawKind::Predictive) {
  ServoTaskConfig c;
  c.target = PointPx{u, v};
  c.law = law;
  auto t = ServoTask::create(c);
  EXPECT_TRUE(t) << t.status().toString();
  return StartTaskCommand{*t};
}

TEST(Engine, InitializeRefusesAMissingTickCamera) {
  FakeWorld w;
  EngineConfig cfg;
  cfg.tick_camera = "nope";
  Engine e(w.ws, cfg, nullptr);
  Status s = e.initialize();
  EXPECT_EQ(s.code(), ErrorCode::InvalidArgument);
  EXPECT_NE(s.message().find("tick_camera=nope"), std::string::npos);
}

TEST(Engine, PublishesSnapshotsWithFeaturesAndTiming) {
  Rig r;
  auto s = r.snap();
  ASSERT_TRUE(s);
  EXPECT_EQ(s->tick, 2u);
  EXPECT_NEAR(r.engine->periodS(), 1.0 / 30.0, 1e-12);
  ASSERT_TRUE(s->features.count("probe_tip"));
  EXPECT_TRUE(s->features.at("probe_tip").valid);
  EXPECT_NEAR(s->features.at("probe_tip").position.u_px, 100.0, 0.05);
  EXPECT_TRUE(s->cameras.at("fine").frame);
  EXPECT_EQ(s->timing.ticks, 2u);
  EXPECT_LT(s->timing.jitter_max_s, 1e-9);  // lockstep: exact periods (ns rounding)
  EXPECT_FALSE(s->safety.latched);
}

TEST(Engine, LockstepTicksStayOnTheirGridWhenTheCallerAdvancesTimeBetweenThem) {
  Rig r;
  const Timestamp t2 = r.world.clock->now();  // the last tick
  const Duration T = fromSeconds(r.engine->periodS());
  // Part of a period (a finer ground-truth sample): the next tick is still one period after.
  ASSERT_TRUE(r.world.clock->advance(T * 2 / 5));
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_EQ(r.world.clock->now(), t2 + T);
  // Exactly to the next tick time: it ticks there.
  ASSERT_TRUE(r.world.clock->set(t2 + 2 * T));
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_EQ(r.world.clock->now(), t2 + 2 * T);
  // Past the next tick (the caller skipped time): one period after now, and the grid follows.
  ASSERT_TRUE(r.world.clock->set(t2 + 4 * T + T / 2));
  ASSERT_TRUE(r.engine->runTicks(2));
  EXPECT_EQ(r.world.clock->now(), t2 + 6 * T + T / 2);
  EXPECT_NEAR(r.snap()->t_s, toSeconds(t2 + 6 * T + T / 2), 1e-9);
}

TEST(Engine, PredictiveServoSettlesA50PxStepInAFewFrames) {
  Rig r;
  r.engine->pushCommand(servoTo(150, 120));
  auto done = r.engine->runUntil(
      [](const Snapshot& s) { return s.task.phase != TaskPhase::Running && s.tick > 3; }, 300);
  ASSERT_TRUE(done);
  ASSERT_TRUE(*done);
  auto s = r.snap();
  EXPECT_EQ(s->task.phase, TaskPhase::Succeeded) << s->task.message;
  ASSERT_TRUE(s->task.result["settling_time_s"].is_number());
  EXPECT_LT(s->task.result["settling_time_s"].get<double>(), 0.25);
  EXPECT_NEAR(s->features.at("probe_tip").position.u_px, 150.0, 1.0);
  EXPECT_TRUE(r.hasEvent("task_started"));
  EXPECT_TRUE(r.hasEvent("task_ended"));
}

TEST(Engine, ThesisLawsConvergeSlowerOnTheSamePlant) {
  Rig r;
  r.engine->pushCommand(servoTo(150, 120, ServoLawKind::Proportional));
  auto done = r.engine->runUntil(
      [](const Snapshot& s) { return s.tick > 3 && s.task.phase != TaskPhase::Running; }, 600);
  ASSERT_TRUE(done && *done);
  auto s = r.snap();
  EXPECT_EQ(s->task.phase, TaskPhase::Succeeded) << s->task.message;
  EXPECT_GT(s->task.result["settling_time_s"].get<double>(), 0.25);
}

TEST(Engine, TrajectoryIsTrackedWithFeedForward) {
  Rig r;
  ServoTaskConfig c;
  TrajectorySpec path;
  path.kind = PathKind::Circle;
  path.size_px = 30;
  path.period_s = 3;
  c.path = path;
  c.timeout_s = 3;
  auto task = ServoTask::create(c);
  ASSERT_TRUE(task);
  r.engine->pushCommand(StartTaskCommand{*task});
  double sq = 0;
  int n = 0;
  for (int i = 0; i < 95; ++i) {
    ASSERT_TRUE(r.engine->runTicks(1));
    auto s = r.snap();
    auto e = s->task.telemetry.find("error_px");
    if (s->task.phase == TaskPhase::Running && e != s->task.telemetry.end() && i > 10) {
      sq += e->second * e->second;
      ++n;
    }
  }
  ASSERT_GT(n, 50);
  EXPECT_LT(std::sqrt(sq / n), 0.5);
  EXPECT_EQ(r.snap()->task.phase, TaskPhase::Succeeded);
}

TEST(Engine, TargetBeyondSoftLimitIsRefusedNotClamped) {
  EngineConfig cfg;
  cfg.safety.soft_limits["probe"] = {{-100, 100}, {-100, 100}, {-1000, 1000}};
  Rig r(cfg);
  r.engine->pushCommand(servoTo(100 + 0.3 * 150, 120));  // needs x = 150 um
  ASSERT_TRUE(r.engine->runTicks(3));
  auto s = r.snap();
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
  EXPECT_NE(s->task.message.find("soft limits"), std::string::npos) << s->task.message;
  EXPECT_TRUE(r.hasEvent("soft_limit_refused"));
  EXPECT_NEAR(s->stages.at("probe").position_um[0], 0.0, 1e-9);  // never moved
  EXPECT_FALSE(s->safety.latched);                               // a refusal, not a trip
}

TEST(Engine, VelocityCommandCrossingASoftLimitTrips) {
  EngineConfig cfg;
  cfg.safety.soft_limits["probe"] = {{-100, 100}, {-100, 100}, {-1000, 1000}};
  Rig r(cfg);
  r.engine->pushCommand(StartTaskCommand{
      std::make_shared<ConstantVelocityTask>("probe", std::vector<double>{500, 0, 0})});
  ASSERT_TRUE(r.engine->runTicks(30));
  auto s = r.snap();
  EXPECT_TRUE(s->safety.latched);
  EXPECT_EQ(s->safety.latch_kind, TripKind::SoftLimit);
  EXPECT_LE(s->stages.at("probe").position_um[0], 100.0);
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
}

TEST(Engine, VelocityAboveTheLimitTrips) {
  EngineConfig cfg;
  cfg.safety.velocity_limits_um_s["probe"] = {100, 100, 100};
  Rig r(cfg);
  r.engine->pushCommand(StartTaskCommand{
      std::make_shared<ConstantVelocityTask>("probe", std::vector<double>{150, 0, 0})});
  ASSERT_TRUE(r.engine->runTicks(2));
  EXPECT_EQ(r.snap()->safety.latch_kind, TripKind::VelocityLimit);
  EXPECT_NE(r.snap()->safety.latch_reason.find("v_um_s=150"), std::string::npos);
  EXPECT_EQ(r.world.stage->velocity()[0], 0.0);
}

TEST(Engine, ServoSaturatesBelowTheVelocityLimit) {
  EngineConfig cfg;
  cfg.safety.velocity_limits_um_s["probe"] = {200, 200, 200};
  Rig r(cfg);
  r.engine->pushCommand(servoTo(160, 120));
  auto done = r.engine->runUntil(
      [](const Snapshot& s) { return s.tick > 3 && s.task.phase != TaskPhase::Running; }, 600);
  ASSERT_TRUE(done && *done);
  EXPECT_EQ(r.snap()->task.phase, TaskPhase::Succeeded);
  EXPECT_LE(r.snap()->task.result["max_velocity_um_s"].get<double>(), 200.0 + 1e-9);
  EXPECT_FALSE(r.snap()->safety.latched);
}

TEST(Engine, ForceAboveStopHaltsThenRetractsAlongTheApproach) {
  EngineConfig cfg;
  cfg.safety.force["probe"] = {10.0, 30.0, "probe", 20.0};
  Rig r(cfg);
  r.world.contact_z_um = -20.0;  // 2 uN/um spring below z = -20
  r.engine->pushCommand(StartTaskCommand{
      std::make_shared<ConstantVelocityTask>("probe", std::vector<double>{0, 0, -300})});
  auto tripped = r.engine->runUntil([](const Snapshot& s) { return s.safety.latched; }, 100);
  ASSERT_TRUE(tripped && *tripped);
  auto s = r.snap();
  EXPECT_EQ(s->safety.latch_kind, TripKind::ForceStop);
  EXPECT_GE(r.world.stage->halts, 1);
  const double z_trip = s->stages.at("probe").position_um[2];
  ASSERT_TRUE(r.engine->runTicks(10));
  // Retracted up (opposite the -z approach) by 20 um.
  EXPECT_NEAR(r.snap()->stages.at("probe").position_um[2], z_trip + 20.0, 0.5);
  EXPECT_TRUE(r.hasEvent("retract"));
  EXPECT_EQ(r.snap()->task.phase, TaskPhase::Failed);
}

TEST(Engine, ForceWarningSlowsTheServo) {
  EngineConfig cfg;
  cfg.safety.force["probe"] = {1.0, 1000.0, "probe", 20.0};
  Rig r(cfg);
  r.world.contact_z_um = 10.0;  // always in contact: 20 uN
  r.engine->pushCommand(servoTo(150, 120));
  ASSERT_TRUE(r.engine->runTicks(3));
  EXPECT_TRUE(r.snap()->safety.force_warning);
  EXPECT_TRUE(r.hasEvent("force_warning"));
}

TEST(Engine, FramesThatStopArrivingTripTheWatchdog) {
  Rig r;
  r.engine->pushCommand(servoTo(200, 120));
  ASSERT_TRUE(r.engine->runTicks(2));
  r.world.frames_paused = true;
  auto tripped = r.engine->runUntil([](const Snapshot& s) { return s.safety.latched; }, 30);
  ASSERT_TRUE(tripped && *tripped);
  EXPECT_EQ(r.snap()->safety.latch_kind, TripKind::StaleFrame);
  EXPECT_EQ(r.world.stage->velocity()[0], 0.0);
  EXPECT_GE(r.world.stage->stops, 1);
}

TEST(Engine, StaleForceSensorTrips) {
  EngineConfig cfg;
  cfg.safety.force["probe"] = {10.0, 30.0, "probe", 20.0};
  Rig r(cfg);
  r.engine->pushCommand(servoTo(200, 120));
  ASSERT_TRUE(r.engine->runTicks(2));
  r.world.force_paused = true;
  auto tripped = r.engine->runUntil([](const Snapshot& s) { return s.safety.latched; }, 30);
  ASSERT_TRUE(tripped && *tripped);
  EXPECT_EQ(r.snap()->safety.latch_kind, TripKind::StaleSensor);
}

TEST(Engine, StageFaultStopsEverythingAndLatches) {
  Rig r;
  r.engine->pushCommand(servoTo(200, 120));
  ASSERT_TRUE(r.engine->runTicks(3));
  r.world.stage->fail_next_command = true;
  ASSERT_TRUE(r.engine->runTicks(2));
  auto s = r.snap();

  EXPECT_TRUE(s->safety.latched);
  EXPECT_EQ(s->safety.latch_kind, TripKind::DeviceFault);
  EXPECT_NE(s->safety.latch_reason.find("probe"), std::string::npos);
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
  bool found = false;
  for (const auto& d : s->devices) {
    if (d.label == "probe" && d.kind == "stage") {
      found = true;
      EXPECT_EQ(d.state, LifecycleState::Unconfigured);
      EXPECT_GE(d.errors, 1u);
    }
  }
  EXPECT_TRUE(found);
  // A new task is refused while latched.
  r.world.stage->fail_next_command = false;
  r.engine->pushCommand(servoTo(100, 120));
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_EQ(r.snap()->task.phase, TaskPhase::Failed);
  EXPECT_NE(r.snap()->task.message.find("latched"), std::string::npos);
}

TEST(Engine, EmergencyStopMidMoveStopsAtOnceAndLatchesUntilReset) {
  Rig r;
  r.engine->pushCommand(servoTo(250, 120, ServoLawKind::Proportional));
  ASSERT_TRUE(r.engine->runTicks(4));
  ASSERT_NE(r.world.stage->velocity()[0], 0.0);
  r.engine->emergencyStop();
  EXPECT_EQ(r.world.stage->velocity()[0], 0.0);  // immediately, before any tick
  ASSERT_TRUE(r.engine->runTicks(3));
  auto s = r.snap();
  EXPECT_TRUE(s->safety.emergency_stop);
  EXPECT_EQ(s->safety.latch_kind, TripKind::EmergencyStop);
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
  const double x = s->stages.at("probe").position_um[0];
  ASSERT_TRUE(r.engine->runTicks(5));
  EXPECT_NEAR(r.snap()->stages.at("probe").position_um[0], x, 1e-9);
  r.engine->pushCommand(ResetSafetyCommand{});  // not enough: the e-stop is still engaged
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_TRUE(r.snap()->safety.latched);
  r.engine->resetEmergencyStop();
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_FALSE(r.snap()->safety.emergency_stop);
  EXPECT_FALSE(r.snap()->safety.latched);
  r.engine->pushCommand(servoTo(150, 120));
  auto done = r.engine->runUntil(
      [](const Snapshot& sn) { return sn.task.phase == TaskPhase::Succeeded; }, 200);
  ASSERT_TRUE(done && *done);
}

TEST(Engine, LockstepRunsAreDeterministic) {
  auto run = [] {
    Rig r;
    r.engine->pushCommand(servoTo(140, 150));
    std::vector<double> xs;
    for (int i = 0; i < 30; ++i) {
      EXPECT_TRUE(r.engine->runTicks(1));
      xs.push_back(r.snap()->stages.at("probe").position_um[0]);
      xs.push_back(r.snap()->stages.at("probe").position_um[1]);
    }
    return xs;
  };
  EXPECT_EQ(run(), run());
}

TEST(Engine, WritesEventsAndSamplesToTheRunFolder) {
  auto dir = std::filesystem::temp_directory_path() / "umanip-engine-test-run";
  std::filesystem::remove_all(dir);
  auto folder = RunFolder::create(dir);
  ASSERT_TRUE(folder);
  {
    EngineConfig cfg;
    Rig* rp = nullptr;
    cfg.extra_sample = [&rp](const Snapshot&) -> std::map<std::string, double> {
      return {{"truth_x_um", rp ? rp->world.shown[0] : 0.0}};
    };
    Rig r(cfg, folder->get());
    rp = &r;
    r.engine->pushCommand(servoTo(150, 120));
    ASSERT_TRUE(r.engine->runTicks(20));
    r.engine->emergencyStop();
    ASSERT_TRUE(r.engine->runTicks(1));
  }
  folder->reset();
  std::ifstream ev(dir / "events.jsonl");
  std::string all((std::istreambuf_iterator<char>(ev)), {});
  EXPECT_NE(all.find("\"task_started\""), std::string::npos);
  EXPECT_NE(all.find("emergency_stop"), std::string::npos);
  // Long samples: one row per number per tick; every tick has the stage, the force, the tick's
  // duration and the caller's extra number; the servo's telemetry while it runs, with its id.
  std::ifstream samples(dir / "samples.csv");
  std::string header;
  std::getline(samples, header);
  EXPECT_EQ(header, "t_s,tick,task_id,name,value");
  std::map<std::string, int> rows;
  std::set<std::string> task_ids;
  for (std::string line; std::getline(samples, line);) {
    std::stringstream ss(line);
    std::string t, tick, id, name, value;
    std::getline(ss, t, ',');
    std::getline(ss, tick, ',');
    std::getline(ss, id, ',');
    std::getline(ss, name, ',');
    std::getline(ss, value, ',');
    ++rows[name];
    if (name == "task.error_px") {
      task_ids.insert(id);
    }
  }
  EXPECT_EQ(rows["truth_x_um"], 23);  // 2 ticks of the rig, 20, 1 after the e-stop
  EXPECT_EQ(rows["stage.probe.x_um"], 23);
  EXPECT_EQ(rows["force.probe_uN"], 23);
  EXPECT_EQ(rows["tick_duration_s"], 23);
  EXPECT_GE(rows["task.error_px"], 5);  // every tick of the servo, until it settled
  EXPECT_EQ(task_ids, std::set<std::string>{"1"});
  std::filesystem::remove_all(dir);
}

TEST(Engine, RealTimeThreadTakesCommandsFromAnyThread) {
  FakeWorld w;
  EngineConfig cfg;
  cfg.jacobians = w.jacobians();
  cfg.frame_period_s = 0.01;  // fast real-time ticks, but not so fast that a loaded machine lags
  cfg.safety.stale_frame_s = 10.0;
  Engine e(w.ws, cfg, std::make_shared<CentroidPerception>());
  ASSERT_TRUE(e.initialize());
  ASSERT_TRUE(e.start());
  EXPECT_FALSE(e.runTicks(1));  // refused while the thread runs
  // A servo command needs a tracked feature: wait (bounded) until perception has one.
  const auto tracked_by = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (std::chrono::steady_clock::now() < tracked_by) {
    auto s = e.latestSnapshot();
    if (s && s->features.count("probe_tip") && s->features.at("probe_tip").valid) {
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  std::thread other([&] { e.pushCommand(servoTo(130, 120)); });
  other.join();
  // Bounded wait for the task to end either way (generous: CI machines are shared); the assertion
  // is on the outcome, not on how long it took.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  TaskState last;
  while (std::chrono::steady_clock::now() < deadline) {
    auto s = e.latestSnapshot();
    if (s && !s->task.name.empty() && s->task.phase != TaskPhase::Running &&
        s->task.phase != TaskPhase::Idle) {
      last = s->task;
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  e.stop();
  EXPECT_EQ(last.phase, TaskPhase::Succeeded) << last.name << ": " << last.message;
  EXPECT_FALSE(e.isRunning());
  EXPECT_GT(e.latestSnapshot()->timing.ticks, 3u);
}

TEST(SafetySupervisor, RefusalNamesStageAxisValueAndLimits) {
  SafetyConfig c;
  c.soft_limits["probe"] = {{0, 10}};
  SafetySupervisor s(c);
  s.addStage("probe", {{"x", -100, 100, 1000, 0.1, false}});
  EXPECT_TRUE(s.checkTarget("probe", {5}));
  Status st = s.checkTarget("probe", {12});
  EXPECT_EQ(st.code(), ErrorCode::SafetyStop);
  EXPECT_NE(st.message().find("target_um=12"), std::string::npos);
  EXPECT_NE(st.message().find("[0, 10]"), std::string::npos);
  SafetyConfig bad;
  bad.force["probe"] = {50, 30, "probe", 10};
  EXPECT_NE(checkSafetyConfig(bad).message().find("warn_uN"), std::string::npos);
}

}  // namespace
}  // namespace umanip

namespace umanip {
namespace {

TEST(Engine, DroppedFramesAreSequenceGapsSinceTheEngineStarted) {
  FakeWorld w;
  // Frames exposed before the engine runs are not the engine's drops.
  for (int i = 0; i < 5; ++i) {
    w.camera->publish(100, 120, Timestamp{0});
  }
  EngineConfig cfg;
  cfg.jacobians = w.jacobians();
  Engine e(w.ws, cfg, std::make_shared<CentroidPerception>());
  ASSERT_TRUE(e.initialize());
  ASSERT_TRUE(e.runTicks(3));
  EXPECT_EQ(e.latestSnapshot()->cameras.at("fine").frames_dropped, 0u);
  // One extra frame exposed between two ticks is replaced in the mailbox before the engine takes
  // it: exactly one drop, counted once.
  w.camera->publish(100, 120, w.clock->now());
  ASSERT_TRUE(e.runTicks(1));
  EXPECT_EQ(e.latestSnapshot()->cameras.at("fine").frames_dropped, 1u);
  ASSERT_TRUE(e.runTicks(3));
  EXPECT_EQ(e.latestSnapshot()->cameras.at("fine").frames_dropped, 1u);
}

}  // namespace
}  // namespace umanip

namespace umanip {
namespace {

TEST(Engine, AnOperatorMoveIsRefusedWhileATaskRunsAndAcceptedAfter) {
  Rig r;
  r.engine->pushCommand(StartTaskCommand{
      std::make_shared<ConstantVelocityTask>("probe", std::vector<double>{5.0, 0.0, 0.0})});
  ASSERT_TRUE(r.engine->runTicks(3));
  ASSERT_EQ(r.snap()->task.phase, TaskPhase::Running);
  const double y0 = r.world.stage->positionUm()->at(1);
  r.engine->pushCommand(MoveStageCommand{"probe", {0.0, 40.0, 0.0}});
  ASSERT_TRUE(r.engine->runTicks(30));
  EXPECT_TRUE(r.hasEvent("move_refused"));
  // The task kept the stage: y never moved towards the jog's 40 um, x went on at 5 um/s.
  EXPECT_NEAR(r.world.stage->positionUm()->at(1), y0, 1e-9);
  EXPECT_GT(r.snap()->stages.at("probe").command_v_um_s[0], 0.0);
  r.engine->pushCommand(CancelTaskCommand{});
  ASSERT_TRUE(r.engine->runTicks(2));
  ASSERT_NE(r.snap()->task.phase, TaskPhase::Running);
  r.engine->pushCommand(MoveStageCommand{"probe", {0.0, 40.0, 0.0}});
  ASSERT_TRUE(r.engine->runTicks(200));
  EXPECT_NEAR(r.world.stage->positionUm()->at(1), 40.0, 1e-6);
}

TEST(Engine, ADeviceThatFaultedIsReopenedAndTheTripThenResets) {
  Rig r;
  r.engine->pushCommand(servoTo(200, 120));
  ASSERT_TRUE(r.engine->runTicks(3));
  r.world.stage->fail_next_command = true;
  ASSERT_TRUE(r.engine->runTicks(2));
  ASSERT_TRUE(r.snap()->safety.latched);
  ASSERT_EQ(r.world.stage->state(), LifecycleState::Unconfigured);
  r.world.stage->fail_next_command = false;
  r.engine->pushCommand(ReopenDeviceCommand{"nonesuch"});
  r.engine->pushCommand(ReopenDeviceCommand{"probe"});
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_TRUE(r.hasEvent("reopen_refused"));
  EXPECT_TRUE(r.hasEvent("device_reopened"));
  EXPECT_EQ(r.world.stage->state(), LifecycleState::Active);
  for (const auto& d : r.snap()->devices) {
    if (d.label == "probe" && d.kind == "stage") {
      EXPECT_TRUE(d.last_error.empty()) << d.last_error;
    }
  }
  // Reopening an active device is refused by the lifecycle (nothing to recover).
  EXPECT_FALSE(r.world.stage->reopen().ok());
  r.engine->pushCommand(ResetSafetyCommand{});
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_FALSE(r.snap()->safety.latched);
  r.engine->pushCommand(MoveStageCommand{"probe", {10.0, 0.0, 0.0}});
  ASSERT_TRUE(r.engine->runTicks(100));
  EXPECT_NEAR(r.world.stage->positionUm()->at(0), 10.0, 1e-6);
}

TEST(Engine, CameraSettingsGoThroughTheEngineAndOutOfRangeOnesAreRefused) {
  Rig r;
  const SnapshotPtr s0 = r.snap();
  const CameraView& v = s0->cameras.at("fine");
  EXPECT_DOUBLE_EQ(v.exposure_range_us.min, 10.0);
  EXPECT_DOUBLE_EQ(v.gain_range_db.max, 12.0);
  r.engine->pushCommand(SetCameraCommand{"fine", 2000.0, 3.0, {}});
  r.engine->pushCommand(SetCameraCommand{"nonesuch", 1000.0, {}, {}});
  r.engine->pushCommand(SetCameraCommand{"fine", {}, {}, 1.0});  // 1 s > the 0.2 s watchdog
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_TRUE(r.hasEvent("camera_set"));
  int refused = 0;
  for (const auto& e : r.snap()->recent_events) {
    refused += e.type == "camera_refused" ? 1 : 0;
  }
  EXPECT_EQ(refused, 2);
  EXPECT_NEAR(r.engine->periodS(), 1.0 / 30.0, 1e-12);
}

}  // namespace
}  // namespace umanip
