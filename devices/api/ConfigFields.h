// SPDX-License-Identifier: GPL-3.0-or-later
// The fields a device driver's config object may hold, with their types and ranges, as a table the
// driver declares once. The same table serves two checks: the driver's own onConfigure, and the
// whole-file check that runs when a config is loaded (app/workstation/ConfigCheck.h), so a typo
// in a lab config is refused before any device is opened, naming its full key
// ("lab.stages.probe.timeout_ms="2000" is not an integer").
#pragma once

#include <limits>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "devices/api/Status.h"

namespace umanip {

struct FieldSpec {
  enum class Type : std::uint8_t {
    Number,     ///< a finite number in [min, max]
    Integer,    ///< an integer in [min, max]
    Text,       ///< a string, one of choices when choices is not empty
    Bool,       ///< true or false
    TextList,   ///< an array of strings, each one of choices when choices is not empty
    ObjectList  ///< a non-empty array of objects, each checked against `items`
  };
  std::string key;
  Type type = Type::Number;
  bool required = false;
  double min = -std::numeric_limits<double>::infinity();
  double max = std::numeric_limits<double>::infinity();
  std::vector<std::string> choices;
  std::vector<FieldSpec> items;  ///< ObjectList: the fields of each element
  bool nonzero = false;          ///< Number: 0 is refused (a gain, a scale factor)
};

/// Table rows that read well: field::number("timeout_ms", 10, 60000), field::text("aref", {...}).
namespace field {
inline FieldSpec number(std::string key, double min, double max, bool required = false,
                        bool nonzero = false) {
  FieldSpec f;
  f.key = std::move(key);
  f.type = FieldSpec::Type::Number;
  f.min = min;
  f.max = max;
  f.required = required;
  f.nonzero = nonzero;
  return f;
}
inline FieldSpec integer(std::string key, double min, double max, bool required = false) {
  FieldSpec f = number(std::move(key), min, max, required);
  f.type = FieldSpec::Type::Integer;
  return f;
}
inline FieldSpec text(std::string key, std::vector<std::string> choices = {},
                      bool required = false) {
  FieldSpec f;
  f.key = std::move(key);
  f.type = FieldSpec::Type::Text;
  f.choices = std::move(choices);
  f.required = required;
  return f;
}
inline FieldSpec flag(std::string key) {
  FieldSpec f;
  f.key = std::move(key);
  f.type = FieldSpec::Type::Bool;
  return f;
}
inline FieldSpec textList(std::string key, std::vector<std::string> choices = {}) {
  FieldSpec f = text(std::move(key), std::move(choices));
  f.type = FieldSpec::Type::TextList;
  return f;
}
inline FieldSpec objectList(std::string key, std::vector<FieldSpec> items, bool required = false) {
  FieldSpec f;
  f.key = std::move(key);
  f.type = FieldSpec::Type::ObjectList;
  f.items = std::move(items);
  f.required = required;
  return f;
}
}  // namespace field

/// Ok when object is a JSON object whose every key is in spec, each of its type and range, and
/// every required key is there. The error names the full key: path + "." + key (path "lab.force.
/// probe"; an empty path names the bare key), the value and what was expected; an unknown key is
/// refused with the known ones. InvalidArgument, or OutOfRange for a number outside its range.
Status checkFields(const nlohmann::json& object, const std::string& path,
                   const std::vector<FieldSpec>& spec);

}  // namespace umanip
