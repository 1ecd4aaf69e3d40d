// SPDX-License-Identifier: GPL-3.0-or-later
// A task is a small state machine stepped once per engine tick: it reads perception and the
// stages, and returns stage commands, overlays and its status. The engine runs one at a time;
// the safety supervisor checks whatever it asks for. Engine thread only.
#pragma once

#include <deque>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/control/InteractionMatrix.h"
#include "core/engine/Perception.h"
#include "core/engine/Snapshot.h"

namespace umanip {

/// Encoder positions of every stage over the last ticks, to look up where a stage was when a
/// frame was exposed (latency compensation).
class StageHistory {
 public:
  explicit StageHistory(std::size_t capacity = 64) : m_capacity(capacity) {}
  void record(const std::string& stage, Timestamp t, std::vector<double> position_um);
  /// Linear interpolation at t, clamped to the oldest/newest record; nullopt without records.
  std::optional<std::vector<double>> positionAt(const std::string& stage, Timestamp t) const;
  std::optional<std::vector<double>> latest(const std::string& stage) const;

 private:
  struct Entry {
    Timestamp t;
    std::vector<double> p;
  };
  std::size_t m_capacity;
  std::map<std::string, std::deque<Entry>> m_entries;
};

/// Image-to-stage Jacobians (px per um) by (camera, stage), from calibration.
using JacobianKey = std::pair<std::string, std::string>;
using JacobianStore = std::map<JacobianKey, ImageJacobian>;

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

struct TaskStep {
  TaskPhase phase = TaskPhase::Running;
  double progress = 0.0;
  std::string message;
  std::vector<StageCommand> commands;
  std::vector<Overlay> overlays;
  std::optional<ServoTelemetry> servo;
  /// A new target for the focus drive (um). The drive refuses one outside its range; the engine
  /// then fails the task with the drive's message (never clamps).
  std::optional<double> focus_um;
  /// Calibration results: image-to-stage Jacobians the engine installs for later tasks (checked;
  /// a refused one fails the task with the reason).
  std::vector<std::pair<JacobianKey, ImageJacobian>> jacobians;
};

class Task {
 public:
  virtual ~Task() = default;
  virtual std::string name() const = 0;
  /// Called once at the tick the task starts; returns the targets it plans to reach (checked
  /// against soft limits) or an error that refuses the task.
  virtual Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) = 0;
  virtual TaskStep step(const TaskContext& ctx) = 0;
  /// The stages this task moves (stopped when it ends, is cancelled or refused).
  virtual std::vector<std::string> stages() const = 0;
  /// Result JSON once ended (settling time, errors); may be called at any phase.
  virtual nlohmann::json result() const { return nlohmann::json::object(); }
};

}  // namespace umanip
