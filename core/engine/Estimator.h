// SPDX-License-Identifier: GPL-3.0-or-later
// A background job of the engine (DESIGN.md "Data flow": estimate): stepped every tick after
// perception and before the task, whatever task runs or none. It may install or forget image-to-
// stage Jacobians (the Session's calibration keeper after a zoom change, online recalibration),
// report events and publish telemetry; it never commands a stage. Engine thread only.
#pragma once

#include <map>
#include <string>
#include <utility>
#include <vector>

#include "core/engine/Task.h"

namespace umanip {

struct EstimatorStep {
  /// Installed in the engine for every later tick and task (checked; a refused one is an event).
  std::vector<std::pair<JacobianKey, ImageJacobian>> jacobians;
  std::vector<JacobianKey> forget;  ///< removed (the next servo bootstraps one)
  std::vector<TaskEvent> events;
  /// Live numbers, logged to samples.csv as "<estimator name>.<key>".
  std::map<std::string, double> telemetry;
};

class Estimator {
 public:
  virtual ~Estimator() = default;
  virtual std::string name() const = 0;
  /// ctx.task_id is the running task's id (0: none).
  virtual EstimatorStep update(const TaskContext& ctx) = 0;
};

}  // namespace umanip
