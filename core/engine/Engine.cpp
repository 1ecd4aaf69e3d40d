// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/engine/Engine.h"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "core/engine/RunFolder.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {
using WallClock = std::chrono::steady_clock;

template <class... Ts>
struct Overloaded : Ts... {
  using Ts::operator()...;
};
template <class... Ts>
Overloaded(Ts...) -> Overloaded<Ts...>;

}  // namespace

std::string_view taskPhaseName(TaskPhase p) noexcept {
  switch (p) {
    case TaskPhase::Idle:
      return "idle";
    case TaskPhase::Running:
      return "running";
    case TaskPhase::Succeeded:
      return "succeeded";
    case TaskPhase::Failed:
      return "failed";
    case TaskPhase::Cancelled:
      return "cancelled";
  }
  return "?";
}

std::string_view stopReasonName(StopReason r) noexcept {
  switch (r) {
    case StopReason::Cancelled:
      return "cancelled";
    case StopReason::Replaced:
      return "replaced";
    case StopReason::EmergencyStop:
      return "emergency_stop";
    case StopReason::SafetyTrip:
      return "safety_trip";
    case StopReason::Shutdown:
      return "shutdown";
  }
  return "?";
}

std::string_view tripKindName(TripKind k) noexcept {
  switch (k) {
    case TripKind::None:
      return "none";
    case TripKind::SoftLimit:
      return "soft_limit";
    case TripKind::VelocityLimit:
      return "velocity_limit";
    case TripKind::ForceStop:
      return "force_stop";
    case TripKind::StaleFrame:
      return "stale_frame";
    case TripKind::StaleSensor:
      return "stale_sensor";
    case TripKind::EmergencyStop:
      return "emergency_stop";
    case TripKind::DeviceFault:
      return "device_fault";
  }
  return "?";
}

Engine::Engine(Workstation& workstation, EngineConfig config,
               std::shared_ptr<Perception> perception, RunFolder* run)
    : m_ws(workstation),
      m_config(std::move(config)),
      m_perception(std::move(perception)),
      m_run(run),
      m_supervisor(m_config.safety) {
  for (const auto& [label, f] : m_config.safety.force) {
    m_force_stops[label] = f.stop_uN;
  }
}

Engine::~Engine() {
  stop();
}

Status Engine::initialize() {
  if (m_initialized) {
    return makeError(ErrorCode::InvalidState, "engine: initialize called twice");
  }
  if (!m_ws.clock) {
    return makeError(ErrorCode::InvalidArgument, "engine: the workstation has no clock");
  }
  if (Status s = checkSafetyConfig(m_config.safety); !s) {
    return s;
  }
  auto cit = m_ws.cameras.find(m_config.tick_camera);
  if (cit == m_ws.cameras.end() || !cit->second) {
    return makeError(ErrorCode::InvalidArgument, "engine: tick_camera=" + m_config.tick_camera +
                                                     " is not a camera of the workstation");
  }
  double period = m_config.frame_period_s;
  if (period <= 0.0) {
    const double hz = cit->second->frameRateHz();
    if (!(hz > 0.0) || !std::isfinite(hz)) {
      return makeError(ErrorCode::InvalidArgument, "engine: camera '" + m_config.tick_camera +
                                                       "' frame rate " + formatNumber(hz) +
                                                       " Hz cannot set the tick");
    }
    period = 1.0 / hz;
  }
  if (Status s = checkInRange("engine", "frame_period_s", period, 1e-4, 10.0); !s) {
    return s;
  }
  for (const auto& [key, j] : m_config.jacobians) {
    if (Status s = checkJacobian(j); !s) {
      return s.withContext("engine: jacobian " + key.first + "/" + key.second);
    }
  }
  for (const auto& e : m_config.estimators) {
    if (!e) {
      return makeError(ErrorCode::InvalidArgument, "engine: a null estimator");
    }
  }
  if (!(m_config.tick_phase_s >= 0.0 && m_config.tick_phase_s < period)) {
    return makeError(ErrorCode::InvalidArgument,
                     "engine: tick_phase_s=" + formatNumber(m_config.tick_phase_s) +
                         " is outside [0, frame period " + formatNumber(period) + " s)");
  }
  m_period_s = period;
  m_timing.nominal_period_s = period;
  if (m_config.safety.watched_cameras.empty()) {
    m_supervisor.setWatchedCameras({m_config.tick_camera});
  }
  for (const auto& [label, stage] : m_ws.stages) {
    if (!stage) {
      continue;
    }
    m_stages[label] = std::make_unique<StageHandle>(stage);
    m_supervisor.addStage(label, stage->axes());
  }
  for (const auto& [label, cam] : m_ws.cameras) {
    if (cam) {
      m_others.push_back(std::make_unique<DeviceHandle>(cam, "camera"));
      m_camera_handles[label] = m_others.back().get();
      m_stream_failures[label] = cam->streamStats().failures;
    }
  }
  for (const auto& [label, f] : m_ws.forceSensors) {
    if (f) {
      m_others.push_back(std::make_unique<DeviceHandle>(f, "force"));
      m_force_handles[label] = m_others.back().get();
    }
  }
  if (m_ws.zoomFocus) {
    m_others.push_back(std::make_unique<DeviceHandle>(m_ws.zoomFocus, "zoomfocus"));
    m_zoom_handle = m_others.back().get();
  }
  if (m_ws.light) {
    m_others.push_back(std::make_unique<DeviceHandle>(m_ws.light, "light"));
    m_light_handle = m_others.back().get();
  }
  const Timestamp now = m_ws.clock->now();
  for (const auto& [label, cam] : m_ws.cameras) {
    m_last_frame_time[label] = now;
  }
  for (const auto& [label, f] : m_ws.forceSensors) {
    m_last_sample_time[label] = now;
  }
  if (m_run) {
    if (Status s = m_run->startSamples({"t_s", "tick", "task_id", "name", "value"}); !s) {
      return s;
    }
    m_samples_open = true;
  }
  m_initialized = true;
  auto snap = std::make_shared<Snapshot>();
  snap->t_s = toSeconds(now);
  snap->timing = m_timing;
  {
    std::lock_guard lock(m_snapshot_mutex);
    m_snapshot = std::move(snap);
  }
  return {};
}

