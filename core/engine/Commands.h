// SPDX-License-Identifier: GPL-3.0-or-later
// Commands to the engine: pushed from any thread (Engine::pushCommand, which returns the command's
// id), applied in order at the start of the next tick. Tasks of every kind (servoing, autofocus,
// calibration, pushing, compression, a test's own) start through StartTaskCommand: the id its push
// returns is the task's id in snapshots and events.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "core/engine/Snapshot.h"
#include "core/engine/Task.h"

namespace umanip {

/// Run a task (it replaces a running one, which is stopped with StopReason::Replaced).
struct StartTaskCommand {
  std::shared_ptr<Task> task;
};
/// Stops the running task (Task::stop with StopReason::Cancelled); a task that is already
/// stopping ends at once.
struct CancelTaskCommand {};
/// Clears a latched safety trip (not the emergency stop: Engine::resetEmergencyStop).
struct ResetSafetyCommand {};
/// Point-to-point move (the operator's jog or go-to), checked against the soft limits (refused,
/// never clamped). Refused (event "move_refused") while a task runs: a task commands its stages
/// every tick, and an operator's move must not fight a servo.
struct MoveStageCommand {
  std::string stage;
  std::vector<double> target_um;
};
/// Reference move of a stage (GCS FRF: each axis to its reference switch), after which absolute
/// moves are allowed; the operator's, from the stage dock. Refused (event "reference_refused")
/// while the emergency stop or a safety trip is latched or a task runs: the move ignores the soft
/// limits, so nothing else may be moving. Event "stage_referencing" when it starts.
struct ReferenceStageCommand {
  std::string stage;
};
/// Calibration result: the image-to-stage Jacobian of camera and stage (px per um). `source` says
/// where it came from in the event ("store 2.00x", "operator").
struct SetJacobianCommand {
  std::string camera;
  std::string stage;
  ImageJacobian jacobian;
  std::string source;
};
/// Forgets the Jacobian of camera and stage (the next servo bootstraps one).
struct ClearJacobianCommand {
  std::string camera;
  std::string stage;
};

/// Drive the zoom to a total zoom (the drive refuses one outside its range: event
/// "zoom_refused" with the reason). Snapshot::optics shows the zoom now and its target; the
/// Session's calibration keeper installs the Jacobian of the new zoom when the drive arrives.
struct SetZoomCommand {
  double zoom = 1.0;
};

/// Zero a force sensor at its current load (ForceSensor::tare), on the engine thread between two
/// drains of its samples. Event "force_tared", or "tare_refused" with the reason (no such sensor,
/// not active, no sample yet).
struct TareCommand {
  std::string sensor;
};

/// A camera's settings, each only when given (the others are kept). The camera refuses a value
/// outside its range (CameraView's ranges): event "camera_refused" with the reason, else
/// "camera_set" with the settings read back. The tick camera's frame rate sets the engine's tick:
/// changing it retimes the engine, and is refused while a task runs (its laws were stepped at the
/// old period), when the config fixes the tick (EngineConfig::frame_period_s), and, for a camera
/// the stale-frame watchdog watches, when the frame period would exceed its limit.
struct SetCameraCommand {
  std::string camera;
  std::optional<double> exposure_us;
  std::optional<double> gain_db;
  std::optional<double> frame_rate_hz;
};

/// The backlight's intensity in [0, 1]: event "light_set", or "light_refused" with the reason.
struct SetLightCommand {
  double intensity = 0.0;
};

/// Reconnects a device that faulted (Device::reopen: released, configured again with its config,
/// activated; a camera streams again): the operator's, from the device panel. Refused (event
/// "reopen_refused" with the reason) while a task runs or when the device is active; event
/// "device_reopened" when it is back. A latched trip stays latched until ResetSafetyCommand.
struct ReopenDeviceCommand {
  std::string device;
};

using Command =
    std::variant<StartTaskCommand, CancelTaskCommand, ResetSafetyCommand, MoveStageCommand,
                 ReferenceStageCommand, SetJacobianCommand, ClearJacobianCommand, SetZoomCommand,
                 TareCommand, SetCameraCommand, SetLightCommand, ReopenDeviceCommand>;

/// The id of a pushed command; for a StartTaskCommand it is the task's id (TaskState::id).
using CommandId = TaskId;

}  // namespace umanip
