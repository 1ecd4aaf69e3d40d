// SPDX-License-Identifier: GPL-3.0-or-later
// Tasks by name: the Session registers how to build each task of its workstation (it knows the
// detectors, the cameras' pixel sizes, the servo gains); the window's bridge and the command line
// build them from a name and JSON parameters, so neither knows a task class and a new task is one
// more entry here. Parameters are checked by the maker; an unknown key or a bad value is refused
// naming it. Registration before use; make() from any thread (the makers only build objects).
#pragma once

#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/engine/Task.h"

namespace umanip {

class TaskFactory {
 public:
  using Maker = std::function<Expected<std::shared_ptr<Task>>(const nlohmann::json& params)>;
  struct Entry {
    std::string name;
    std::string summary;
    Maker make;
  };

  /// Refuses an empty name, a null maker or a name registered twice (a bug: InvalidArgument).
  Status add(std::string name, std::string summary, Maker make);
  /// The task, or the maker's refusal; InvalidArgument naming the task for an unknown name.
  Expected<std::shared_ptr<Task>> make(
      const std::string& name, const nlohmann::json& params = nlohmann::json::object()) const;
  bool has(const std::string& name) const { return m_entries.count(name) != 0; }
  std::vector<std::string> names() const;
  const std::map<std::string, Entry>& entries() const noexcept { return m_entries; }

 private:
  std::map<std::string, Entry> m_entries;
};

/// Parameter readers for makers: the value of key in params (an object), or the default when
/// absent; InvalidArgument naming "<task>.<key>" and the value when it has the wrong type or is
/// not finite.
Expected<double> numberParam(const nlohmann::json& params, const std::string& task,
                             const std::string& key, double default_value);
Expected<std::string> textParam(const nlohmann::json& params, const std::string& task,
                                const std::string& key, const std::string& default_value);
Expected<bool> boolParam(const nlohmann::json& params, const std::string& task,
                         const std::string& key, bool default_value);
/// InvalidArgument naming the first key of params not in known (a typo must not pass silently).
Status checkParamKeys(const nlohmann::json& params, const std::string& task,
                      const std::vector<std::string>& known);

/// In a maker (a function returning Expected or Status): reads a parameter with one of the readers
/// above into the constant `out`, or returns the reader's refusal.
#define UMANIP_PARAM(out, expr) \
  auto out##_or = (expr);       \
  if (!out##_or) {              \
    return out##_or.error();    \
  }                             \
  const auto out = *out##_or

}  // namespace umanip