Status Engine::runTicks(std::size_t n) {
  if (!m_initialized) {
    return makeError(ErrorCode::InvalidState, "engine: runTicks before initialize");
  }
  if (m_running.load()) {
    return makeError(ErrorCode::InvalidState, "engine: runTicks while the real-time thread runs");
  }
  auto* clock = dynamic_cast<ManualClock*>(m_ws.clock.get());
  if (!clock) {
    return makeError(ErrorCode::InvalidState,
                     "engine: lockstep needs a ManualClock (use start() with a real clock)");
  }
  for (std::size_t i = 0; i < n; ++i) {
    // Lockstep ticks fall on the tick camera's frame arrivals (plus the phase), or on a grid one
    // period apart from the first tick on (nextLockstepTick). A caller may move the clock (and the
    // simulator) part of the way to the next tick in between, e.g. to sample the simulator's
    // ground truth finer than the frame rate, without moving the ticks. A clock already past the
    // next tick (the caller skipped time) ticks at the next one after now.
    const Timestamp now = clock->now();
    const Timestamp target = m_next_lockstep_tick && *m_next_lockstep_tick >= now
                                 ? *m_next_lockstep_tick
                                 : nextLockstepTick(now);
    if (Status s = clock->set(target); !s) {
      return s;
    }
    if (m_ws.advanceTo) {
      if (Status s = m_ws.advanceTo(clock->now()); !s) {
        return s.withContext("engine: simulator");
      }
    }
    tick();
    // The next tick after this one: a command may have retimed the tick (its period).
    m_next_lockstep_tick = nextLockstepTick(target);
  }
  return {};
}

Timestamp Engine::nextLockstepTick(Timestamp t) const {
  const Duration period = fromSeconds(m_period_s);
  if (m_config.tick_on_frame && m_ws.nextFrameArrival) {
    if (auto arrival = m_ws.nextFrameArrival(m_config.tick_camera)) {
      Timestamp next = *arrival + fromSeconds(m_config.tick_phase_s);
      // The workstation may lag the clock (a caller set the clock alone): the first arrival
      // after t, one camera period at a time.
      while (next <= t) {
        next += period;
      }
      // With a phase, the frame that arrived last (one period earlier) may still tick after t.
      // Not within a microsecond of t: the arrivals are whole nanoseconds of a 33 333 333.3 ns
      // period, so every third one is 1 ns off the period's grid, and that frame (already ticked
      // on at t) ticked again 1 ns later; the duplicate tick saw no new force sample and its
      // encoder record, 1 ns from the last, blew up the history's quadratic interpolation
      // (embryo-compress's indentation of 54 mm).
      constexpr Duration kRounding = std::chrono::microseconds(1);
      if (next - period > t + kRounding) {
        next -= period;
      }
      return next;
    }
  }
  return t + period;
}

Expected<bool> Engine::runUntil(const std::function<bool(const Snapshot&)>& pred,
                                std::size_t max_ticks) {
  for (std::size_t i = 0; i < max_ticks; ++i) {
    if (Status s = runTicks(1); !s) {
      return s;
    }
    if (pred(*latestSnapshot())) {
      return true;
    }
  }
  return false;
}

Status Engine::start() {
  if (!m_initialized) {
    return makeError(ErrorCode::InvalidState, "engine: start before initialize");
  }
  if (m_running.exchange(true)) {
    return makeError(ErrorCode::InvalidState, "engine: already running");
  }
  m_stop_requested = false;
  m_thread = std::thread([this] { threadMain(); });
  return {};
}

void Engine::stop() {
  if (m_running.load()) {
    {
      std::lock_guard lock(m_thread_mutex);
      m_stop_requested = true;
    }
    m_thread_cv.notify_all();
    if (m_thread.joinable()) {
      m_thread.join();
    }
    m_running = false;
  }
  if (m_initialized && m_task) {
    stopTask(StopReason::Shutdown, "the engine stopped");
  }
  stopAllStages();
}

void Engine::threadMain() {
  auto* manual = dynamic_cast<ManualClock*>(m_ws.clock.get());
  auto next = WallClock::now();
  while (!m_stop_requested.load()) {
    // Read each tick: the tick camera's frame rate may retime the engine (SetCameraCommand).
    const auto period = std::chrono::duration_cast<WallClock::duration>(fromSeconds(m_period_s));
    next += period;
    if (manual) {
      (void)manual->advance(fromSeconds(m_period_s));
    }
    if (m_ws.advanceTo) {
      if (Status s = m_ws.advanceTo(m_ws.clock->now()); !s) {
        event({toSeconds(m_ws.clock->now()), "simulator_error", s.toString(), {}});
      }
    }
    tick();
    std::unique_lock lock(m_thread_mutex);
    m_thread_cv.wait_until(lock, next, [this] { return m_stop_requested.load(); });
    if (WallClock::now() > next + period) {
      next = WallClock::now();  // fell behind: do not burst to catch up
    }
  }
}

CommandId Engine::pushCommand(Command command) {
  std::lock_guard lock(m_command_mutex);
  const CommandId id = m_next_command_id++;
  m_commands.emplace_back(id, std::move(command));
  return id;
}

SnapshotPtr Engine::latestSnapshot() const {
  std::lock_guard lock(m_snapshot_mutex);
  return m_snapshot;
}

void Engine::emergencyStop() {
  m_estop = true;
  m_ws.stopAllStages();
}

