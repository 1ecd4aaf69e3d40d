// SPDX-License-Identifier: GPL-3.0-or-later
// The workstation configuration: the built-in simulated workstation
// (resources/configs/workstation.sim.json, compiled in) or a JSON file given with --config.
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>

#include <nlohmann/json.hpp>

#include "devices/api/Status.h"

namespace umanip {

/// The built-in default: the simulated workstation.
const nlohmann::json& defaultWorkstationConfig();

/// Reads a JSON config file. Errors name the file (and line:column for a syntax error).
/// The file's objects are merged over the default (RFC 7386 merge patch), so a file may give
/// only what it changes.
Expected<nlohmann::json> loadWorkstationConfig(const std::filesystem::path& file);

/// The value of a --seed option: a non-negative integer. The error is "--seed <text>: expected a
/// non-negative integer" (every sub-command reports it the same way).
Expected<std::uint64_t> parseSeed(const std::string& text);

/// Parses JSON text; errors are "<origin>:<line>:<column>: <what>".
Expected<nlohmann::json> parseJsonText(const std::string& text, const std::string& origin);

}  // namespace umanip
