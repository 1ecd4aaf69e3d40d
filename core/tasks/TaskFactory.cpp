// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/TaskFactory.h"

#include <algorithm>
#include <cmath>

namespace umanip {

Status TaskFactory::add(std::string name, std::string summary, Maker make) {
  if (name.empty() || !make) {
    return makeError(ErrorCode::InvalidArgument, "task factory: a task needs a name and a maker");
  }
  if (m_entries.count(name)) {
    return makeError(ErrorCode::InvalidArgument, "task factory: '" + name + "' registered twice");
  }
  Entry e{name, std::move(summary), std::move(make)};
  m_entries.emplace(std::move(name), std::move(e));
  return {};
}

Expected<std::shared_ptr<Task>> TaskFactory::make(const std::string& name,
                                                  const nlohmann::json& params) const {
  auto it = m_entries.find(name);
  if (it == m_entries.end()) {
    std::string known;
    for (const auto& [n, e] : m_entries) {
      known += (known.empty() ? "" : ", ") + n;
    }
    return makeError(ErrorCode::InvalidArgument, "unknown task '" + name + "' (known: " +
                                                     (known.empty() ? "none" : known) + ")");
  }
  if (!params.is_object()) {
    return makeError(ErrorCode::InvalidArgument,
                     "task '" + name + "': parameters must be a JSON object, not " + params.dump());
  }
  return it->second.make(params);
}

std::vector<std::string> TaskFactory::names() const {
  std::vector<std::string> out;
  for (const auto& [n, e] : m_entries) {
    out.push_back(n);
  }
  return out;
}

Expected<double> numberParam(const nlohmann::json& params, const std::string& task,
                             const std::string& key, double default_value) {
  auto it = params.find(key);
  if (it == params.end()) {
    return default_value;
  }
  if (!it->is_number() || !std::isfinite(it->get<double>())) {
    return makeError(ErrorCode::InvalidArgument,
                     task + "." + key + "=" + it->dump() + ": expected a finite number");
  }
  return it->get<double>();
}

Expected<std::string> textParam(const nlohmann::json& params, const std::string& task,
                                const std::string& key, const std::string& default_value) {
  auto it = params.find(key);
  if (it == params.end()) {
    return default_value;
  }
  if (!it->is_string()) {
    return makeError(ErrorCode::InvalidArgument,
                     task + "." + key + "=" + it->dump() + ": expected text");
  }
  return it->get<std::string>();
}

Expected<bool> boolParam(const nlohmann::json& params, const std::string& task,
                         const std::string& key, bool default_value) {
  auto it = params.find(key);
  if (it == params.end()) {
    return default_value;
  }
  if (!it->is_boolean()) {
    return makeError(ErrorCode::InvalidArgument,
                     task + "." + key + "=" + it->dump() + ": expected true or false");
  }
  return it->get<bool>();
}

Status checkParamKeys(const nlohmann::json& params, const std::string& task,
                      const std::vector<std::string>& known) {
  for (const auto& [k, v] : params.items()) {
    if (std::find(known.begin(), known.end(), k) == known.end()) {
      std::string list;
      for (const auto& n : known) {
        list += (list.empty() ? "" : ", ") + n;
      }
      return makeError(ErrorCode::InvalidArgument,
                       "task '" + task + "': unknown parameter '" + k + "' (known: " + list + ")");
    }
  }
  return {};
}

}  // namespace umanip