void Engine::resetEmergencyStop() {
  m_estop_reset = true;
}

void Engine::stopAllStages() {
  const double t_s = m_ws.clock ? m_ws.clock->nowSeconds() : 0.0;
  for (auto& [label, h] : m_stages) {
    if (Status s = h->stop(); !s) {
      event({t_s, "stop_failed", s.message(), {{"stage", label}}});
    }
  }
  m_last_velocity_cmd.clear();
  // The focus drive moves the objective: hold it where it is (its interface has no stop; a new
  // target at the present position ends the move).
  if (m_ws.zoomFocus && m_ws.zoomFocus->isActive() && m_ws.zoomFocus->focusMoving()) {
    if (auto f = m_ws.zoomFocus->focusUm()) {
      if (Status s = m_ws.zoomFocus->setFocusUm(*f); !s) {
        event({t_s, "stop_failed", s.message(), {{"device", "zoomfocus"}}});
      }
    }
  }
}

void Engine::event(EngineEvent e) {
  if (m_run && !m_record_failed) {
    nlohmann::json j = {{"t_s", e.t_s}, {"type", e.type}, {"message", e.message}};
    if (!e.details.empty()) {
      j["details"] = e.details;
    }
    if (Status s = m_run->appendEvent(j); !s) {
      // The record cannot take it: say so once, where the operator sees it (the snapshot).
      m_record_failed = true;
      m_events.push_back({e.t_s, "record_failed", s.message(), {}});
    }
  }
  m_events.push_back(std::move(e));
  while (m_events.size() > m_config.recent_events) {
    m_events.pop_front();
  }
}

void Engine::taskEvent(const TaskEvent& e, double t_s) {
  nlohmann::json d = e.details.is_object() ? e.details : nlohmann::json::object();
  d["task_id"] = m_task_id;
  event({t_s, e.type, e.message, d});
}

TaskContext Engine::context() const {
  return TaskContext{m_ws.clock->now(),
                     m_period_s,
                     m_perceived,
                     m_history,
                     m_supervisor.velocityLimits(),
                     m_config.jacobians,
                     m_supervisor.velocityScale(),
                     m_latest_frames,
                     m_optics,
                     [this](const std::string& stage, const std::vector<double>& target_um) {
                       return m_supervisor.checkTarget(stage, target_um);
                     },
                     m_tick_forces,
                     m_force_stops,
                     m_task ? m_task_id : 0};
}

void Engine::startTask(std::shared_ptr<Task> task, TaskId id, SafetyActions& actions) {
  const double t_s = m_ws.clock->nowSeconds();
  if (!task) {
    event({t_s, "task_refused", "no task", {{"task_id", id}}});
    return;
  }
  if (m_task) {
    stopTask(StopReason::Replaced, "replaced by " + task->name());
    if (m_task) {
      endTask(TaskPhase::Cancelled, "replaced by " + task->name());
    }
  }
  m_task_state = TaskState{id, task->name(), TaskPhase::Running, false, 0.0, "", {}, {}};
  m_task_overlays.clear();
  const nlohmann::json who = {{"task", task->name()}, {"task_id", id}};
  if (m_supervisor.latched() || m_estop.load()) {
    m_task_state.phase = TaskPhase::Failed;
    m_task_state.message = "refused: safety latched (" + m_supervisor.latch().reason + ")";
    event({t_s, "task_refused", m_task_state.message, who});
    return;
  }
  TaskContext ctx = context();
  ctx.task_id = id;
  auto planned = task->start(ctx);
  if (!planned) {
    m_task_state.phase = TaskPhase::Failed;
    m_task_state.message = planned.error().message();
    m_task_state.result = task->result();
    event({t_s, "task_refused", planned.error().message(), who});
    return;
  }
  for (const auto& p : *planned) {
    if (Status s = m_supervisor.checkTarget(p.stage, p.position_um); !s) {
      m_task_state.phase = TaskPhase::Failed;
      m_task_state.message = s.message();
      m_task_state.result = {{"refused", true}, {"code", std::string(errorCodeName(s.code()))}};
      actions.warnings.push_back({t_s, "soft_limit_refused", s.message(), who});
      return;
    }
  }
  m_task = std::move(task);
  m_task_id = id;
  m_task_stopping = false;
  event({t_s, "task_started", m_task->name(), who});
}

void Engine::stopTask(StopReason why, const std::string& message) {
  if (!m_task) {
    return;
  }
  const double t_s = m_ws.clock->nowSeconds();
  const bool may_move = why == StopReason::Cancelled && !m_supervisor.latched() && !m_estop.load();
  if (may_move && m_task_stopping) {  // a second cancel: at once
    endTask(TaskPhase::Cancelled, message + " (again: stopped at once)");
    return;
  }
  const bool winds_down = m_task->stop(context(), why) && may_move;
  if (winds_down) {
    m_task_stopping = true;
    m_task_state.stopping = true;
    event({t_s,
           "task_stopping",
           m_task->name() + ": " + message,
           {{"task_id", m_task_id}, {"reason", std::string(stopReasonName(why))}}});
    return;
  }
  endTask(why == StopReason::Cancelled || why == StopReason::Replaced ? TaskPhase::Cancelled
                                                                      : TaskPhase::Failed,
          message);
}

