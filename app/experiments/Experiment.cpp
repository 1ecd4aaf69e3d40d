// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/experiments/Experiment.h"

namespace umanip {

Status ExperimentRegistry::add(Experiment e) {
  if (e.name.empty() || !e.run) {
    return makeError(ErrorCode::InvalidArgument, "an experiment needs a name and a run function");
  }
  if (find(e.name)) {
    return makeError(ErrorCode::InvalidArgument, "experiment '" + e.name + "' registered twice");
  }
  m_experiments.push_back(std::move(e));
  return {};
}

const Experiment* ExperimentRegistry::find(const std::string& name) const {
  for (const auto& e : m_experiments) {
    if (e.name == name) {
      return &e;
    }
  }
  return nullptr;
}

}  // namespace umanip
