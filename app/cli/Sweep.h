// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip-cli sweep: one experiment over the product of parameter lists and seeds, in parallel,
// with the spread of every metric (worst cases, not seed 1):
//   micromanip-cli sweep EXPERIMENT [--seeds N | --seed-list A,B,...] [--set key=v1,v2,...]...
//                        [--config FILE] [--jobs J] [--json] [--out DIR]
// Every combination's parameters are checked against the experiment's declarations before any
// run starts (a bad value ends the sweep with exit 2 naming it). Each run is a separate
// `micromanip-cli run` process (a crash or a hang of one run is that run's failure, not the
// sweep's), J at a time (default: the machine's cores). The report gives, for every numeric
// metric, its minimum, median and maximum over the runs with the combination at each extreme, the
// runs whose metric was null (not measured: e.g. a step that never settled), and every run that
// failed (exit code other than 0, or passed false) with its reason; as a table on stdout, or JSON.
// --out DIR keeps sweep.json and each run's result.
#pragma once

#include <functional>
#include <iosfwd>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace umanip {

class ExperimentRegistry;

/// One run of a sweep: `micromanip-cli run ...` arguments in, exit code and output out.
struct SweepRun {
  int exit_code = 0;
  std::string out;  ///< the run's JSON result (stdout)
  std::string err;  ///< its messages (stderr)
};
using SweepRunner = std::function<SweepRun(const std::vector<std::string>& run_args)>;

/// The runner of the real CLI: a child process of this executable (/proc/self/exe).
SweepRunner processSweepRunner();

/// The sweep command (args as after "sweep"); runner runs one combination.
int sweepCommand(const ExperimentRegistry& registry, const std::vector<std::string>& args,
                 std::ostream& out, std::ostream& err, const SweepRunner& runner);

/// The summary of finished runs (each: {"seed", "params", "exit_code", "result"|"error"}); the
/// JSON the command prints with --json. Exposed for tests.
nlohmann::json summarizeSweep(const std::string& experiment, const nlohmann::json& runs);

}  // namespace umanip