void Engine::endTask(TaskPhase phase, std::string message) {
  if (!m_task) {
    return;
  }
  const double t_s = m_ws.clock->nowSeconds();
  for (const auto& st : m_task->stages()) {
    auto it = m_stages.find(st);
    // After a trip the stages are already stopped (or retracting): send nothing.
    if (!m_supervisor.latched() && !m_estop.load() && it != m_stages.end() &&
        it->second->device().isActive()) {
      std::vector<double> zero(it->second->stage().axisCount(), 0.0);
      if (Status s = it->second->setVelocityUmS(zero); !s) {
        event({t_s, "stop_failed", s.message(), {{"stage", st}, {"task_id", m_task_id}}});
      }
      m_last_velocity_cmd.erase(st);
    }
  }
  m_task_state.phase = phase;
  m_task_state.stopping = false;
  m_task_state.message = std::move(message);
  m_task_state.result = m_task->result();
  if (phase == TaskPhase::Succeeded) {
    m_task_state.progress = 1.0;
  }
  event({t_s,
         "task_ended",
         m_task->name() + ": " + std::string(taskPhaseName(phase)) +
             (m_task_state.message.empty() ? "" : " (" + m_task_state.message + ")"),
         {{"result", m_task_state.result},
          {"task_id", m_task_id},
          {"phase", std::string(taskPhaseName(phase))}}});
  m_task.reset();
  m_task_stopping = false;
}

void Engine::installJacobian(const JacobianKey& key, const ImageJacobian& j,
                             const std::string& source, double t_s, bool* refused) {
  if (Status s = checkJacobian(j); !s) {
    event({t_s,
           "jacobian_refused",
           s.message(),
           {{"camera", key.first}, {"stage", key.second}, {"source", source}}});
    if (refused) {
      *refused = true;
    }
    return;
  }
  m_config.jacobians[key] = j;
  event({t_s,
         "jacobian_set",
         key.first + "/" + key.second + " (" + source + ")",
         {{"camera", key.first}, {"stage", key.second}, {"source", source}}});
}

void Engine::applyCommand(Command& command, CommandId id, SafetyActions& actions) {
  const double t_s = m_ws.clock->nowSeconds();
  std::visit(
      Overloaded{
          [&](StartTaskCommand& c) { startTask(std::move(c.task), id, actions); },
          [&](CancelTaskCommand&) { stopTask(StopReason::Cancelled, "cancelled by the operator"); },
          [&](ResetSafetyCommand&) {
            if (m_estop.load()) {
              event({t_s, "safety_reset_refused", "the emergency stop is still engaged", {}});
              return;
            }
            for (auto& [l, h] : m_stages) {
              h->rearm();
            }
            for (auto& h : m_others) {
              h->rearm();
            }
            m_supervisor.reset();
            event({t_s, "safety_reset", "latch cleared", {}});
          },
          [&](MoveStageCommand& c) {
            if (m_task) {
              event({t_s,
                     "move_refused",
                     c.stage + ": a task is running (" + m_task_state.name +
                         "); cancel it to move by hand",
                     {{"stage", c.stage}}});
              return;
            }
            std::vector<StageCommand> cmds = {
                {c.stage, StageCommand::Kind::MoveAbsolute, c.target_um}};
            std::map<std::string, std::vector<double>> none;
            auto allowed = m_supervisor.filter(cmds, none, m_period_s, actions);
            actuate(allowed);
          },
          [&](ReferenceStageCommand& c) {
            auto it = m_stages.find(c.stage);
            std::string why;
            if (it == m_stages.end()) {
              why = "no stage '" + c.stage + "' in this workstation";
            } else if (m_estop.load()) {
              why = "the emergency stop is engaged";
            } else if (m_supervisor.latched()) {
              why = "a safety trip is latched";
            } else if (m_task) {
              why = "a task is running";
            }
            if (why.empty()) {
              Status s = it->second->reference();
              why = s ? std::string() : s.message();
            }
            if (!why.empty()) {
              event({t_s, "reference_refused", c.stage + ": " + why, {{"stage", c.stage}}});
              return;
            }
            m_last_velocity_cmd.erase(c.stage);
            event({t_s, "stage_referencing", c.stage, {{"stage", c.stage}}});
          },
          [&](SetJacobianCommand& c) {
            installJacobian({c.camera, c.stage}, c.jacobian,
                            c.source.empty() ? "command" : c.source, t_s, nullptr);
          },
          [&](ClearJacobianCommand& c) {
            if (m_config.jacobians.erase({c.camera, c.stage}) > 0) {
              event({t_s,
                     "jacobian_cleared",
                     c.camera + "/" + c.stage,
                     {{"camera", c.camera}, {"stage", c.stage}}});
            }
          },
          [&](TareCommand& c) {
            // On the engine thread, between two drains of the sensor: the samples after it are
            // tared, the ones before are not.
            auto h = m_force_handles.find(c.sensor);
            Status s = h == m_force_handles.end()
                           ? makeError(ErrorCode::InvalidArgument,
                                       "no force sensor '" + c.sensor + "' in this workstation")
                           : h->second->require("tare");
            if (s) {
              s = h->second->track(m_ws.forceSensors.at(c.sensor)->tare());
            }
            event({t_s,
                   s ? "force_tared" : "tare_refused",
                   s ? c.sensor : s.message(),
                   {{"sensor", c.sensor}}});
          },
          [&](SetZoomCommand& c) {
            Status s = m_zoom_handle ? m_zoom_handle->require("setZoom")
                                     : makeError(ErrorCode::InvalidState, "no zoom drive");
            if (s) {
              s = m_zoom_handle->track(m_ws.zoomFocus->setZoom(c.zoom));
            }
            if (!s) {
              event({t_s, "zoom_refused", s.message(), {{"zoom", c.zoom}}});
              return;
            }
            event({t_s, "zoom_set", formatNumber(c.zoom), {{"zoom", c.zoom}}});
          },
          [&](SetCameraCommand& c) { setCamera(c, t_s); },
          [&](ReopenDeviceCommand& c) {
            DeviceHandle* h = nullptr;
            if (auto st = m_stages.find(c.device); st != m_stages.end()) {
              h = st->second.get();
            }
            for (auto& o : m_others) {
              h = h ? h : (o->label() == c.device ? o.get() : nullptr);
            }
            std::string why;
            if (!h) {
              why = "no such device in this workstation";
            } else if (m_task) {
              why = "a task is running (" + m_task_state.name + ")";
            } else if (Status s = h->device().reopen(); !s) {
              why = s.message();
            }
            if (!why.empty()) {
              event({t_s, "reopen_refused", c.device + ": " + why, {{"device", c.device}}});
              return;
            }
            h->reopened();
            m_last_velocity_cmd.erase(c.device);
            event({t_s,
                   "device_reopened",
                   c.device + (m_supervisor.latched() ? ": back; reset safety to move again" : ""),
                   {{"device", c.device}}});
          },
          [&](SetLightCommand& c) {
            Status s = m_light_handle ? m_light_handle->require("setIntensity")
                                      : makeError(ErrorCode::InvalidState, "no backlight");
            if (s) {
              s = m_light_handle->track(m_ws.light->setIntensity(c.intensity));
            }
            if (!s) {
              event({t_s, "light_refused", s.message(), {{"intensity", c.intensity}}});
              return;
            }
            event({t_s,
                   "light_set",
                   formatNumber(m_ws.light->intensity()),
                   {{"intensity", m_ws.light->intensity()}}});
          },
      },
      command);
}

