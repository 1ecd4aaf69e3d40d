// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip-cli: the headless front end (DESIGN.md "The headless contract").
//   micromanip-cli --version | list | help
//   micromanip-cli run [EXPERIMENT] [--config FILE] [--seed N] [--set key=value]... [--out DIR]
//                      [--json]
//   micromanip-cli devices | grab | config show | check | snapshot | calibrations (Commands.cpp)
// With no EXPERIMENT, run starts the default demonstration experiment. Exit codes: 0 ran, 2 bad
// usage or config, 3 device fault, 4 safety stop (1 is a bug, never a documented outcome).
#pragma once

#include <iosfwd>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "app/session/Config.h"

namespace umanip {

class ExperimentRegistry;

/// What the CLI runs in: where a config is looked for when a command has no --config. The program
/// (cli_main) searches the installed folders; tests search nothing (the compiled-in default) or
/// folders of their own.
struct CliEnvironment {
  ConfigSearch config_search;
};

/// Extra sub-commands (e.g. snapshot) plug in here: name, one-line help,
/// handler(args, env, out, err).
struct CliCommand {
  std::string name;
  std::string help;
  int (*handler)(const std::vector<std::string>& args, const CliEnvironment& env, std::ostream& out,
                 std::ostream& err);
};
/// Every sub-command besides run/list/help (app/cli/Commands.cpp).
const std::vector<CliCommand>& extraCliCommands();

/// The config of a command: --config FILE when given, else the environment's search; checked as
/// a whole (app/workstation/ConfigCheck.h). Every command loads its config through this.
Expected<nlohmann::json> loadCliConfig(const std::optional<std::string>& file,
                                       const CliEnvironment& env);

/// The whole CLI; returns the process exit code. out gets results, err messages and progress.
int runCli(const std::vector<std::string>& args, std::ostream& out, std::ostream& err,
           const CliEnvironment& env = {});
/// Same, with an explicit registry (tests).
int runCli(const ExperimentRegistry& registry, const std::vector<std::string>& args,
           std::ostream& out, std::ostream& err, const CliEnvironment& env = {});

/// Name of the experiment `run` uses when none is named ("" when none is registered).
std::string defaultExperimentName(const ExperimentRegistry& registry);

}  // namespace umanip
