// SPDX-License-Identifier: GPL-3.0-or-later
// The task API (DESIGN.md "Data flow and threads"): a task is a small state machine stepped once
// per engine tick. It reads perception, the stages, the frames and the forces from its
// TaskContext, and returns stage commands, overlays, telemetry and its status in a TaskStep. The
// engine runs one at a time; the safety supervisor checks whatever it asks for. A task is started
// by the one StartTaskCommand (core/engine/Commands.h), which returns its id; snapshots and events
// carry that id. Writing a new task touches no file of the engine, the snapshot or the UI bridge.
// Engine thread only.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/control/InteractionMatrix.h"
#include "core/engine/Snapshot.h"
#include "core/perception/Perception.h"

namespace umanip {

struct TaskContext {
  Timestamp now{0};
  double period_s = 1.0 / 30.0;
  const PerceptionOutput& perception;
  const StageHistory& stages;
  const std::map<std::string, std::vector<double>>& velocity_limits_um_s;  ///< per stage axis
  const JacobianStore& jacobians;
  double velocity_scale = 1.0;  ///< < 1 while a force warning is active
  /// The newest frame of each camera (it may be older than this tick: check its sequence).
  const std::map<std::string, FramePtr>& frames;
  /// The zoom and focus drives now; nullopt without a drive or when it could not be read.
  std::optional<OpticsView> optics;
  /// The supervisor's soft-limit check of a stage target (the reason when it is outside): a task
  /// that plans its targets as it goes checks each before commanding it.
  std::function<Status(const std::string& stage, const std::vector<double>& target_um)>
      check_target;
  /// The newest force samples per sensor label, oldest first: those drained this tick (in
  /// Task::start, which runs before the drain, the previous tick's). A sensor with none this tick
  /// has an empty entry or none; a task judges staleness from the samples' timestamps.
  const std::map<std::string, std::vector<ForceSample>>& forces;
  /// The supervisor's force stop threshold per sensor label (uN): a task that presses until a
  /// force must stop below it (the supervisor would trip first).
  const std::map<std::string, double>& force_stop_uN;
  /// The id of the task being stepped (0 outside a task).
  TaskId task_id = 0;
};

struct StageCommand {
  enum class Kind : std::uint8_t { Velocity, MoveAbsolute, Halt };
  std::string stage;
  Kind kind = Kind::Velocity;
  std::vector<double> values;  ///< um/s (Velocity) or um (MoveAbsolute), one per stage axis
};

/// A stage position a task intends to reach; the supervisor refuses the task if it is outside the
/// soft limits.
struct PlannedTarget {
  std::string stage;
  std::vector<double> position_um;
};

/// Something a task wants in the run's events (a push done, a point dropped); the engine adds the
/// time and the task's id.
struct TaskEvent {
  std::string type;
  std::string message;
  nlohmann::json details = nlohmann::json::object();
};

struct TaskStep {
  TaskPhase phase = TaskPhase::Running;
  double progress = 0.0;
  std::string message;
  std::vector<StageCommand> commands;
  std::vector<Overlay> overlays;
  /// Live numbers (name -> value, units in the name: "error_px", "force_uN"): shown in the
  /// snapshot (TaskState::telemetry) and logged to samples.csv every tick.
  std::map<std::string, double> telemetry;
  std::vector<TaskEvent> events;
  /// A new target for the focus drive (um). The drive refuses one outside its range; the engine
  /// then fails the task with the drive's message (never clamps).
  std::optional<double> focus_um;
  /// Calibration results: image-to-stage Jacobians the engine installs for later tasks (checked;
  /// a refused one fails the task with the reason).
  std::vector<std::pair<JacobianKey, ImageJacobian>> jacobians;
};

/// Why the engine stops a task before the task ended by itself.
enum class StopReason : std::uint8_t {
  Cancelled,      ///< the operator (or a caller) cancelled it: the stages may still move
  Replaced,       ///< another task was started: the stages may still move
  EmergencyStop,  ///< motion is disabled
  SafetyTrip,     ///< the supervisor latched: motion is disabled
  Shutdown,       ///< the engine stops: motion is disabled
};
std::string_view stopReasonName(StopReason r) noexcept;

class Task {
 public:
  virtual ~Task() = default;
  virtual std::string name() const = 0;
  /// Called once at the tick the task starts; returns the targets it plans to reach (checked
  /// against soft limits) or an error that refuses the task.
  virtual Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) = 0;
  virtual TaskStep step(const TaskContext& ctx) = 0;
  /// Called when the engine stops the task before it ended (cancel, emergency stop, safety trip,
  /// replacement, shutdown). For Cancelled, a task that must first bring its stage somewhere safe
  /// (out of a membrane, back to its start) returns true: it keeps being stepped (the snapshot
  /// says it is stopping) until its step ends it, and the engine reports it Cancelled; a second
  /// cancel ends it at once. For every other reason, or when it returns false, the engine ends
  /// it now and stops its stages; stop() lets it keep its record. Default: end now.
  virtual bool stop(const TaskContext& ctx, StopReason why) {
    (void)ctx;
    (void)why;
    return false;
  }
  /// The stages this task moves (stopped when it ends, is cancelled or refused).
  virtual std::vector<std::string> stages() const = 0;
  /// Result JSON once ended (settling time, errors); may be called at any phase.
  virtual nlohmann::json result() const { return nlohmann::json::object(); }
};

}  // namespace umanip
