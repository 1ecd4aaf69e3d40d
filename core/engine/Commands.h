// SPDX-License-Identifier: GPL-3.0-or-later
// Commands to the engine: pushed from any thread (Engine::pushCommand), applied in order at the
// start of the next tick.
#pragma once

#include <memory>
#include <string>
#include <variant>
#include <vector>

#include "core/control/ServoLaw.h"
#include "core/control/Trajectory.h"
#include "core/engine/Snapshot.h"
#include "core/engine/Task.h"

namespace umanip {

/// Servo a tracked feature to an image point (thesis 5.1.1 micropositioning).
struct ServoToPointCommand {
  PointPx target;  ///< in the camera's image px
  std::string camera = "fine";
  std::string feature = "probe_tip";
  std::string stage = "probe";
  ServoLawKind law = ServoLawKind::Predictive;
  double tolerance_px = 1.0;  ///< settled when within this ...
  double hold_s = 0.1;        ///< ... for this long
  double timeout_s = 10.0;    ///< fails if not settled by then
  /// false: keep regulating until timeout_s, then succeed (to measure steady-state precision).
  bool finish_when_settled = true;
};

/// Follow a trajectory (circle, square, sine; step = a moving target that jumps) from wherever
/// the feature is when the task starts.
struct TrajectoryCommand {
  TrajectorySpec path;  ///< origin_px is replaced by the feature's position at start
  std::string camera = "fine";
  std::string feature = "probe_tip";
  std::string stage = "probe";
  ServoLawKind law = ServoLawKind::Predictive;
  double duration_s = 4.0;
};

/// Run any task (experiments, other modules).
struct StartTaskCommand {
  std::shared_ptr<Task> task;
};
struct CancelTaskCommand {};
/// Clears a latched safety trip (not the emergency stop: Engine::resetEmergencyStop).
struct ResetSafetyCommand {};
/// Point-to-point move, checked against the soft limits (refused, never clamped).
struct MoveStageCommand {
  std::string stage;
  std::vector<double> target_um;
};
/// Calibration result: the image-to-stage Jacobian of camera and stage (px per um).
struct SetJacobianCommand {
  std::string camera;
  std::string stage;
  ImageJacobian jacobian;
};

/// Drive the zoom to a total zoom (the drive refuses one outside its range: event
/// "zoom_refused" with the reason). A Jacobian calibrated at another zoom is then wrong: the engine
/// keeps it (servoing is refused by nothing) and the operator recalibrates; Snapshot::optics shows
/// the zoom now and its target.
struct SetZoomCommand {
  double zoom = 1.0;
};

using Command =
    std::variant<ServoToPointCommand, TrajectoryCommand, StartTaskCommand, CancelTaskCommand,
                 ResetSafetyCommand, MoveStageCommand, SetJacobianCommand, SetZoomCommand>;

}  // namespace umanip
