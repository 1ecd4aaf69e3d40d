// SPDX-License-Identifier: GPL-3.0-or-later
// The composition root's device half: the workstation config's "workstation.backend" picks the
// simulated workstation ("sim", the default) or real devices ("lab"):
//   "lab": {
//     "cameras": {"fine": {"driver": "aravis", "device_id": "...", "pixel_um": 4.65}, ...},
//     "stages":  {"probe": {"driver": "pigcs", "transport": "tcp", "host": "...", "axes": [...]}}
//   }
// Each device gets its own object as its config (devices/aravis/AravisCamera.h,
// devices/pigcs/PiStage.h say what they take). Every device is configured and activated and the
// cameras stream; on any failure everything built so far is shut down and the error names the
// role.
#pragma once

#include <memory>

#include <nlohmann/json.hpp>

#include "devices/api/Workstation.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

struct BuiltWorkstation {
  Workstation devices;
  std::shared_ptr<sim::SimWorld> world;  ///< the simulator, or null for real hardware
};

Expected<BuiltWorkstation> buildWorkstation(const nlohmann::json& config, std::uint64_t seed,
                                            std::shared_ptr<Clock> clock);

/// One line per device as JSON: role, kind, state, details (axes and limits, image size) or the
/// error. For `micromanip-cli check`.
nlohmann::json describeWorkstation(const Workstation& ws);

}  // namespace umanip
