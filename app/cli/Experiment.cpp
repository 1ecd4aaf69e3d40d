// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/cli/Experiment.h"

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

int exitCodeFor(const Status& s) noexcept {
  switch (s.code()) {
    case ErrorCode::Ok:
      return kExitRan;
    case ErrorCode::InvalidArgument:
    case ErrorCode::OutOfRange:
    case ErrorCode::Io:
      return kExitUsage;
    case ErrorCode::NotConnected:
    case ErrorCode::Timeout:
    case ErrorCode::HardwareFault:
    case ErrorCode::Busy:
    case ErrorCode::InvalidState:
    case ErrorCode::NotSupported:
      return kExitDevice;
    case ErrorCode::SafetyStop:
    case ErrorCode::Cancelled:
      return kExitSafety;
    case ErrorCode::Internal:
      return kExitFailure;
  }
  return kExitFailure;
}

}  // namespace umanip
