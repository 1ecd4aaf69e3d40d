// SPDX-License-Identifier: GPL-3.0-or-later
// The composition root's device half: the workstation config's "workstation.backend" picks the
// simulated workstation ("sim", the default) or real devices ("lab"):
//   "lab": {
//     "cameras": {"fine": {"driver": "aravis", "device_id": "...", "pixel_um": 4.65}, ...},
//     "stages":  {"probe": {"driver": "pigcs", "transport": "tcp", "host": "...", "axes": [...]}},
//     "force":   {"probe": {"driver": "comedi", "device": "/dev/comedi0", "channel": 0,
//                           "uN_per_volt": 400}}
//   }
// Each device gets its own object as its config (devices/aravis/AravisCamera.h,
// devices/pigcs/PiStage.h, devices/comedi/ComediForceSensor.h say what they take). Every device is
// configured and activated and the cameras stream; on any failure everything built so far is shut
// down and the error names the role.
#pragma once

#include <memory>

#include <nlohmann/json.hpp>

#include "devices/api/Workstation.h"

namespace umanip {

namespace sim {
class SimWorld;
}

struct BuiltWorkstation {
  Workstation devices;
  /// The simulator, or null for real hardware: for an experiment's scene and score only; a
  /// Session is handed `devices` alone.
  std::shared_ptr<sim::SimWorld> world;
};

/// The clock a workstation runs on: a ManualClock for the simulator (lockstep, or paced by the
/// engine's real-time thread), a SteadyClock for real devices.
std::shared_ptr<Clock> clockFor(const nlohmann::json& config);

Expected<BuiltWorkstation> buildWorkstation(const nlohmann::json& config, std::uint64_t seed,
                                            std::shared_ptr<Clock> clock);

/// One line per device as JSON: role, kind, state, details (axes and limits, image size) or the
/// error. For `micromanip-cli check`.
nlohmann::json describeWorkstation(const Workstation& ws);

}  // namespace umanip
