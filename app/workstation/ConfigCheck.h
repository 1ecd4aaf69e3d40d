// SPDX-License-Identifier: GPL-3.0-or-later
// The one check of a whole workstation config, run when it is loaded, for every command of
// micromanip-cli and for the window, before an experiment overrides any value or a device is
// opened: the top-level sections, "workstation" (name, backend), "sim" (every key, type and range,
// as the simulator reads them), "lab" (each device's driver and the types and ranges of its fields,
// from the driver's own table), "session" and "perception". A wrong type or an out-of-range value
// is refused naming its full key ("sim.scene.sphere_count=-1 is outside [0, 500]"); the CLI exits 2
// on it. It lives with the device factory because only the factory knows every backend's keys.
#pragma once

#include <filesystem>
#include <optional>
#include <vector>

#include <nlohmann/json.hpp>

#include "app/session/Config.h"
#include "devices/api/Status.h"

namespace umanip {

/// Ok, or InvalidArgument / OutOfRange naming the first wrong key of config.
Status checkWorkstationConfig(const nlohmann::json& config);

/// The config a program runs with, checked: `file` merged over the compiled-in default when given
/// (--config), else the default search (Config.h: loadDefaultWorkstationConfig). `sources` gets the
/// files read. An error names the file, or the key and value that failed the check.
Expected<nlohmann::json> loadCheckedConfig(const std::optional<std::filesystem::path>& file,
                                           const ConfigSearch& search,
                                           std::vector<std::filesystem::path>* sources = nullptr);

}  // namespace umanip