void Engine::setCamera(const SetCameraCommand& c, double t_s) {
  auto refuse = [&](const std::string& why) {
    event({t_s, "camera_refused", c.camera + ": " + why, {{"camera", c.camera}}});
  };
  auto h = m_camera_handles.find(c.camera);
  if (h == m_camera_handles.end()) {
    refuse("no such camera in this workstation");
    return;
  }
  Camera& cam = *m_ws.cameras.at(c.camera);
  const bool ticks = c.camera == m_config.tick_camera;
  if (c.frame_rate_hz) {
    const auto& watched = m_supervisor.config().watched_cameras;
    const bool is_watched = std::find(watched.begin(), watched.end(), c.camera) != watched.end();
    if (ticks && m_config.frame_period_s > 0.0) {
      refuse("the engine's tick is fixed by the config (frame_period_s " +
             formatNumber(m_config.frame_period_s) + " s)");
      return;
    }
    if (ticks && m_task) {
      refuse("the tick camera's frame rate sets the engine's tick; not while a task runs (" +
             m_task_state.name + ")");
      return;
    }
    if (is_watched && *c.frame_rate_hz > 0.0 &&
        1.0 / *c.frame_rate_hz > m_supervisor.config().stale_frame_s) {
      refuse("a frame period of " + formatNumber(1.0 / *c.frame_rate_hz) +
             " s exceeds the stale-frame watchdog's " +
             formatNumber(m_supervisor.config().stale_frame_s) + " s");
      return;
    }
  }
  Status s = h->second->require("set camera");
  // The frame rate first: the camera may shorten the exposure to fit its period, and an exposure
  // given with it is then checked against the new period.
  if (s && c.frame_rate_hz) {
    s = h->second->track(cam.setFrameRateHz(*c.frame_rate_hz));
    if (s && ticks) {
      const double hz = cam.frameRateHz();
      if (hz > 0.0 && std::isfinite(hz)) {
        m_period_s = 1.0 / hz;
        m_timing.nominal_period_s = m_period_s;
        event({t_s, "tick_retimed", formatNumber(m_period_s) + " s", {{"period_s", m_period_s}}});
      }
    }
  }
  if (s && c.exposure_us) {
    s = h->second->track(cam.setExposureUs(*c.exposure_us));
  }
  if (s && c.gain_db) {
    s = h->second->track(cam.setGainDb(*c.gain_db));
  }
  if (!s) {
    refuse(s.message());
    return;
  }
  const double exposure = cam.exposureUs(), gain = cam.gainDb(), rate = cam.frameRateHz();
  event({t_s,
         "camera_set",
         c.camera + ": exposure " + formatNumber(exposure) + " us, gain " + formatNumber(gain) +
             " dB, " + formatNumber(rate) + " Hz",
         {{"camera", c.camera},
          {"exposure_us", exposure},
          {"gain_db", gain},
          {"frame_rate_hz", rate}}});
}

void Engine::actuate(const std::vector<StageCommand>& commands) {
  // The emergency stop may have been pressed while this tick was already past its first check:
  // nothing reaches a stage after it (Engine::emergencyStop stopped them from its own thread).
  if (m_estop.load()) {
    if (!commands.empty()) {
      event({m_ws.clock->nowSeconds(),
             "command_dropped",
             "emergency stop: " + std::to_string(commands.size()) + " stage command(s) not sent",
             {}});
    }
    return;
  }
  for (const auto& c : commands) {
    auto it = m_stages.find(c.stage);
    if (it == m_stages.end()) {
      event({m_ws.clock->nowSeconds(),
             "command_refused",
             "no stage '" + c.stage + "' in this workstation",
             {{"stage", c.stage}}});
      continue;
    }
    Status s;
    switch (c.kind) {
      case StageCommand::Kind::Velocity:
        s = it->second->setVelocityUmS(c.values);
        if (s) {
          m_last_velocity_cmd[c.stage] = c.values;
        }
        break;
      case StageCommand::Kind::MoveAbsolute:
        s = it->second->moveAbsoluteUm(c.values);
        m_last_velocity_cmd.erase(c.stage);
        break;
      case StageCommand::Kind::Halt:
        s = it->second->halt();
        m_last_velocity_cmd.erase(c.stage);
        break;
    }
    if (!s) {
      // The supervisor allowed this command: a stage (or its controller) refusing it is a device
      // fault whatever the code (a PI controller's "not referenced", "out of limits", "syntax
      // error"): every stage stops and the latch holds until the operator resets it.
      SafetyActions a;
      m_supervisor.trip(TripKind::DeviceFault, s.message(), {{"stage", c.stage}}, a);
      execute(a);
    }
  }
}

