// SPDX-License-Identifier: GPL-3.0-or-later
// Runs one task to its end on a lockstep engine (experiments, tests, the headless runner): starts
// it with a StartTaskCommand, ticks until the snapshot shows that task (by its id) ended, or the
// time limit passed (then the task is cancelled). A safety latch ends it too. Calling thread only
// (the engine's controlling thread; the engine must not run its real-time thread).
#pragma once

#include <functional>
#include <memory>
#include <string>

#include "core/engine/Engine.h"

namespace umanip {

struct RunToEndOptions {
  /// Simulated seconds before the task is cancelled (and reported as such); 0: none.
  double timeout_s = 0.0;
  /// After every tick, with that tick's snapshot: an error stops the run with that error.
  std::function<Status(const Snapshot&)> on_tick;
  /// Progress in [0, 1] with the task's message, after every tick.
  std::function<void(double, const std::string&)> progress;
};

/// The task's final state (phase, message, result; Failed with the trip's reason after a safety
/// stop), or the engine's error (the clock or the simulator refused to advance) or on_tick's.
Expected<TaskState> runTaskToEnd(Engine& engine, std::shared_ptr<Task> task,
                                 const RunToEndOptions& options = {});

/// Cancels the running task (Task::stop with Cancelled) and ticks until it ended (a wind-down
/// included), at most max_s of simulated time. Its final state, or the engine's error.
Expected<TaskState> cancelTaskToEnd(Engine& engine, TaskId id, double max_s = 60.0);

/// An error for a latched safety trip: HardwareFault for a device fault (exit 3), SafetyStop
/// otherwise (exit 4); Ok when nothing tripped.
Status safetyStatus(const Snapshot& s);

}  // namespace umanip
