// SPDX-License-Identifier: GPL-3.0-or-later
// Experiments of the headless contract (DESIGN.md): each has a name, declared parameters, and a
// run function that returns metrics and ground truth. Registration is explicit
// (registerExperiments in Experiments.cpp), so no static-initialisation order or linker dropping.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "app/session/ExitCodes.h"
#include "app/session/Params.h"
#include "devices/api/Status.h"

namespace umanip {

class RunFolder;

/// What a running experiment may use. Called on the CLI's thread.
struct ExperimentContext {
  const nlohmann::json& config;  ///< the workstation config (default or --config)
  std::uint64_t seed = 1;
  const Params& params;
  RunFolder* run = nullptr;  ///< --out DIR, or nullptr
  /// Report progress in [0, 1] with a short note; cheap to call often (throttled).
  std::function<void(double fraction, const std::string& note)> progress;
};

struct ExperimentOutcome {
  nlohmann::json metrics = nlohmann::json::object();
  nlohmann::json ground_truth = nlohmann::json::object();
  bool passed = false;  ///< the experiment's own acceptance goals were met
};

struct Experiment {
  std::string name;
  std::string summary;  ///< one line for `micromanip-cli list`
  std::vector<ParamSpec> params;
  /// Checks that involve several parameters or the config (a step larger than the field of
  /// view); optional. An error ends the run before it starts (exit 2).
  std::function<Status(const Params&, const nlohmann::json& config)> validate;
  std::function<Expected<ExperimentOutcome>(ExperimentContext&)> run;
};

class ExperimentRegistry {
 public:
  /// Refuses a duplicate or unnamed experiment (a bug: InvalidArgument).
  Status add(Experiment e);
  const Experiment* find(const std::string& name) const;
  const std::vector<Experiment>& all() const noexcept { return m_experiments; }

 private:
  std::vector<Experiment> m_experiments;
};

/// Registers every experiment this build knows (app/cli/Experiments.cpp).
void registerExperiments(ExperimentRegistry& registry);

}  // namespace umanip
