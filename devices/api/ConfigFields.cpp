// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/api/ConfigFields.h"

#include <algorithm>
#include <cmath>

#include "devices/api/Checks.h"

namespace umanip {

namespace {

std::string joined(const std::vector<std::string>& names) {
  std::string s;
  for (const auto& n : names) {
    s += (s.empty() ? "" : ", ") + n;
  }
  return s;
}

/// "key=value: expected ..."; a text value is written bare (key=tcp), anything else as JSON.
Status bad(const std::string& key, const nlohmann::json& v, const std::string& want,
           ErrorCode code = ErrorCode::InvalidArgument) {
  const std::string value = v.is_string() ? v.get<std::string>() : v.dump();
  return makeError(code, key + "=" + value + ": expected " + want);
}

std::string rangeText(const FieldSpec& f) {
  const bool lo = std::isfinite(f.min), hi = std::isfinite(f.max);
  if (lo && hi) {
    return " in [" + formatNumber(f.min) + ", " + formatNumber(f.max) + "]";
  }
  if (lo) {
    return " >= " + formatNumber(f.min);
  }
  if (hi) {
    return " <= " + formatNumber(f.max);
  }
  return "";
}

Status checkOne(const FieldSpec& f, const nlohmann::json& v, const std::string& key) {
  using T = FieldSpec::Type;
  switch (f.type) {
    case T::Number: {
      const std::string want =
          std::string(f.nonzero ? "a non-zero number" : "a number") + rangeText(f);
      if (!v.is_number() || !std::isfinite(v.get<double>())) {
        return bad(key, v, want);
      }
      const double x = v.get<double>();
      if (x < f.min || x > f.max || (f.nonzero && x == 0.0)) {
        return bad(key, v, want, ErrorCode::OutOfRange);
      }
      return {};
    }
    case T::Integer: {
      const std::string want = "an integer" + rangeText(f);
      if (!v.is_number_integer()) {
        return bad(key, v, want);
      }
      const double x = v.get<double>();
      return x < f.min || x > f.max ? bad(key, v, want, ErrorCode::OutOfRange) : Status();
    }
    case T::Bool:
      return v.is_boolean() ? Status() : bad(key, v, "true or false");
    case T::Text: {
      if (!v.is_string()) {
        return bad(key, v, f.choices.empty() ? "text" : "one of " + joined(f.choices));
      }
      if (!f.choices.empty() &&
          std::find(f.choices.begin(), f.choices.end(), v.get<std::string>()) == f.choices.end()) {
        return bad(key, v, "one of " + joined(f.choices));
      }
      return {};
    }
    case T::TextList: {
      const std::string want =
          "a list of " + (f.choices.empty() ? std::string("texts") : joined(f.choices));
      if (!v.is_array()) {
        return bad(key, v, want);
      }
      for (const auto& e : v) {
        if (!e.is_string() ||
            (!f.choices.empty() && std::find(f.choices.begin(), f.choices.end(),
                                             e.get<std::string>()) == f.choices.end())) {
          return bad(key, v, want);
        }
      }
      return {};
    }
    case T::ObjectList: {
      if (!v.is_array() || v.empty()) {
        return bad(key, v, "a non-empty list of objects");
      }
      for (std::size_t i = 0; i < v.size(); ++i) {
        if (Status s = checkFields(v[i], key + "[" + std::to_string(i) + "]", f.items); !s) {
          return s;
        }
      }
      return {};
    }
  }
  return {};
}

}  // namespace

Status checkFields(const nlohmann::json& object, const std::string& path,
                   const std::vector<FieldSpec>& spec) {
  auto full = [&path](const std::string& k) { return path.empty() ? k : path + "." + k; };
  if (!object.is_object()) {
    return makeError(ErrorCode::InvalidArgument, (path.empty() ? std::string("config") : path) +
                                                     "=" + object.dump() + ": expected an object");
  }
  for (const auto& [k, v] : object.items()) {
    auto f =
        std::find_if(spec.begin(), spec.end(), [&k](const FieldSpec& s) { return s.key == k; });
    if (f == spec.end()) {
      std::vector<std::string> known;
      for (const auto& s : spec) {
        known.push_back(s.key);
      }
      return makeError(ErrorCode::InvalidArgument,
                       full(k) + " is not a known key (known: " + joined(known) + ")");
    }
    if (Status s = checkOne(*f, v, full(k)); !s) {
      return s;
    }
  }
  for (const auto& f : spec) {
    if (f.required && !object.contains(f.key)) {
      return makeError(ErrorCode::InvalidArgument, full(f.key) + " is required");
    }
  }
  return {};
}

}  // namespace umanip