void Engine::execute(SafetyActions& actions) {
  const double t_s = m_ws.clock->nowSeconds();
  if (actions.stop_all) {
    m_ws.stopAllStages();
    stopAllStages();
  }
  for (const auto& st : actions.halt_stages) {
    auto it = m_stages.find(st);
    if (it != m_stages.end()) {
      if (Status s = it->second->halt(); !s) {
        event({t_s, "halt_failed", s.message(), {{"stage", st}}});
      }
      m_last_velocity_cmd.erase(st);
    }
  }
  for (const auto& [st, target] : actions.retract_to_um) {
    auto it = m_stages.find(st);
    if (it != m_stages.end()) {
      Status s = it->second->moveAbsoluteUm(target);
      event({t_s,
             s ? "retract" : "retract_failed",
             s ? "retracting stage '" + st + "'" : s.message(),
             {{"stage", st}, {"target_um", target}}});
    }
  }
  for (auto& t : actions.trips) {
    nlohmann::json d = t.details;
    d["kind"] = std::string(tripKindName(t.kind));
    event({t_s, "trip", t.reason, d});
  }
  for (auto& w : actions.warnings) {
    w.t_s = t_s;
    event(w);
  }
  if (!actions.trips.empty() && m_task) {
    const Trip& first = actions.trips.front();
    const std::string kind(tripKindName(first.kind));
    stopTask(
        first.kind == TripKind::EmergencyStop ? StopReason::EmergencyStop : StopReason::SafetyTrip,
        "safety stop (" + kind + "): " + first.reason);
    m_task_state.result["trip"] = kind;
  }
  actions = SafetyActions{};
}

void Engine::senseCameras(PerceptionInput& pin, std::map<std::string, double>& frame_age,
                          Timestamp now) {
  const double t_s = toSeconds(now);
  for (const auto& [label, cam] : m_ws.cameras) {
    FramePtr f = cam && cam->isActive() ? cam->latestFrame() : nullptr;
    if (f) {
      auto last = m_last_sequence.find(label);
      if (last != m_last_sequence.end() && f->sequence > last->second + 1) {
        m_frames_dropped[label] += f->sequence - last->second - 1;
      }
      m_last_sequence[label] = f->sequence;
      ++m_frames_received[label];
      m_latest_frames[label] = f;
      m_last_frame_time[label] = now;
    }
    // Incomplete or corrupt frames the camera threw away: counted on its handle and logged, like a
    // failed stage call.
    if (cam) {
      const std::uint64_t failures = cam->streamStats().failures;
      std::uint64_t& seen = m_stream_failures[label];
      if (failures > seen) {
        const std::uint64_t n = failures - seen;
        seen = failures;
        auto h = m_camera_handles.find(label);
        for (std::uint64_t k = 0; h != m_camera_handles.end() && k < n; ++k) {
          (void)h->second->track(
              makeError(ErrorCode::HardwareFault, "camera '" + label + "': incomplete frame"));
        }
        event({t_s,
               "camera_frame_failed",
               "camera '" + label + "': " + std::to_string(n) + " incomplete frame(s)",
               {{"camera", label}, {"failures", failures}}});
      }
    }
    pin.new_frames[label] = f;
    frame_age[label] = toSeconds(now - m_last_frame_time[label]);
  }
  pin.latest_frames = m_latest_frames;
}

void Engine::senseForces(std::map<std::string, std::vector<ForceSample>>& forces,
                         std::map<std::string, double>& sample_age, Timestamp now, double t_s) {
  for (const auto& [label, f] : m_ws.forceSensors) {
    if (f && f->isActive()) {
      auto s = f->takeSamples();
      if (!s) {
        auto h = m_force_handles.find(label);
        if (h != m_force_handles.end()) {
          (void)h->second->track(s.status());
        }
        event({t_s, "force_read_failed", s.error().message(), {{"sensor", label}}});
      } else if (!s->empty()) {
        m_last_sample_time[label] = now;
        m_latest_force[label] = s->back().force_uN;
        forces[label] = std::move(*s);
      }
    }
    sample_age[label] = toSeconds(now - m_last_sample_time[label]);
  }
  m_tick_forces = forces;
}

void Engine::runEstimators(double t_s) {
  for (const auto& e : m_config.estimators) {
    EstimatorStep st = e->update(context());
    for (const auto& [key, j] : st.jacobians) {
      installJacobian(key, j, e->name(), t_s, nullptr);
    }
    for (const auto& key : st.forget) {
      if (m_config.jacobians.erase(key) > 0) {
        event({t_s,
               "jacobian_cleared",
               key.first + "/" + key.second + " (" + e->name() + ")",
               {{"camera", key.first}, {"stage", key.second}, {"source", e->name()}}});
      }
    }
    for (const auto& ev : st.events) {
      nlohmann::json d = ev.details.is_object() ? ev.details : nlohmann::json::object();
      d["source"] = e->name();
      event({t_s, ev.type, ev.message, d});
    }
    for (const auto& [k, v] : st.telemetry) {
      m_estimator_telemetry[e->name() + "." + k] = v;
    }
  }
}

