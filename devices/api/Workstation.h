// SPDX-License-Identifier: GPL-3.0-or-later
// The set of devices one workstation has, by role, as the composition root builds them from the
// workstation config (simulated or real). The engine is written against this and nothing else.
#pragma once

#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "devices/api/Camera.h"
#include "devices/api/Clock.h"
#include "devices/api/ForceSensor.h"
#include "devices/api/Stage.h"
#include "devices/api/ZoomFocus.h"

namespace umanip {

/// Roles used throughout: cameras "coarse", "fine", "side"; stages "probe", "gripper", "sample";
/// force sensors "probe", "gripper". A workstation may lack some of them.
struct Workstation {
  std::map<std::string, std::shared_ptr<Camera>> cameras;
  std::map<std::string, std::shared_ptr<Stage>> stages;
  std::map<std::string, std::shared_ptr<ForceSensor>> forceSensors;
  std::shared_ptr<ZoomFocus> zoomFocus;
  std::shared_ptr<Light> light;
  std::shared_ptr<Clock> clock;

  /// Lockstep simulation: run the physics up to time t (the driver advances the manual clock,
  /// then calls this). Empty for real hardware, whose devices run on their own.
  std::function<Status(Timestamp)> advanceTo;
  /// Lockstep simulation: when the camera's next frame will be in its mailbox (after now), so a
  /// lockstep loop can tick on the frame's arrival as a bench's loop that waits on its camera does.
  /// nullopt when the camera is unknown or does not stream. Empty for real hardware and for a
  /// workstation that cannot tell (the engine then ticks on a grid).
  std::function<std::optional<Timestamp>(const std::string& camera)> nextFrameArrival;

  /// Every device, in a stable order (cameras, stages, force sensors, zoom/focus, light).
  std::vector<Device*> allDevices() const;
  /// Activates every configured device; stops at the first failure and says which.
  Status activateAll();
  /// Stops every stage at once (emergency path; any thread).
  void stopAllStages();
  /// Deactivates and shuts down every device; returns the first error but shuts down all.
  Status shutdownAll();
};

}  // namespace umanip
