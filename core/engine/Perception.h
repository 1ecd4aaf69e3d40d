// SPDX-License-Identifier: GPL-3.0-or-later
// The perception hook of the engine tick: detection and tracking turn the newest frames into named
// features (and overlays). The engine does not know how; the composition root plugs in the vision
// pipeline (core/vision's detectors and Kalman tracker), tests plug in something small.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "core/engine/Snapshot.h"
#include "devices/api/Camera.h"

namespace umanip {

struct PerceptionInput {
  Timestamp now{0};
  /// Per camera: the frame that arrived at this tick, or nullptr when none did.
  std::map<std::string, FramePtr> new_frames;
  /// Per camera: the newest frame seen so far (may be older than this tick).
  std::map<std::string, FramePtr> latest_frames;
};

struct PerceptionOutput {
  std::map<std::string, FeatureState> features;  ///< by name: "probe_tip", "gripper_centre"
  std::vector<Overlay> overlays;                 ///< ROIs, detections
};

/// Called on the engine thread only, once per tick.
class Perception {
 public:
  virtual ~Perception() = default;
  virtual void perceive(const PerceptionInput& in, PerceptionOutput& out) = 0;
};

}  // namespace umanip
