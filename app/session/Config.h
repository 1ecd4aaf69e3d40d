// SPDX-License-Identifier: GPL-3.0-or-later
// The workstation configuration: the built-in simulated workstation
// (resources/configs/workstation.sim.json, compiled in), a JSON file given with --config, or, with
// no --config, the installed defaults: /etc/micromanip/workstation.json (the package's conffile)
// and then the user's ~/.config/micromanip/workstation.json, each merged over what came before.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "devices/api/Status.h"

namespace umanip {

/// The built-in default: the simulated workstation.
const nlohmann::json& defaultWorkstationConfig();

/// Reads a JSON config file. Errors name the file (and line:column for a syntax error).
/// The file's objects are merged over the default (RFC 7386 merge patch), so a file may give
/// only what it changes.
Expected<nlohmann::json> loadWorkstationConfig(const std::filesystem::path& file);

/// Where the programs look for their config when no --config is given. An empty path is not
/// searched (tests search nothing, or folders of their own).
struct ConfigSearch {
  std::filesystem::path system_dir;  ///< the package's: /etc/micromanip
  std::filesystem::path user_dir;    ///< $XDG_CONFIG_HOME/micromanip, else ~/.config/micromanip
};
/// The installed programs' search: the system folder the build was configured for (sysconfdir,
/// /etc with the package's /usr prefix) and the user's XDG config folder.
ConfigSearch installedConfigSearch();
/// The file name looked for in each folder of a ConfigSearch.
inline constexpr const char* kConfigFileName = "workstation.json";

/// The config when no --config is given: the compiled-in default, then
/// <system_dir>/workstation.json, then <user_dir>/workstation.json merged over it (RFC 7386), each
/// when it exists. `sources` (optional) gets the files read, in order. Errors name the file.
Expected<nlohmann::json> loadDefaultWorkstationConfig(
    const ConfigSearch& where, std::vector<std::filesystem::path>* sources = nullptr);

/// The "session" section's keys, types and ranges (Session.cpp reads it so): Ok, or the error
/// naming session.<key> and its value. Part of the whole-file check on load.
Status checkSessionSection(const nlohmann::json& config);
/// Ok, or InvalidArgument naming the first wrong key of the config's "perception" section (the
/// pipelines' settings, read as the session reads them; SessionPerception.cpp).
Status checkPerceptionSection(const nlohmann::json& config);

/// The value of a --seed option: a non-negative integer. The error is "--seed <text>: expected a
/// non-negative integer" (every sub-command reports it the same way).
Expected<std::uint64_t> parseSeed(const std::string& text);

/// Parses JSON text; errors are "<origin>:<line>:<column>: <what>".
Expected<nlohmann::json> parseJsonText(const std::string& text, const std::string& origin);

}  // namespace umanip
