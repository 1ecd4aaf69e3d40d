// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/session/Params.h"

#include <charconv>
#include <cmath>
#include <sstream>

#include "devices/api/Checks.h"

namespace umanip {

namespace {

const char* typeName(ParamType t) {
  switch (t) {
    case ParamType::Number:
      return "number";
    case ParamType::Integer:
      return "integer";
    case ParamType::Text:
      return "text";
    case ParamType::Bool:
      return "bool";
  }
  return "?";
}

Status badValue(const std::string& key, const std::string& value, const std::string& why) {
  return makeError(ErrorCode::InvalidArgument, "--set " + key + "=" + value + ": " + why);
}

Expected<nlohmann::json> convert(const ParamSpec& spec, const std::string& value) {
  const std::string& key = spec.name;
  switch (spec.type) {
    case ParamType::Number:
    case ParamType::Integer: {
      double v = 0.0;
      const char* first = value.data();
      const char* last = value.data() + value.size();
      auto res = std::from_chars(first, last, v);
      if (value.empty() || res.ec != std::errc() || res.ptr != last || !std::isfinite(v)) {
        return badValue(key, value, std::string("expected a ") + typeName(spec.type));
      }
      if (spec.type == ParamType::Integer && v != std::floor(v)) {
        return badValue(key, value, "expected an integer");
      }
      if (v < spec.min || v > spec.max) {
        return makeError(ErrorCode::OutOfRange, "--set " + key + "=" + value + ": out of range [" +
                                                    formatNumber(spec.min) + ", " +
                                                    formatNumber(spec.max) + "]" +
                                                    (spec.unit.empty() ? "" : " " + spec.unit));
      }
      if (spec.type == ParamType::Integer) {
        return nlohmann::json(static_cast<std::int64_t>(v));
      }
      return nlohmann::json(v);
    }
    case ParamType::Bool:
      if (value == "true" || value == "1" || value == "on" || value == "yes") {
        return nlohmann::json(true);
      }
      if (value == "false" || value == "0" || value == "off" || value == "no") {
        return nlohmann::json(false);
      }
      return badValue(key, value, "expected true or false");
    case ParamType::Text:
      if (!spec.choices.empty()) {
        for (const auto& c : spec.choices) {
          if (c == value) {
            return nlohmann::json(value);
          }
        }
        std::string list;
        for (const auto& c : spec.choices) {
          list += (list.empty() ? "" : "|") + c;
        }
        return badValue(key, value, "expected one of " + list);
      }
      return nlohmann::json(value);
  }
  return makeError(ErrorCode::Internal, "unknown parameter type");
}

}  // namespace

Expected<Params> parseParams(const std::vector<ParamSpec>& specs,
                             const std::vector<std::string>& assignments) {
  Params p;
  for (const auto& s : specs) {
    p.m_values[s.name] = s.default_value;
  }
  for (const auto& a : assignments) {
    auto eq = a.find('=');
    if (eq == std::string::npos || eq == 0) {
      return makeError(ErrorCode::InvalidArgument, "--set " + a + ": expected key=value");
    }
    std::string key = a.substr(0, eq);
    std::string value = a.substr(eq + 1);
    const ParamSpec* spec = nullptr;
    for (const auto& s : specs) {
      if (s.name == key) {
        spec = &s;
      }
    }
    if (!spec) {
      std::string known;
      for (const auto& s : specs) {
        known += (known.empty() ? "" : ", ") + s.name;
      }
      return makeError(ErrorCode::InvalidArgument,
                       "--set " + a + ": unknown key '" + key +
                           "' (known: " + (known.empty() ? "none" : known) + ")");
    }
    auto v = convert(*spec, value);
    if (!v) {
      return v.error();
    }
    p.m_values[key] = *v;
    p.m_set[key] = true;
  }
  return p;
}

double Params::number(const std::string& name) const {
  return m_values.at(name).get<double>();
}
std::int64_t Params::integer(const std::string& name) const {
  return m_values.at(name).get<std::int64_t>();
}
const std::string& Params::text(const std::string& name) const {
  return m_values.at(name).get_ref<const std::string&>();
}
bool Params::flag(const std::string& name) const {
  return m_values.at(name).get<bool>();
}

std::string describeParams(const std::vector<ParamSpec>& specs) {
  std::ostringstream os;
  for (const auto& s : specs) {
    os << "  " << s.name << "  " << typeName(s.type);
    if ((s.type == ParamType::Number || s.type == ParamType::Integer) &&
        (std::isfinite(s.min) || std::isfinite(s.max))) {
      os << " in [" << formatNumber(s.min) << ", " << formatNumber(s.max) << "]";
    }
    if (!s.choices.empty()) {
      os << " one of ";
      for (std::size_t i = 0; i < s.choices.size(); ++i) {
        os << (i ? "|" : "") << s.choices[i];
      }
    }
    if (!s.unit.empty()) {
      os << " " << s.unit;
    }
    os << ", default " << s.default_value.dump();
    if (!s.help.empty()) {
      os << ": " << s.help;
    }
    os << '\n';
  }
  return os.str();
}

}  // namespace umanip
