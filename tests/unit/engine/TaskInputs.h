// SPDX-License-Identifier: GPL-3.0-or-later
// What a TaskContext refers to, owned by a unit test that steps a task (or a piece of one) by hand,
// and the context of one tick over it.
#pragma once

#include <map>
#include <optional>
#include <string>
#include <vector>

#include "core/engine/Task.h"

namespace umanip {

struct TaskInputs {
  PerceptionOutput perception;
  StageHistory stages;
  std::map<std::string, std::vector<double>> limits;
  JacobianStore jacobians;
  std::map<std::string, FramePtr> frames;
  std::map<std::string, std::vector<ForceSample>> forces;
  std::map<std::string, double> stops;

  /// The context of a tick at t_s (30 Hz ticks, real-time factor 1, no check of targets).
  TaskContext context(double t_s) {
    return TaskContext{fromSeconds(t_s), 1.0 / 30.0,   perception, stages, limits, jacobians, 1.0,
                       frames,           std::nullopt, {},         forces, stops,  0};
  }
};

}  // namespace umanip
