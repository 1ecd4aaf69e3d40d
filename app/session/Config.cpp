// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/session/Config.h"

#include <charconv>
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

Expected<nlohmann::json> loadWorkstationConfig(const std::filesystem::path& file) {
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
  nlohmann::json merged = defaultWorkstationConfig();
  merged.merge_patch(*parsed);
  return merged;
}

}  // namespace umanip
