// SPDX-License-Identifier: GPL-3.0-or-later
// What the engine publishes once per tick: one immutable Snapshot, shared by pointer
// (std::shared_ptr<const Snapshot>) with the UI and the headless runner. Plain data only: frames by
// shared pointer, overlays as shapes in image pixels per camera, no callbacks, no device access.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/perception/Perception.h"
#include "devices/api/Camera.h"
#include "devices/api/Device.h"
#include "devices/api/ForceSensor.h"

namespace umanip {

struct CameraView {
  std::string camera;
  FramePtr frame;                 ///< newest frame received (may be from an earlier tick)
  bool new_this_tick = false;     ///< a fresh frame arrived at this tick
  double last_frame_age_s = 0.0;  ///< now minus the time the newest frame was received
  /// now minus the newest frame's timestamp (its mid-exposure): how old the picture is that the
  /// tick acted on (lockstep on frame arrival: one frame period plus the tick phase). 0: no frame.
  double frame_age_s = 0.0;
  std::uint64_t frames_received = 0;  ///< frames the engine took
  std::uint64_t frames_dropped = 0;   ///< frames exposed since the engine's first one that it
                                      ///< never processed (gaps in Frame::sequence)
  /// The camera's settings as it reports them this tick, and what it accepts (Camera's ranges).
  double exposure_us = 0.0;
  double gain_db = 0.0;
  double frame_rate_hz = 0.0;
  SettingRange exposure_range_us;
  SettingRange gain_range_db;
  SettingRange frame_rate_range_hz;
};

struct StageView {
  std::string stage;
  std::vector<double> position_um;     ///< encoders, read this tick
  std::vector<double> command_v_um_s;  ///< velocity command sent this tick (zeros when none)
};

struct ForceView {
  std::string sensor;
  std::vector<ForceSample> samples;  ///< samples that arrived since the previous tick
  double latest_uN = 0.0;
  bool stale = false;
  /// The safety supervisor's configured limits for this sensor (0: none).
  double warn_uN = 0.0;
  double stop_uN = 0.0;
};

enum class TaskPhase : std::uint8_t { Idle, Running, Succeeded, Failed, Cancelled };
std::string_view taskPhaseName(TaskPhase p) noexcept;

/// Identifies one task of an engine: the number StartTaskCommand's push returned (0: none).
using TaskId = std::uint64_t;

struct TaskState {
  TaskId id = 0;     ///< the task's id; 0 when none has run
  std::string name;  ///< "servo", "trajectory", "push"; empty when none has run
  TaskPhase phase = TaskPhase::Idle;
  bool stopping = false;                             ///< cancelled, winding down (Task::stop)
  double progress = 0.0;                             ///< [0, 1]
  std::string message;                               ///< why it failed, what it is doing
  nlohmann::json result = nlohmann::json::object();  ///< set when it ended
  /// The running task's live numbers (TaskStep::telemetry) of this tick; kept after it ended.
  std::map<std::string, double> telemetry;
};

struct DeviceHealth {
  std::string label;
  std::string kind;
  LifecycleState state = LifecycleState::Unconfigured;
  std::uint64_t errors = 0;  ///< failed calls through the engine's wrapper
  std::uint64_t faults = 0;  ///< faults the device reported
  std::string last_error;
};

struct TickTiming {
  double nominal_period_s = 0.0;
  double last_period_s = 0.0;         ///< clock time between this tick and the previous one
  double jitter_rms_s = 0.0;          ///< RMS of (period - nominal) over the run
  double jitter_max_s = 0.0;          ///< max |period - nominal|
  double last_tick_duration_s = 0.0;  ///< wall time the tick's work took
  double max_tick_duration_s = 0.0;
  std::uint64_t overruns = 0;  ///< ticks whose work took longer than the nominal period
  std::uint64_t ticks = 0;
};

enum class TripKind : std::uint8_t {
  None,
  SoftLimit,
  VelocityLimit,
  ForceStop,
  StaleFrame,
  StaleSensor,
  EmergencyStop,
  DeviceFault,
};
std::string_view tripKindName(TripKind k) noexcept;

struct SafetyState {
  bool emergency_stop = false;  ///< latched until Engine::resetEmergencyStop()
  bool latched = false;         ///< motion is disabled until a ResetSafety command
  TripKind latch_kind = TripKind::None;
  std::string latch_reason;
  bool force_warning = false;  ///< a force is above its warn threshold (velocity is reduced)
  std::uint64_t trips = 0;
};

struct EngineEvent {
  double t_s = 0.0;
  std::string type;  ///< "trip", "soft_limit_refused", "task_started", "task_ended", ...
  std::string message;
  nlohmann::json details = nlohmann::json::object();
};

/// The top microscope's zoom and focus drives as read this tick (absent without a drive).
struct OpticsView {
  double zoom = 0.0;
  double target_zoom = 0.0;
  bool zoom_moving = false;
  double focus_um = 0.0;
  bool focus_moving = false;
  double focus_min_um = 0.0, focus_max_um = 0.0;
};

/// The backlight as read this tick (absent without one).
struct LightView {
  double intensity = 0.0;  ///< 0 (off) to 1 (full)
};

struct Snapshot {
  std::uint64_t tick = 0;
  double t_s = 0.0;
  std::map<std::string, CameraView> cameras;
  std::vector<Overlay> overlays;
  std::map<std::string, FeatureState> features;
  std::map<std::string, StageView> stages;
  std::map<std::string, ForceView> forces;
  TaskState task;
  /// The image-to-stage Jacobians the engine holds (camera, stage) -> px per um.
  JacobianStore jacobians;
  /// The estimators' telemetry ("<estimator>.<key>" -> value).
  std::map<std::string, double> estimators;
  std::vector<DeviceHealth> devices;
  TickTiming timing;
  SafetyState safety;
  std::optional<OpticsView> optics;
  std::optional<LightView> light;
  std::vector<EngineEvent> recent_events;  ///< the last few events, newest last
};
using SnapshotPtr = std::shared_ptr<const Snapshot>;

}  // namespace umanip
