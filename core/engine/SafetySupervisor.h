// SPDX-License-Identifier: GPL-3.0-or-later
// The safety supervisor (devices-and-reliability.md section 5), independent of any task: it sees
// every stage command before the stages do and every sensor reading, and it trips. Policy:
//   soft travel limits per axis: a planned target outside is refused with a reason, never clamped;
//     a velocity command that would cross a limit within the next period trips SoftLimit
//   velocity limits per axis: a command above the limit trips VelocityLimit (the laws saturate
//     below it; exceeding it is a bug upstream)
//   force warn/stop per sensor: warn scales velocities down; stop halts the sensor's stage, then
//     retracts it along the approach (opposite the last motion) by retract_um
//   stale frames / stale sensor: no new frame (sample) for longer than the limit while a task runs
//   device fault: any device that leaves Active or reports a fault
//   emergency stop: the engine's atomic flag (Engine::emergencyStop)
// Every trip stops all motion and latches until reset(); the engine logs each as an event.
// Pure logic: it returns the actions, the engine executes them. Engine thread only.
#pragma once

#include <map>
#include <optional>
#include <string>
#include <vector>

#include "core/engine/Snapshot.h"
#include "core/engine/Task.h"
#include "devices/api/Stage.h"

namespace umanip {

struct AxisLimitsUm {
  double min_um = 0.0;
  double max_um = 0.0;
};

struct ForceLimits {
  double warn_uN = 0.0;
  double stop_uN = 0.0;
  std::string stage;         ///< the stage carrying the sensor: halted and retracted on stop
  double retract_um = 20.0;  ///< distance backed off along the approach after a stop
};

struct SafetyConfig {
  /// Per stage, per axis; a stage without an entry uses its hardware travel limits.
  std::map<std::string, std::vector<AxisLimitsUm>> soft_limits;
  /// Per stage, per axis; a stage without an entry uses its axes' max_velocity_um_s.
  std::map<std::string, std::vector<double>> velocity_limits_um_s;
  /// Per force sensor label.
  std::map<std::string, ForceLimits> force;
  double stale_frame_s = 0.2;    ///< watched cameras: no new frame for longer while a task runs
  double stale_sensor_s = 0.05;  ///< force sensors with limits: no new sample for longer
  std::vector<std::string> watched_cameras;  ///< empty: the engine's tick camera
  double warn_velocity_scale = 0.5;
};
/// Checks the numbers (min < max, positive limits, warn <= stop); the error names the field.
Status checkSafetyConfig(const SafetyConfig& c);

struct Trip {
  TripKind kind = TripKind::None;
  std::string reason;
  nlohmann::json details = nlohmann::json::object();
};

/// What the engine must do after the supervisor looked at a tick.
struct SafetyActions {
  bool stop_all = false;  ///< immediate stop of every stage
  std::vector<std::string> halt_stages;
  std::vector<std::pair<std::string, std::vector<double>>> retract_to_um;  ///< absolute targets
  std::vector<Trip> trips;                                                 ///< new this tick
  std::vector<EngineEvent> warnings;  ///< non-latching (force warn, refusals)
};

class SafetySupervisor {
 public:
  explicit SafetySupervisor(SafetyConfig config) : m_config(std::move(config)) {}

  /// Learns each stage's axes; fills soft and velocity limits the config does not give.
  void addStage(const std::string& label, const std::vector<AxisInfo>& axes);
  const std::map<std::string, std::vector<double>>& velocityLimits() const noexcept {
    return m_velocity;
  }
  const std::map<std::string, std::vector<AxisLimitsUm>>& softLimits() const noexcept {
    return m_soft;
  }

  /// Ok, or SafetyStop naming the stage, axis, value and limit. Not a latch: a refusal.
  Status checkTarget(const std::string& stage, const std::vector<double>& target_um) const;

  /// Vets commands against velocity and soft limits given the current positions; returns the
  /// commands allowed (none once latched) and adds trips to actions.
  std::vector<StageCommand> filter(const std::vector<StageCommand>& commands,
                                   const std::map<std::string, std::vector<double>>& positions_um,
                                   double period_s, SafetyActions& actions);

  /// Force samples since the last tick, per sensor; latest positions for the retract.
  void observeForces(const std::map<std::string, std::vector<ForceSample>>& samples,
                     const std::map<std::string, double>& sample_age_s,
                     const std::map<std::string, std::vector<double>>& positions_um,
                     bool motion_expected, double t_s, SafetyActions& actions);
  void observeFrames(const std::map<std::string, double>& frame_age_s, bool motion_expected,
                     SafetyActions& actions);
  void trip(TripKind kind, std::string reason, nlohmann::json details, SafetyActions& actions);

  bool latched() const noexcept { return m_latch.kind != TripKind::None; }
  const Trip& latch() const noexcept { return m_latch; }
  bool forceWarning() const noexcept { return m_force_warning; }
  double velocityScale() const noexcept {
    return m_force_warning ? m_config.warn_velocity_scale : 1.0;
  }
  std::uint64_t tripCount() const noexcept { return m_trips; }
  void reset();
  const SafetyConfig& config() const noexcept { return m_config; }
  void setWatchedCameras(std::vector<std::string> cams) {
    m_config.watched_cameras = std::move(cams);
  }

 private:
  SafetyConfig m_config;
  std::map<std::string, std::vector<AxisLimitsUm>> m_soft;
  std::map<std::string, std::vector<double>> m_velocity;
  std::map<std::string, std::vector<double>> m_last_motion_dir;  ///< per stage, unit vector
  Trip m_latch;
  bool m_force_warning = false;
  std::uint64_t m_trips = 0;
};

}  // namespace umanip
