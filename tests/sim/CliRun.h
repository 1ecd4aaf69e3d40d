// SPDX-License-Identifier: GPL-3.0-or-later
// Runs the headless runner in-process for the experiments' end-to-end tests: the exit code, what
// it printed, and the JSON object it printed (null unless it exited 0).
#pragma once

#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "app/cli/Cli.h"

namespace umanip::testing {

struct CliRun {
  int code = 0;
  std::string out, err;
  nlohmann::json json;  ///< the printed object when code == 0
};

inline CliRun runCliCapture(const std::vector<std::string>& args) {
  std::ostringstream out, err;
  CliRun r;
  r.code = runCli(args, out, err);
  r.out = out.str();
  r.err = err.str();
  if (r.code == 0) {
    r.json = nlohmann::json::parse(r.out);
  }
  return r;
}

}  // namespace umanip::testing
