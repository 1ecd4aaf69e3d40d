// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/session/Config.h"

#include <charconv>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "app/DefaultConfig.h"

namespace umanip {

const nlohmann::json& defaultWorkstationConfig() {
  static const nlohmann::json config = nlohmann::json::parse(kDefaultWorkstationConfigJson);
  return config;
}

Expected<nlohmann::json> parseJsonText(const std::string& text, const std::string& origin) {
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::parse_error& e) {
    // e.byte is 1-based offset of the failure; count lines up to it.
    std::size_t line = 1;
    std::size_t col = 1;
    std::size_t end = std::min<std::size_t>(e.byte > 0 ? e.byte - 1 : 0, text.size());
    for (std::size_t i = 0; i < end; ++i) {
      if (text[i] == '\n') {
        ++line;
        col = 1;
      } else {
        ++col;
      }
    }
    std::string what = e.what();
    // nlohmann's message starts "[json.exception.parse_error.101] parse error at line..".
    auto pos = what.find("] ");
    if (pos != std::string::npos) {
      what = what.substr(pos + 2);
    }
    return makeError(ErrorCode::InvalidArgument,
                     origin + ":" + std::to_string(line) + ":" + std::to_string(col) + ": " + what);
  }
}

Expected<std::uint64_t> parseSeed(const std::string& text) {
  std::uint64_t seed = 0;
  auto res = std::from_chars(text.data(), text.data() + text.size(), seed);
  if (text.empty() || res.ec != std::errc() || res.ptr != text.data() + text.size()) {
    return makeError(ErrorCode::InvalidArgument,
                     "--seed " + text + ": expected a non-negative integer");
  }
  return seed;
}

namespace {

/// A config file's object, parsed (not merged).
Expected<nlohmann::json> readConfigObject(const std::filesystem::path& file) {
  std::ifstream in(file);
  if (!in) {
    return makeError(ErrorCode::InvalidArgument,
                     "config file '" + file.string() + "' cannot be read (missing or unreadable)");
  }
  std::ostringstream ss;
  ss << in.rdbuf();
  auto parsed = parseJsonText(ss.str(), file.string());
  if (!parsed) {
    return parsed.error();
  }
  if (!parsed->is_object()) {
    return makeError(ErrorCode::InvalidArgument,
                     file.string() + ": the top level must be a JSON object");
  }
  return parsed;
}

}  // namespace

Expected<nlohmann::json> loadWorkstationConfig(const std::filesystem::path& file) {
  auto parsed = readConfigObject(file);
  if (!parsed) {
    return parsed.error();
  }
  nlohmann::json merged = defaultWorkstationConfig();
  merged.merge_patch(*parsed);
  return merged;
}

ConfigSearch installedConfigSearch() {
  ConfigSearch s;
  s.system_dir = std::filesystem::path(UMANIP_SYSCONFDIR) / "micromanip";
  if (const char* x = std::getenv("XDG_CONFIG_HOME");
      x && *x && std::filesystem::path(x).is_absolute()) {
    s.user_dir = std::filesystem::path(x) / "micromanip";
  } else if (const char* h = std::getenv("HOME");
             h && *h && std::filesystem::path(h).is_absolute()) {
    s.user_dir = std::filesystem::path(h) / ".config" / "micromanip";
  }
  return s;
}

Expected<nlohmann::json> loadDefaultWorkstationConfig(const ConfigSearch& where,
                                                      std::vector<std::filesystem::path>* sources) {
  nlohmann::json merged = defaultWorkstationConfig();
  for (const std::filesystem::path& dir : {where.system_dir, where.user_dir}) {
    if (dir.empty()) {
      continue;
    }
    const std::filesystem::path file = dir / kConfigFileName;
    std::error_code ec;
    if (!std::filesystem::exists(file, ec)) {
      continue;
    }
    auto parsed = readConfigObject(file);
    if (!parsed) {
      return parsed.error();
    }
    merged.merge_patch(*parsed);
    if (sources) {
      sources->push_back(file);
    }
  }
  return merged;
}

}  // namespace umanip
