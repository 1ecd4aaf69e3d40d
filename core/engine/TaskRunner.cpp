// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/engine/TaskRunner.h"

#include <algorithm>
#include <cmath>

#include "devices/api/Checks.h"

namespace umanip {

namespace {

bool endedTask(const Snapshot& s, TaskId id) {
  return s.task.id == id && s.task.phase != TaskPhase::Running;
}

}  // namespace

Expected<TaskState> runTaskToEnd(Engine& engine, std::shared_ptr<Task> task,
                                 const RunToEndOptions& options) {
  if (!task) {
    return makeError(ErrorCode::InvalidArgument, "runTaskToEnd: no task");
  }
  const std::string name = task->name();
  const TaskId id = engine.pushCommand(StartTaskCommand{std::move(task)});
  const double t0 = engine.latestSnapshot() ? engine.latestSnapshot()->t_s : 0.0;
  for (;;) {
    if (Status s = engine.runTicks(1); !s) {
      return s;
    }
    SnapshotPtr snap = engine.latestSnapshot();
    if (options.on_tick) {
      if (Status s = options.on_tick(*snap); !s) {
        return s;
      }
    }
    if (snap->task.id == id && options.progress) {
      options.progress(snap->task.progress, snap->task.message);
    }
    if (endedTask(*snap, id)) {
      return snap->task;
    }
    if (snap->task.id != id && snap->task.id > id) {
      // Replaced by a task started after it (on_tick pushed one): report what became of ours.
      return makeError(ErrorCode::InvalidState, "runTaskToEnd: task '" + name +
                                                    "' was replaced by '" + snap->task.name + "'");
    }
    if (options.timeout_s > 0.0 && snap->t_s - t0 > options.timeout_s) {
      auto stopped = cancelTaskToEnd(engine, id);
      if (!stopped) {
        return stopped.error();
      }
      TaskState st = *stopped;
      st.message = "not done within " + formatNumber(options.timeout_s) + " s" +
                   (st.message.empty() ? "" : " (" + st.message + ")");
      return st;
    }
  }
}

Expected<TaskState> cancelTaskToEnd(Engine& engine, TaskId id, double max_s) {
  SnapshotPtr snap = engine.latestSnapshot();
  if (!snap || snap->task.id != id || snap->task.phase != TaskPhase::Running) {
    if (snap && snap->task.id == id) {
      return snap->task;
    }
    return makeError(ErrorCode::InvalidState,
                     "cancel: task " + std::to_string(id) + " is not the engine's task");
  }
  engine.pushCommand(CancelTaskCommand{});
  const auto ticks = static_cast<std::size_t>(std::ceil(max_s / engine.periodS())) + 1;
  auto ended = engine.runUntil([id](const Snapshot& s) { return endedTask(s, id); }, ticks);
  if (!ended) {
    return ended.error();
  }
  if (!*ended) {
    engine.pushCommand(CancelTaskCommand{});  // a second cancel ends a wind-down at once
    if (Status s = engine.runTicks(1); !s) {
      return s;
    }
  }
  return engine.latestSnapshot()->task;
}

Status safetyStatus(const Snapshot& s) {
  if (!s.safety.latched) {
    return {};
  }
  const std::string why =
      std::string(tripKindName(s.safety.latch_kind)) + ": " + s.safety.latch_reason;
  return makeError(s.safety.latch_kind == TripKind::DeviceFault ? ErrorCode::HardwareFault
                                                                : ErrorCode::SafetyStop,
                   "safety stop (" + why + ")");
}

}  // namespace umanip
