// SPDX-License-Identifier: GPL-3.0-or-later
// The task API as a newcomer meets it: a task written here, against core/engine/Task.h alone (no
// change to the engine, the snapshot or the bridge), started by the one StartTaskCommand, with its
// id in the snapshot and the events, its telemetry in samples.csv, Task::stop on cancel (a wind-
// down), on the emergency stop and on a safety trip; runTaskToEnd. And the engine's safety review:
// the emergency-stop flag read again right before actuation, and no device error dropped (a
// camera's incomplete frames, a failed force read, a failed halt, a failed record write).
#include <filesystem>
#include <fstream>
#include <sstream>

#include <gtest/gtest.h>

#include "core/engine/Engine.h"
#include "core/engine/RunFolder.h"
#include "core/engine/TaskRunner.h"
#include "tests/unit/engine/FakeDevices.h"

namespace umanip {
namespace {

using testing::CentroidPerception;
using testing::FakeWorld;

/// Moves the stage's x axis out by `distance_um`, reports how far it is from there, and comes
/// back; cancelled, it winds down by going back first. It records what stop() was told.
class OutAndBackTask final : public Task {
 public:
  explicit OutAndBackTask(double distance_um) : m_distance_um(distance_um) {}
  std::string name() const override { return "out-and-back"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) override {
    auto p = ctx.stages.latest("probe");
    if (!p) {
      return makeError(ErrorCode::InvalidState, "out-and-back: no probe position");
    }
    m_home = *p;
    m_out = *p;
    m_out[0] += m_distance_um;
    m_id = ctx.task_id;
    return std::vector<PlannedTarget>{{"probe", m_out}};
  }
  TaskStep step(const TaskContext& ctx) override {
    TaskStep s;
    const std::vector<double>& goal = m_returning ? m_home : m_out;
    const double x = ctx.stages.latest("probe").value_or(goal)[0];
    s.telemetry["distance_um"] = std::abs(goal[0] - x);
    if (!m_commanded) {
      s.commands.push_back({"probe", StageCommand::Kind::MoveAbsolute, goal});
      m_commanded = true;
    }
    if (std::abs(goal[0] - x) < 0.01) {
      if (m_returning) {
        s.phase = TaskPhase::Succeeded;
        s.message = "back home";
        return s;
      }
      s.events.push_back({"out_reached", "reached the far point", {{"x_um", x}}});
      m_returning = true;
      m_commanded = false;
    }
    s.progress = m_returning ? 0.5 : 0.0;
    return s;
  }
  bool stop(const TaskContext& ctx, StopReason why) override {
    stops.push_back(why);
    seen_id_at_stop = ctx.task_id;
    if (why != StopReason::Cancelled) {
      return false;
    }
    m_returning = true;  // wind down: back home first
    m_commanded = false;
    return true;
  }
  std::vector<std::string> stages() const override { return {"probe"}; }
  nlohmann::json result() const override { return {{"returned", m_returning}}; }

  std::vector<StopReason> stops;
  TaskId seen_id_at_stop = 0;

 private:
  double m_distance_um;
  std::vector<double> m_home, m_out;
  bool m_returning = false;
  bool m_commanded = false;
  TaskId m_id = 0;
};

/// Presses the emergency stop itself while it steps (as an operator's press lands between the
/// engine's top-of-tick check and the actuation), then asks for a velocity.
class PressesEstopTask final : public Task {
 public:
  explicit PressesEstopTask(Engine& e) : m_engine(e) {}
  std::string name() const override { return "presses-estop"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext&) override {
    return std::vector<PlannedTarget>{};
  }
  TaskStep step(const TaskContext&) override {
    TaskStep s;
    if (++m_steps == 2) {
      m_engine.emergencyStop();
    }
    s.commands.push_back({"probe", StageCommand::Kind::Velocity, {300, 0, 0}});
    return s;
  }
  std::vector<std::string> stages() const override { return {"probe"}; }

