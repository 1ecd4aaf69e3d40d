// SPDX-License-Identifier: GPL-3.0-or-later
// Typed, range-checked experiment parameters from "--set key=value" arguments. Every key must be
// declared by the experiment; a value of the wrong type or outside its physical range is refused
// with a message naming the key and the value (the CLI exits 2 on it).
#pragma once

#include <cstdint>
#include <limits>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "devices/api/Status.h"

namespace umanip {

enum class ParamType { Number, Integer, Text, Bool };

struct ParamSpec {
  std::string name;
  ParamType type = ParamType::Number;
  nlohmann::json default_value;                           ///< used when the key is not set
  double min = -std::numeric_limits<double>::infinity();  ///< Number/Integer: inclusive range
  double max = std::numeric_limits<double>::infinity();
  std::vector<std::string> choices;  ///< Text: allowed values (empty: any)
  std::string unit;                  ///< "um", "px", "s" (for help text)
  std::string help;
};

/// Validated parameter values. Accessors throw std::out_of_range for undeclared names (a bug).
class Params {
 public:
  double number(const std::string& name) const;
  std::int64_t integer(const std::string& name) const;
  const std::string& text(const std::string& name) const;
  bool flag(const std::string& name) const;
  bool wasSet(const std::string& name) const { return m_set.count(name) != 0; }
  const nlohmann::json& toJson() const { return m_values; }

 private:
  friend Expected<Params> parseParams(const std::vector<ParamSpec>&,
                                      const std::vector<std::string>&);
  nlohmann::json m_values = nlohmann::json::object();
  std::map<std::string, bool> m_set;
};

/// Parses "key=value" strings against specs; defaults fill the rest.
Expected<Params> parseParams(const std::vector<ParamSpec>& specs,
                             const std::vector<std::string>& assignments);

/// One line per parameter: "  zoom  number in [0.75, 11.25], default 1: total zoom of ...".
std::string describeParams(const std::vector<ParamSpec>& specs);

}  // namespace umanip