void Engine::stepTask(const std::map<std::string, std::vector<double>>& positions, double t_s,
                      SafetyActions& actions) {
  if (!m_task || m_supervisor.latched()) {
    return;
  }
  TaskStep step = m_task->step(context());
  m_task_overlays = std::move(step.overlays);
  m_task_state.progress = step.progress;
  m_task_state.message = step.message;
  m_task_state.telemetry = std::move(step.telemetry);
  for (const auto& e : step.events) {
    taskEvent(e, t_s);
  }
  auto allowed = m_supervisor.filter(step.commands, positions, m_period_s, actions);
  execute(actions);
  if (!m_task) {
    return;  // a trip ended it
  }
  if (!m_supervisor.latched()) {
    actuate(allowed);
    if (step.focus_um) {
      Status s = m_zoom_handle ? m_zoom_handle->require("setFocusUm")
                               : makeError(ErrorCode::InvalidState, "no focus drive");
      if (s) {
        s = m_zoom_handle->track(m_ws.zoomFocus->setFocusUm(*step.focus_um));
      }
      if (!s) {
        step.phase = TaskPhase::Failed;
        step.message = "focus: " + s.message();
      }
    }
    for (const auto& [key, j] : step.jacobians) {
      bool refused = false;
      installJacobian(key, j, m_task->name(), t_s, &refused);
      if (refused) {
        step.phase = TaskPhase::Failed;
        step.message = "calibration result refused: " + checkJacobian(j).message();
        break;
      }
    }
  }
  if (m_task && step.phase != TaskPhase::Running) {
    // A task winding down after a cancel ends Cancelled when its wind-down succeeded.
    const TaskPhase phase =
        m_task_stopping && step.phase == TaskPhase::Succeeded ? TaskPhase::Cancelled : step.phase;
    endTask(phase, step.message);
  }
}

void Engine::tick() {
  const auto wall0 = WallClock::now();
  const Timestamp now = m_ws.clock->now();
  const double t_s = toSeconds(now);
  ++m_tick;
  // The optics first: a task started by this tick's commands sees them.
  m_optics.reset();
  if (m_ws.zoomFocus && m_ws.zoomFocus->isActive()) {
    const ZoomFocus& zf = *m_ws.zoomFocus;
    auto zoom = zf.zoom();
    auto focus = zf.focusUm();
    if (zoom && focus) {
      m_optics =
          OpticsView{*zoom,           zf.targetZoom(), zf.zoomMoving(), *focus, zf.focusMoving(),
                     zf.minFocusUm(), zf.maxFocusUm()};
    }
  }
  if (m_prev_tick) {
    // Lockstep: the clock's period (exact). Real time: the wall-clock period (the real jitter).
    double period = m_running.load() && m_prev_wall
                        ? std::chrono::duration<double>(wall0 - *m_prev_wall).count()
                        : toSeconds(now - *m_prev_tick);
    m_timing.last_period_s = period;
    const double j = period - m_period_s;
    m_jitter_sq_sum += j * j;
    m_timing.jitter_max_s = std::max(m_timing.jitter_max_s, std::abs(j));
    m_timing.jitter_rms_s = std::sqrt(m_jitter_sq_sum / static_cast<double>(m_timing.ticks + 1));
  }
  m_prev_tick = now;
  m_prev_wall = wall0;
  ++m_timing.ticks;

  SafetyActions actions;
  // 1. Emergency stop, read first.
  if (m_estop.load()) {
    if (!m_estop_seen) {
      m_estop_seen = true;
      m_supervisor.trip(TripKind::EmergencyStop, "emergency stop pressed", {}, actions);
    }
    m_ws.stopAllStages();
  }
  if (m_estop_reset.exchange(false)) {
    m_estop = false;
    m_estop_seen = false;
    if (m_supervisor.latch().kind == TripKind::EmergencyStop) {
      m_supervisor.reset();
    }
    event({t_s, "emergency_stop_reset", "emergency stop released", {}});
  }
  execute(actions);

  // 2. Commands.
  std::vector<std::pair<CommandId, Command>> commands;
  {
    std::lock_guard lock(m_command_mutex);
    commands.swap(m_commands);
  }
  for (auto& [id, c] : commands) {
    applyCommand(c, id, actions);
    execute(actions);
  }

  // 3. Sense.
  PerceptionInput pin;
  pin.now = now;
  std::map<std::string, double> frame_age;
  senseCameras(pin, frame_age, now);
  std::map<std::string, std::vector<double>> positions;
  for (auto& [label, h] : m_stages) {
    if (!h->device().isActive()) {
      continue;
    }
    auto p = h->positionUm();
    if (p) {
      m_history.record(label, now, *p);
      positions[label] = *p;
    }
  }
  std::map<std::string, std::vector<ForceSample>> forces;
  std::map<std::string, double> sample_age;
  senseForces(forces, sample_age, now, t_s);

  // 4. Perceive, then the background estimators.
  m_perceived = PerceptionOutput{};
  if (m_perception) {
    pin.stages = &m_history;
    pin.commanded_v_um_s = &m_last_velocity_cmd;
    pin.jacobians = &m_config.jacobians;
    m_perception->perceive(pin, m_perceived);
    for (const auto& [type, message] : m_perceived.events) {
      event({t_s, type, message, {}});
    }
  }
  runEstimators(t_s);

  // 5. Health and watchdogs.
  for (auto& [label, h] : m_stages) {
    if (auto f = h->newFault()) {
      m_supervisor.trip(TripKind::DeviceFault, *f, {{"device", label}}, actions);
    }
  }
  for (auto& h : m_others) {
    if (auto f = h->newFault()) {
      m_supervisor.trip(TripKind::DeviceFault, *f, {{"device", h->label()}}, actions);
    }
  }
  const bool motion_expected = m_task != nullptr;
  m_supervisor.observeFrames(frame_age, motion_expected, actions);
  m_supervisor.observeForces(forces, sample_age, positions, motion_expected, t_s, actions);
  execute(actions);

  // 6-8. Task, supervisor, actuation.
  stepTask(positions, t_s, actions);

  // 9. Record and publish.
  const double duration = std::chrono::duration<double>(WallClock::now() - wall0).count();
  m_timing.last_tick_duration_s = duration;
  m_timing.max_tick_duration_s = std::max(m_timing.max_tick_duration_s, duration);
  if (duration > m_period_s) {
    ++m_timing.overruns;
  }
  SnapshotPtr snap = publish(pin, frame_age, positions, forces, sample_age, t_s);
  if (m_samples_open) {
    recordSamples(*snap, duration);
  }
  std::lock_guard lock(m_snapshot_mutex);
  m_snapshot = std::move(snap);
}