 private:
  Engine& m_engine;
  int m_steps = 0;
};

struct Rig {
  FakeWorld world;
  std::unique_ptr<Engine> engine;
  explicit Rig(EngineConfig cfg = {}, RunFolder* run = nullptr) {
    cfg.jacobians = world.jacobians();
    engine = std::make_unique<Engine>(world.ws, std::move(cfg),
                                      std::make_shared<CentroidPerception>(), run);
    EXPECT_TRUE(engine->initialize());
    EXPECT_TRUE(engine->runTicks(2));
  }
  SnapshotPtr snap() const { return engine->latestSnapshot(); }
  const EngineEvent* event(const std::string& type) const {
    for (const auto& e : snap()->recent_events) {
      if (e.type == type) {
        return &e;
      }
    }
    return nullptr;
  }
};

TEST(TaskApi, ANewTaskRunsWithItsIdEventsAndTelemetry) {
  Rig r;
  auto task = std::make_shared<OutAndBackTask>(30.0);
  const TaskId id = r.engine->pushCommand(StartTaskCommand{task});
  EXPECT_GT(id, 0u);
  EXPECT_NE(r.engine->pushCommand(ResetSafetyCommand{}), id);  // every command its own id
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_EQ(r.snap()->task.id, id);
  EXPECT_EQ(r.snap()->task.name, "out-and-back");
  ASSERT_TRUE(r.snap()->task.telemetry.count("distance_um"));
  auto state = runTaskToEnd(*r.engine, nullptr);
  EXPECT_FALSE(state);  // a null task is refused
  auto ended = r.engine->runUntil(
      [id](const Snapshot& s) { return s.task.id == id && s.task.phase != TaskPhase::Running; },
      300);
  ASSERT_TRUE(ended && *ended);
  EXPECT_EQ(r.snap()->task.phase, TaskPhase::Succeeded) << r.snap()->task.message;
  EXPECT_TRUE(task->stops.empty());  // it ended by itself: never stopped
  const EngineEvent* reached = r.event("out_reached");
  ASSERT_NE(reached, nullptr);
  EXPECT_EQ(reached->details["task_id"], id);
  const EngineEvent* end = r.event("task_ended");
  ASSERT_NE(end, nullptr);
  EXPECT_EQ(end->details["task_id"], id);
  EXPECT_NEAR(r.snap()->stages.at("probe").position_um[0], 0.0, 0.01);
}

TEST(TaskApi, CancelAsksTheTaskToStopAndItWindsDown) {
  Rig r;
  auto task = std::make_shared<OutAndBackTask>(300.0);
  const TaskId id = r.engine->pushCommand(StartTaskCommand{task});
  ASSERT_TRUE(r.engine->runTicks(3));  // on its way out
  ASSERT_GT(r.snap()->stages.at("probe").position_um[0], 1.0);
  auto st = cancelTaskToEnd(*r.engine, id);
  ASSERT_TRUE(st) << st.status().toString();
  ASSERT_EQ(task->stops.size(), 1u);
  EXPECT_EQ(task->stops[0], StopReason::Cancelled);
  EXPECT_EQ(task->seen_id_at_stop, id);
  EXPECT_EQ(st->phase, TaskPhase::Cancelled);
  EXPECT_EQ(st->id, id);
  EXPECT_NEAR(r.snap()->stages.at("probe").position_um[0], 0.0, 0.01);  // it went back first
  EXPECT_NE(r.event("task_stopping"), nullptr);
}

TEST(TaskApi, ASecondCancelEndsAWindDownAtOnce) {
  Rig r;
  auto task = std::make_shared<OutAndBackTask>(600.0);
  r.engine->pushCommand(StartTaskCommand{task});
  ASSERT_TRUE(r.engine->runTicks(5));
  r.engine->pushCommand(CancelTaskCommand{});
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_TRUE(r.snap()->task.stopping);
  EXPECT_EQ(r.snap()->task.phase, TaskPhase::Running);
  r.engine->pushCommand(CancelTaskCommand{});
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_EQ(r.snap()->task.phase, TaskPhase::Cancelled);
  EXPECT_GT(std::abs(r.snap()->stages.at("probe").position_um[0]), 1.0);  // stopped on the way
}

TEST(TaskApi, EmergencyStopAndTripsStopTheTaskWithTheirReason) {
  {
    Rig r;
    auto task = std::make_shared<OutAndBackTask>(300.0);
    r.engine->pushCommand(StartTaskCommand{task});
    ASSERT_TRUE(r.engine->runTicks(2));
    r.engine->emergencyStop();
    ASSERT_TRUE(r.engine->runTicks(1));
    ASSERT_EQ(task->stops.size(), 1u);
    EXPECT_EQ(task->stops[0], StopReason::EmergencyStop);
    EXPECT_EQ(r.snap()->task.phase, TaskPhase::Failed);  // no wind-down: motion is disabled
  }
  {
    EngineConfig cfg;
    cfg.safety.force["probe"] = {10.0, 30.0, "probe", 20.0};
    Rig r(cfg);
    r.world.contact_z_um = 10.0;  // 20 uN at z = 0, 40 uN once it is pushed in: trips
    r.world.spring_uN_per_um = 4.0;
    auto task = std::make_shared<OutAndBackTask>(300.0);
    r.engine->pushCommand(StartTaskCommand{task});
    ASSERT_TRUE(r.engine->runTicks(3));
    ASSERT_TRUE(r.snap()->safety.latched);
    ASSERT_EQ(task->stops.size(), 1u);
    EXPECT_EQ(task->stops[0], StopReason::SafetyTrip);
    EXPECT_EQ(r.snap()->task.phase, TaskPhase::Failed);
  }
}

TEST(TaskApi, ReplacingATaskStopsTheOldOne) {
  Rig r;
  auto first = std::make_shared<OutAndBackTask>(300.0);
  r.engine->pushCommand(StartTaskCommand{first});
  ASSERT_TRUE(r.engine->runTicks(2));
  const TaskId second =
      r.engine->pushCommand(StartTaskCommand{std::make_shared<OutAndBackTask>(5)});
  ASSERT_TRUE(r.engine->runTicks(1));
  ASSERT_EQ(first->stops.size(), 1u);
  EXPECT_EQ(first->stops[0], StopReason::Replaced);
  EXPECT_EQ(r.snap()->task.id, second);
}

TEST(TaskApi, RunTaskToEndReportsTheFinalStateAndCancelsOnTimeout) {
  Rig r;
  auto st = runTaskToEnd(*r.engine, std::make_shared<OutAndBackTask>(20.0));
  ASSERT_TRUE(st) << st.status().toString();
  EXPECT_EQ(st->phase, TaskPhase::Succeeded);
  EXPECT_EQ(st->result["returned"], true);
  RunToEndOptions o;
  o.timeout_s = 0.05;  // far too short for 2000 um at 2000 um/s
  auto late = runTaskToEnd(*r.engine, std::make_shared<OutAndBackTask>(2000.0), o);
  ASSERT_TRUE(late);
  EXPECT_EQ(late->phase, TaskPhase::Cancelled);
  EXPECT_NE(late->message.find("not done within"), std::string::npos) << late->message;
}

TEST(EngineSafety, AnEmergencyStopDuringTheTickStopsTheActuationToo) {
  Rig r;
  r.engine->pushCommand(StartTaskCommand{std::make_shared<PressesEstopTask>(*r.engine)});
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_EQ(r.world.stage->velocity()[0], 300.0);  // the first step moved
  ASSERT_TRUE(r.engine->runTicks(1));              // the press lands inside this step
  EXPECT_EQ(r.world.stage->velocity()[0], 0.0);    // and its velocity never went out
  EXPECT_NE(r.event("command_dropped"), nullptr);
  ASSERT_TRUE(r.engine->runTicks(1));
  EXPECT_EQ(r.snap()->safety.latch_kind, TripKind::EmergencyStop);
  EXPECT_EQ(r.world.stage->velocity()[0], 0.0);
}

TEST(EngineSafety, IncompleteFramesAreCountedAndLogged) {
  Rig r;
  r.world.camera->addFailures(3);
  ASSERT_TRUE(r.engine->runTicks(1));
  const EngineEvent* e = r.event("camera_frame_failed");
  ASSERT_NE(e, nullptr);
  EXPECT_NE(e->message.find("3 incomplete"), std::string::npos) << e->message;
  bool counted = false;
  for (const auto& d : r.snap()->devices) {
    if (d.kind == "camera" && d.label == "fine") {
      counted = d.errors == 3;
    }
  }
  EXPECT_TRUE(counted);
  ASSERT_TRUE(r.engine->runTicks(1));  // no new failures: no new event
  int n = 0;
  for (const auto& ev : r.snap()->recent_events) {
    n += ev.type == "camera_frame_failed" ? 1 : 0;
  }
  EXPECT_EQ(n, 1);
}

TEST(EngineSafety, AFailedForceReadIsAnEvent) {
  Rig r;
  r.world.force->fail_next_take = true;
  ASSERT_TRUE(r.engine->runTicks(1));
  const EngineEvent* e = r.event("force_read_failed");
  ASSERT_NE(e, nullptr);
  EXPECT_NE(e->message.find("injected"), std::string::npos);
}

TEST(EngineSafety, AFailedHaltInTheTripHandlerIsAnEvent) {
  EngineConfig cfg;
  cfg.safety.force["probe"] = {10.0, 30.0, "probe", 20.0};
  Rig r(cfg);
  r.world.stage->fail_halt = true;
  r.world.contact_z_um = 50.0;  // 100 uN at z = 0: the stop trips at once
  r.engine->pushCommand(StartTaskCommand{std::make_shared<OutAndBackTask>(100.0)});
  ASSERT_TRUE(r.engine->runTicks(2));
  ASSERT_TRUE(r.snap()->safety.latched);
  EXPECT_NE(r.event("halt_failed"), nullptr);
}

TEST(EngineSafety, AFailedRecordWriteIsAnEventInTheSnapshot) {
  const auto dir = std::filesystem::temp_directory_path() / "umanip-taskapi-record";
  std::filesystem::remove_all(dir);
  auto folder = RunFolder::create(dir);
  ASSERT_TRUE(folder);
  Rig r({}, folder->get());  // samples.csv is open; events.jsonl is not yet
  std::filesystem::remove(dir / "samples.csv");
  std::filesystem::remove_all(dir);  // events.jsonl can no longer be created
  r.engine->pushCommand(StartTaskCommand{std::make_shared<OutAndBackTask>(10.0)});
  ASSERT_TRUE(r.engine->runTicks(2));
  const EngineEvent* e = r.event("record_failed");
  ASSERT_NE(e, nullptr);
  EXPECT_NE(e->message.find("events.jsonl"), std::string::npos) << e->message;
}

TEST(TaskApi, TelemetryIsLoggedWithTheTaskIdInSamples) {
  const auto dir = std::filesystem::temp_directory_path() / "umanip-taskapi-samples";
  std::filesystem::remove_all(dir);
  auto folder = RunFolder::create(dir);
  ASSERT_TRUE(folder);
  TaskId id = 0;
  {
    Rig r({}, folder->get());
    id = r.engine->pushCommand(StartTaskCommand{std::make_shared<OutAndBackTask>(400.0)});
    ASSERT_TRUE(r.engine->runTicks(10));
  }
  folder->reset();
  std::ifstream f(dir / "samples.csv");
  std::string line;
  int rows = 0;
  while (std::getline(f, line)) {
    if (line.find(",task.distance_um,") != std::string::npos) {
      ++rows;
      std::stringstream ss(line);
      std::string t, tick, task_id;
      std::getline(ss, t, ',');
      std::getline(ss, tick, ',');
      std::getline(ss, task_id, ',');
      EXPECT_EQ(task_id, std::to_string(id));
    }
  }
  EXPECT_GE(rows, 5);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace umanip
