// SPDX-License-Identifier: GPL-3.0-or-later
// ConfigReader: typed reads of the "sim" config with errors that name the key path and the value.
#include <algorithm>

#include "devices/api/Checks.h"
#include "devices/sim/WorldState.h"

namespace umanip::sim::detail {

std::uint64_t mixSeed(std::uint64_t seed, std::uint64_t tag) {
  std::uint64_t z = seed ^ (tag * 0x9E3779B97F4A7C15ULL + 0x632BE59BD9B4E019ULL);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

std::uint64_t hashName(const std::string& s) {
  std::uint64_t h = 1469598103934665603ULL;  // FNV-1a
  for (unsigned char c : s) {
    h ^= c;
    h *= 1099511628211ULL;
  }
  return h;
}

const nlohmann::json* ConfigReader::find(const char* key) const {
  if (m_j == nullptr || !m_j->is_object()) {
    return nullptr;
  }
  if (m_seen != nullptr) {
    m_seen->insert(m_path + "." + key);
  }
  auto it = m_j->find(key);
  return it == m_j->end() ? nullptr : &*it;
}

Status checkUnknownKeys(const nlohmann::json& j, const std::string& path,
                        const std::set<std::string>& seen) {
  if (!j.is_object()) {
    return {};
  }
  for (auto it = j.begin(); it != j.end(); ++it) {
    std::string p = path + "." + it.key();
    if (seen.count(p) == 0) {
      return makeError(ErrorCode::InvalidArgument, p + " is not a known key");
    }
    if (Status s = checkUnknownKeys(it.value(), p, seen); !s) {
      return s;
    }
  }
  return {};
}

bool ConfigReader::has(const char* key) const {
  return find(key) != nullptr;
}

void ConfigReader::fail(const std::string& key, const std::string& why) {
  if (m_err != nullptr && m_err->ok()) {
    *m_err = makeError(ErrorCode::InvalidArgument, m_path + (key.empty() ? "" : "." + key) + why);
  }
}

double ConfigReader::num(const char* key, double def, double lo, double hi, bool open_lo) {
  const nlohmann::json* v = find(key);
  if (v == nullptr) {
    return def;
  }
  if (!v->is_number()) {
    fail(key, "=" + v->dump() + " is not a number");
    return def;
  }
  double x = v->get<double>();
  bool bad = !std::isfinite(x) || x > hi || (open_lo ? x <= lo : x < lo);
  if (bad) {
    fail(key, "=" + formatNumber(x) + " is outside " + (open_lo ? "(" : "[") + formatNumber(lo) +
                  ", " + formatNumber(hi) + "]");
    return def;
  }
  return x;
}

int ConfigReader::integer(const char* key, int def, int lo, int hi) {
  const nlohmann::json* v = find(key);
  if (v == nullptr) {
    return def;
  }
  if (!v->is_number_integer()) {
    fail(key, "=" + v->dump() + " is not an integer");
    return def;
  }
  auto x = v->get<long long>();
  if (x < lo || x > hi) {
    fail(key, "=" + std::to_string(x) + " is outside [" + std::to_string(lo) + ", " +
                  std::to_string(hi) + "]");
    return def;
  }
  return static_cast<int>(x);
}

bool ConfigReader::flag(const char* key, bool def) {
  const nlohmann::json* v = find(key);
  if (v == nullptr) {
    return def;
  }
  if (!v->is_boolean()) {
    fail(key, "=" + v->dump() + " is not true or false");
    return def;
  }
  return v->get<bool>();
}

std::string ConfigReader::text(const char* key, const std::string& def,
                               const std::vector<std::string>& choices) {
  const nlohmann::json* v = find(key);
  if (v == nullptr) {
    return def;
  }
  if (!v->is_string()) {
    fail(key, "=" + v->dump() + " is not a string");
    return def;
  }
  std::string s = v->get<std::string>();
  if (!choices.empty() && std::find(choices.begin(), choices.end(), s) == choices.end()) {
    std::string list;
    for (const auto& c : choices) {
      list += (list.empty() ? "" : ", ") + c;
    }
    fail(key, "=\"" + s + "\" is not one of " + list);
    return def;
  }
  return s;
}

std::vector<double> ConfigReader::vec(const char* key, const std::vector<double>& def,
                                      std::size_t n) {
  const nlohmann::json* v = find(key);
  if (v == nullptr) {
    return def;
  }
  if (!v->is_array() || v->size() != n) {
    fail(key, "=" + v->dump() + " is not an array of " + std::to_string(n) + " numbers");
    return def;
  }
  std::vector<double> out;
  for (const auto& e : *v) {
    if (!e.is_number() || !std::isfinite(e.get<double>())) {
      fail(key, "=" + v->dump() + " is not an array of " + std::to_string(n) + " finite numbers");
      return def;
    }
    out.push_back(e.get<double>());
  }
  return out;
}

ConfigReader ConfigReader::child(const char* key) const {
  const nlohmann::json* v = find(key);
  if (v != nullptr && !v->is_object()) {
    ConfigReader r(nullptr, m_path + "." + key, m_err, m_seen);
    r.fail("", "=" + v->dump() + " is not an object");
    return r;
  }
  return ConfigReader(v, m_path + "." + key, m_err, m_seen);
}

}  // namespace umanip::sim::detail
