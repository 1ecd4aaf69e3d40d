// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/engine/Engine.h"

#include <chrono>
#include <cmath>

#include "core/engine/RunFolder.h"
#include "core/engine/ServoTask.h"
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

bool isDeviceFault(const Status& s) {
  switch (s.code()) {
    case ErrorCode::NotConnected:
    case ErrorCode::Timeout:
    case ErrorCode::HardwareFault:
      return true;
    default:
      return false;
  }
}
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
    }
  }
  for (const auto& [label, f] : m_ws.forceSensors) {
    if (f) {
      m_others.push_back(std::make_unique<DeviceHandle>(f, "force"));
    }
  }
  if (m_ws.zoomFocus) {
    m_others.push_back(std::make_unique<DeviceHandle>(m_ws.zoomFocus, "zoomfocus"));
    m_zoom_handle = m_others.back().get();
  }
  if (m_ws.light) {
    m_others.push_back(std::make_unique<DeviceHandle>(m_ws.light, "light"));
  }
  const Timestamp now = m_ws.clock->now();
  for (const auto& [label, cam] : m_ws.cameras) {
    m_last_frame_time[label] = now;
  }
  for (const auto& [label, f] : m_ws.forceSensors) {
    m_last_sample_time[label] = now;
  }
  if (m_run) {
    std::vector<std::string> cols = {"t_s",           "tick",           "measured_u_px",
                                     "measured_v_px", "predicted_u_px", "predicted_v_px",
                                     "target_u_px",   "target_v_px",    "error_px",
                                     "v0_um_s",       "v1_um_s",        "v2_um_s"};
    for (const auto& [label, f] : m_ws.forceSensors) {
      cols.push_back("force_" + label + "_uN");
    }
    cols.push_back("tick_duration_s");
    for (const auto& c : m_config.extra_sample_columns) {
      cols.push_back(c);
    }
    if (Status s = m_run->startSamples(cols); !s) {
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
  const Duration period = fromSeconds(m_period_s);
  for (std::size_t i = 0; i < n; ++i) {
    // Lockstep ticks fall on a grid one period apart, from the first tick on. A caller may move
    // the clock (and the simulator) part of the way to the next tick in between, e.g. to sample
    // the simulator's ground truth finer than the frame rate, without moving the grid. A clock
    // already past the next tick (the caller skipped time) ticks one period after now.
    const Timestamp now = clock->now();
    const Timestamp target =
        m_next_lockstep_tick && *m_next_lockstep_tick >= now ? *m_next_lockstep_tick : now + period;
    if (Status s = clock->set(target); !s) {
      return s;
    }
    if (m_ws.advanceTo) {
      if (Status s = m_ws.advanceTo(clock->now()); !s) {
        return s.withContext("engine: simulator");
      }
    }
    tick();
    m_next_lockstep_tick = target + period;
  }
  return {};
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
  if (!m_running.load()) {
    return;
  }
  {
    std::lock_guard lock(m_thread_mutex);
    m_stop_requested = true;
  }
  m_thread_cv.notify_all();
  if (m_thread.joinable()) {
    m_thread.join();
  }
  m_running = false;
  stopAllStages();
}

void Engine::threadMain() {
  auto* manual = dynamic_cast<ManualClock*>(m_ws.clock.get());
  const auto period = std::chrono::duration_cast<WallClock::duration>(fromSeconds(m_period_s));
  auto next = WallClock::now();
  while (!m_stop_requested.load()) {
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

void Engine::pushCommand(Command command) {
  std::lock_guard lock(m_command_mutex);
  m_commands.push_back(std::move(command));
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
  for (auto& [label, h] : m_stages) {
    (void)h->stop();
  }
  m_last_velocity_cmd.clear();
  // The focus drive moves the objective: hold it where it is (its interface has no stop; a new
  // target at the present position ends the move).
  if (m_ws.zoomFocus && m_ws.zoomFocus->isActive() && m_ws.zoomFocus->focusMoving()) {
    if (auto f = m_ws.zoomFocus->focusUm()) {
      (void)m_ws.zoomFocus->setFocusUm(*f);
    }
  }
}

void Engine::event(EngineEvent e) {
  if (m_run) {
    nlohmann::json j = {{"t_s", e.t_s}, {"type", e.type}, {"message", e.message}};
    if (!e.details.empty()) {
      j["details"] = e.details;
    }
    (void)m_run->appendEvent(j);
  }
  m_events.push_back(std::move(e));
  while (m_events.size() > m_config.recent_events) {
    m_events.pop_front();
  }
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
                     m_force_stops};
}

void Engine::startTask(std::shared_ptr<Task> task, SafetyActions& actions) {
  const double t_s = m_ws.clock->nowSeconds();
  if (!task) {
    return;
  }
  if (m_task && m_task_state.phase == TaskPhase::Running) {
    endTask(TaskPhase::Cancelled, "replaced by " + task->name());
  }
  m_task_state = TaskState{task->name(), TaskPhase::Running, 0.0, "", nlohmann::json::object()};
  m_task_overlays.clear();
  if (m_supervisor.latched() || m_estop.load()) {
    m_task_state.phase = TaskPhase::Failed;
    m_task_state.message = "refused: safety latched (" + m_supervisor.latch().reason + ")";
    event({t_s, "task_refused", m_task_state.message, {{"task", task->name()}}});
    return;
  }
  TaskContext ctx = context();
  auto planned = task->start(ctx);
  if (!planned) {
    m_task_state.phase = TaskPhase::Failed;
    m_task_state.message = planned.error().message();
    event({t_s, "task_refused", planned.error().message(), {{"task", task->name()}}});
    return;
  }
  for (const auto& p : *planned) {
    if (Status s = m_supervisor.checkTarget(p.stage, p.position_um); !s) {
      m_task_state.phase = TaskPhase::Failed;
      m_task_state.message = s.message();
      m_task_state.result = {{"refused", true}, {"code", std::string(errorCodeName(s.code()))}};
      actions.warnings.push_back(
          {t_s, "soft_limit_refused", s.message(), {{"task", task->name()}}});
      return;
    }
  }
  m_task = std::move(task);
  event({t_s, "task_started", m_task->name(), {}});
}

void Engine::endTask(TaskPhase phase, std::string message) {
  if (!m_task) {
    return;
  }
  for (const auto& st : m_task->stages()) {
    auto it = m_stages.find(st);
    // After a trip the stages are already stopped (or retracting): send nothing.
    if (!m_supervisor.latched() && it != m_stages.end() && it->second->device().isActive()) {
      std::vector<double> zero(it->second->stage().axisCount(), 0.0);
      (void)it->second->setVelocityUmS(zero);
      m_last_velocity_cmd.erase(st);
    }
  }
  m_task_state.phase = phase;
  m_task_state.message = std::move(message);
  m_task_state.result = m_task->result();
  if (phase == TaskPhase::Succeeded) {
    m_task_state.progress = 1.0;
  }
  event({m_ws.clock->nowSeconds(),
         "task_ended",
         m_task->name() + ": " + std::string(taskPhaseName(phase)) +
             (m_task_state.message.empty() ? "" : " (" + m_task_state.message + ")"),
         {{"result", m_task_state.result}}});
  m_task.reset();
  m_servo.active = false;
}

ServoTaskConfig Engine::servoConfig(const std::string& camera, const std::string& feature,
                                    const std::string& stage, ServoLawKind law) const {
  ServoTaskConfig cfg;
  cfg.camera = camera;
  cfg.feature = feature;
  cfg.stage = stage;
  cfg.law = law;
  cfg.gains = m_config.gains;
  return cfg;
}

void Engine::startServoTask(const std::string& name, const ServoTaskConfig& cfg, double t_s,
                            SafetyActions& actions) {
  auto task = ServoTask::create(cfg);
  if (!task) {
    m_task_state = {name, TaskPhase::Failed, 0.0, task.error().message(), {}};
    event({t_s, "task_refused", task.error().message(), {}});
    return;
  }
  startTask(*task, actions);
}

void Engine::applyCommand(Command& command, SafetyActions& actions) {
  const double t_s = m_ws.clock->nowSeconds();
  std::visit(
      Overloaded{
          [&](ServoToPointCommand& c) {
            ServoTaskConfig cfg = servoConfig(c.camera, c.feature, c.stage, c.law);
            cfg.target = c.target;
            cfg.tolerance_px = c.tolerance_px;
            cfg.hold_s = c.hold_s;
            cfg.timeout_s = c.timeout_s;
            cfg.finish_when_settled = c.finish_when_settled;
            startServoTask("servo-to-point", cfg, t_s, actions);
          },
          [&](TrajectoryCommand& c) {
            ServoTaskConfig cfg = servoConfig(c.camera, c.feature, c.stage, c.law);
            cfg.path = c.path;
            cfg.timeout_s = c.duration_s;
            startServoTask("trajectory", cfg, t_s, actions);
          },
          [&](StartTaskCommand& c) { startTask(std::move(c.task), actions); },
          [&](CancelTaskCommand&) {
            if (m_task) {
              endTask(TaskPhase::Cancelled, "cancelled by the operator");
            }
          },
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
            SafetyActions local;
            std::vector<StageCommand> cmds = {
                {c.stage, StageCommand::Kind::MoveAbsolute, c.target_um}};
            std::map<std::string, std::vector<double>> none;
            auto allowed = m_supervisor.filter(cmds, none, m_period_s, actions);
            actuate(allowed);
          },
          [&](SetJacobianCommand& c) {
            if (Status s = checkJacobian(c.jacobian); !s) {
              event({t_s, "jacobian_refused", s.message(), {}});
              return;
            }
            m_config.jacobians[{c.camera, c.stage}] = c.jacobian;
            event({t_s, "jacobian_set", c.camera + "/" + c.stage, {}});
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
      },
      command);
}

void Engine::actuate(const std::vector<StageCommand>& commands) {
  for (const auto& c : commands) {
    auto it = m_stages.find(c.stage);
    if (it == m_stages.end()) {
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
        break;
      case StageCommand::Kind::Halt:
        s = it->second->halt();
        m_last_velocity_cmd.erase(c.stage);
        break;
    }
    if (!s) {
      const double t_s = m_ws.clock->nowSeconds();
      if (isDeviceFault(s) || s.code() == ErrorCode::InvalidState) {
        SafetyActions a;
        m_supervisor.trip(TripKind::DeviceFault, s.message(), {{"stage", c.stage}}, a);
        execute(a);
      } else {
        event({t_s, "command_refused", s.message(), {{"stage", c.stage}}});
      }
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
      (void)it->second->halt();
      m_last_velocity_cmd.erase(st);
    }
  }
  for (const auto& [st, target] : actions.retract_to_um) {
    auto it = m_stages.find(st);
    if (it != m_stages.end()) {
      Status s = it->second->moveAbsoluteUm(target);
      event({t_s,
             "retract",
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
    endTask(TaskPhase::Failed,
            "safety stop (" + std::string(tripKindName(first.kind)) + "): " + first.reason);
    m_task_state.result["trip"] = std::string(tripKindName(first.kind));
  }
  actions = SafetyActions{};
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
  // Timing: the clock period in lockstep (exact), wall-clock period in real time.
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
  std::vector<Command> commands;
  {
    std::lock_guard lock(m_command_mutex);
    commands.swap(m_commands);
  }
  for (auto& c : commands) {
    applyCommand(c, actions);
    execute(actions);
  }

  // 3. Sense.
  PerceptionInput pin;
  pin.now = now;
  std::map<std::string, double> frame_age;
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
    pin.new_frames[label] = f;
    frame_age[label] = toSeconds(now - m_last_frame_time[label]);
  }
  pin.latest_frames = m_latest_frames;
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
  for (const auto& [label, f] : m_ws.forceSensors) {
    if (f && f->isActive()) {
      auto s = f->takeSamples();
      if (s && !s->empty()) {
        m_last_sample_time[label] = now;
        m_latest_force[label] = s->back().force_uN;
        forces[label] = std::move(*s);
      }
    }
    sample_age[label] = toSeconds(now - m_last_sample_time[label]);
  }
  m_tick_forces = forces;

  // 4. Perceive.
  m_perceived = PerceptionOutput{};
  if (m_perception) {
    m_perception->perceive(pin, m_perceived);
  }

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
  if (m_task && !m_supervisor.latched()) {
    TaskStep step = m_task->step(context());
    m_task_overlays = std::move(step.overlays);
    if (step.servo) {
      m_servo = *step.servo;
    }
    m_task_state.progress = step.progress;
    m_task_state.message = step.message;
    auto allowed = m_supervisor.filter(step.commands, positions, m_period_s, actions);
    execute(actions);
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
        if (Status s = checkJacobian(j); !s) {
          step.phase = TaskPhase::Failed;
          step.message = "calibration result refused: " + s.message();
          event({t_s, "jacobian_refused", s.message(), {}});
          break;
        }
        m_config.jacobians[key] = j;
        event({t_s, "jacobian_set", key.first + "/" + key.second, {{"source", m_task->name()}}});
      }
    }
    if (m_task && step.phase != TaskPhase::Running) {
      endTask(step.phase, step.message);
    }
  }

  // 9. Record and publish.
  const double duration = std::chrono::duration<double>(WallClock::now() - wall0).count();
  m_timing.last_tick_duration_s = duration;
  m_timing.max_tick_duration_s = std::max(m_timing.max_tick_duration_s, duration);
  if (duration > m_period_s) {
    ++m_timing.overruns;
  }

  auto snap = std::make_shared<Snapshot>();
  snap->tick = m_tick;
  snap->t_s = t_s;
  for (const auto& [label, cam] : m_ws.cameras) {
    CameraView v;
    v.camera = label;
    auto lf = m_latest_frames.find(label);
    v.frame = lf == m_latest_frames.end() ? nullptr : lf->second;
    v.new_this_tick = pin.new_frames[label] != nullptr;
    v.last_frame_age_s = frame_age[label];
    v.frames_received = m_frames_received[label];
    // Sequence gaps alone: every exposed frame has a number, so a gap is a frame the engine never
    // processed, whether it was replaced in the mailbox or lost on the way. Adding the camera's own
    // drop counter would count mailbox drops twice and frames from before the engine started.
    v.frames_dropped = m_frames_dropped[label];
    snap->cameras[label] = std::move(v);
  }
  snap->overlays = m_perceived.overlays;
  snap->overlays.insert(snap->overlays.end(), m_task_overlays.begin(), m_task_overlays.end());
  snap->features = m_perceived.features;
  snap->optics = m_optics;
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
    fv.stale = sample_age[label] > m_config.safety.stale_sensor_s;
    snap->forces[label] = std::move(fv);
  }
  snap->task = m_task_state;
  snap->servo = m_servo;
  snap->servo.active = m_task != nullptr && m_servo.active;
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

  if (m_samples_open) {
    const ServoTelemetry& s = snap->servo;
    std::vector<double> row = {t_s,
                               static_cast<double>(m_tick),
                               s.measured.u_px,
                               s.measured.v_px,
                               s.predicted.u_px,
                               s.predicted.v_px,
                               s.target.u_px,
                               s.target.v_px,
                               s.error_px};
    for (std::size_t i = 0; i < 3; ++i) {
      row.push_back(s.active && i < s.command_v_um_s.size() ? s.command_v_um_s[i] : 0.0);
    }
    for (const auto& [label, f] : m_ws.forceSensors) {
      row.push_back(m_latest_force[label]);
    }
    row.push_back(duration);
    if (m_config.extra_sample) {
      auto extra = m_config.extra_sample(*snap);
      extra.resize(m_config.extra_sample_columns.size(), std::nan(""));
      row.insert(row.end(), extra.begin(), extra.end());
    }
    (void)m_run->appendSample(row);
  }
  std::lock_guard lock(m_snapshot_mutex);
  m_snapshot = std::move(snap);
}

void StageHistory::record(const std::string& stage, Timestamp t, std::vector<double> position_um) {
  auto& q = m_entries[stage];
  q.push_back({t, std::move(position_um)});
  while (q.size() > m_capacity) {
    q.pop_front();
  }
}

std::optional<std::vector<double>> StageHistory::latest(const std::string& stage) const {
  auto it = m_entries.find(stage);
  if (it == m_entries.end() || it->second.empty()) {
    return std::nullopt;
  }
  return it->second.back().p;
}

std::optional<std::vector<double>> StageHistory::positionAt(const std::string& stage,
                                                            Timestamp t) const {
  auto it = m_entries.find(stage);
  if (it == m_entries.end() || it->second.empty()) {
    return std::nullopt;
  }
  const auto& q = it->second;
  if (t <= q.front().t) {
    return q.front().p;
  }
  if (t >= q.back().t) {
    return q.back().p;
  }
  for (std::size_t i = 1; i < q.size(); ++i) {
    if (q[i].t >= t) {
      const double a = toSeconds(t - q[i - 1].t) / toSeconds(q[i].t - q[i - 1].t);
      std::vector<double> p = q[i - 1].p;
      for (std::size_t k = 0; k < p.size() && k < q[i].p.size(); ++k) {
        p[k] += a * (q[i].p[k] - p[k]);
      }
      return p;
    }
  }
  return q.back().p;
}

}  // namespace umanip
