// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip-cli: the headless front end (DESIGN.md "The headless contract").
//   micromanip-cli --version | list | help
//   micromanip-cli run [EXPERIMENT] [--config FILE] [--seed N] [--set key=value]... [--out DIR]
//                      [--json]
// With no EXPERIMENT, run starts the default demonstration experiment.
#pragma once

#include <iosfwd>
#include <string>
#include <vector>

namespace umanip {

class ExperimentRegistry;

/// Extra sub-commands (e.g. snapshot) plug in here: name, one-line help, handler(args, out, err).
struct CliCommand {
  std::string name;
  std::string help;
  int (*handler)(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);
};
/// Every sub-command besides run/list/help (app/cli/Commands.cpp).
const std::vector<CliCommand>& extraCliCommands();

/// The whole CLI; returns the process exit code. out gets results, err messages and progress.
int runCli(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);
/// Same, with an explicit registry (tests).
int runCli(const ExperimentRegistry& registry, const std::vector<std::string>& args,
           std::ostream& out, std::ostream& err);

/// Name of the experiment `run` uses when none is named ("" when none is registered).
std::string defaultExperimentName(const ExperimentRegistry& registry);

}  // namespace umanip