SnapshotPtr Engine::publish(const PerceptionInput& pin,
                            const std::map<std::string, double>& frame_age,
                            const std::map<std::string, std::vector<double>>& positions,
                            const std::map<std::string, std::vector<ForceSample>>& forces,
                            const std::map<std::string, double>& sample_age, double t_s) {
  auto snap = std::make_shared<Snapshot>();
  snap->tick = m_tick;
  snap->t_s = t_s;
  for (const auto& [label, cam] : m_ws.cameras) {
    CameraView v;
    v.camera = label;
    auto lf = m_latest_frames.find(label);
    v.frame = lf == m_latest_frames.end() ? nullptr : lf->second;
    auto nf = pin.new_frames.find(label);
    v.new_this_tick = nf != pin.new_frames.end() && nf->second != nullptr;
    v.last_frame_age_s = frame_age.at(label);
    v.frame_age_s = v.frame ? t_s - toSeconds(v.frame->timestamp) : 0.0;
    v.frames_received = m_frames_received[label];
    // Sequence gaps alone: every exposed frame has a number, so a gap is a frame the engine never
    // processed, whether it was replaced in the mailbox or lost on the way. Adding the camera's own
    // drop counter would count mailbox drops twice and frames from before the engine started.
    v.frames_dropped = m_frames_dropped[label];
    if (cam) {
      v.exposure_us = cam->exposureUs();
      v.gain_db = cam->gainDb();
      v.frame_rate_hz = cam->frameRateHz();
      v.exposure_range_us = cam->exposureRangeUs();
      v.gain_range_db = cam->gainRangeDb();
      v.frame_rate_range_hz = cam->frameRateRangeHz();
    }
    snap->cameras[label] = std::move(v);
  }
  snap->overlays = m_perceived.overlays;
  snap->overlays.insert(snap->overlays.end(), m_task_overlays.begin(), m_task_overlays.end());
  snap->features = m_perceived.features;
  snap->optics = m_optics;
  if (m_ws.light && m_ws.light->isActive()) {
    snap->light = LightView{m_ws.light->intensity()};
  }
  for (const auto& [label, p] : positions) {
    StageView sv{label, p, std::vector<double>(p.size(), 0.0)};
    auto vc = m_last_velocity_cmd.find(label);
    if (vc != m_last_velocity_cmd.end()) {
      sv.command_v_um_s = vc->second;
    }
    snap->stages[label] = std::move(sv);
  }
  for (const auto& [label, f] : m_ws.forceSensors) {
    ForceView fv;
    fv.sensor = label;
    auto it = forces.find(label);
    if (it != forces.end()) {
      fv.samples = it->second;
    }
    fv.latest_uN = m_latest_force[label];
    fv.stale = sample_age.at(label) > m_config.safety.stale_sensor_s;
    if (auto lim = m_supervisor.config().force.find(label);
        lim != m_supervisor.config().force.end()) {
      fv.warn_uN = lim->second.warn_uN;
      fv.stop_uN = lim->second.stop_uN;
    }
    snap->forces[label] = std::move(fv);
  }
  snap->task = m_task_state;
  snap->jacobians = m_config.jacobians;
  snap->estimators = m_estimator_telemetry;
  for (const auto& [label, h] : m_stages) {
    snap->devices.push_back(h->health());
  }
  for (const auto& h : m_others) {
    snap->devices.push_back(h->health());
  }
  snap->timing = m_timing;
  snap->safety.emergency_stop = m_estop.load();
  snap->safety.latched = m_supervisor.latched();
  snap->safety.latch_kind = m_supervisor.latch().kind;
  snap->safety.latch_reason = m_supervisor.latch().reason;
  snap->safety.force_warning = m_supervisor.forceWarning();
  snap->safety.trips = m_supervisor.tripCount();
  snap->recent_events.assign(m_events.begin(), m_events.end());
  return snap;
}

void Engine::recordSamples(const Snapshot& snap, double duration_s) {
  std::vector<std::pair<std::string, double>> values;
  for (const auto& [label, sv] : snap.stages) {
    auto h = m_stages.find(label);
    const std::vector<AxisInfo>* axes = h != m_stages.end() ? &h->second->stage().axes() : nullptr;
    for (std::size_t i = 0; i < sv.position_um.size(); ++i) {
      const std::string axis =
          axes && i < axes->size() ? (*axes)[i].name : "axis" + std::to_string(i);
      values.emplace_back("stage." + label + "." + axis + "_um", sv.position_um[i]);
      if (i < sv.command_v_um_s.size()) {
        values.emplace_back("stage." + label + ".v_" + axis + "_um_s", sv.command_v_um_s[i]);
      }
    }
  }
  for (const auto& [label, f] : snap.forces) {
    values.emplace_back("force." + label + "_uN", f.latest_uN);
  }
  values.emplace_back("tick_duration_s", duration_s);
  if (m_task || snap.task.phase == TaskPhase::Running) {
    for (const auto& [k, v] : snap.task.telemetry) {
      values.emplace_back("task." + k, v);
    }
  }
  for (const auto& [k, v] : snap.estimators) {
    values.emplace_back(k, v);
  }
  if (m_config.extra_sample) {
    for (const auto& [k, v] : m_config.extra_sample(snap)) {
      values.emplace_back(k, v);
    }
  }
  const TaskId id = snap.task.phase == TaskPhase::Running ? snap.task.id : 0;
  if (Status s = m_run->appendNamedSamples(snap.t_s, snap.tick, id, values);
      !s && !m_record_failed) {
    m_record_failed = true;
    event({snap.t_s, "record_failed", s.message(), {}});
  }
}

}  // namespace umanip
