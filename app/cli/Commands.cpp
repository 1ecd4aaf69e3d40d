// SPDX-License-Identifier: GPL-3.0-or-later
// Sub-commands of micromanip-cli besides run/list/help. Add yours to the table.
#include "app/cli/Cli.h"

namespace umanip {

// app/cli/SnapshotCommand.cpp
int snapshotCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);
// app/cli/CheckCommand.cpp
int checkCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);
// app/cli/CalibrationsCommand.cpp
int calibrationsCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err);

const std::vector<CliCommand>& extraCliCommands() {
  static const std::vector<CliCommand> commands = {
      {"snapshot",
       "--camera coarse|fine|side --out FILE.png [--seed N] [--set k=v]... [--truth FILE.json]: "
       "one simulated frame and its ground truth",
       &snapshotCommand},
      {"check", "[--config FILE] [--seed N]: connect to every device of the workstation and report",
       &checkCommand},
      {"calibrations",
       "[--store DIR]: the calibration store (every accepted calibration, and refused files)",
       &calibrationsCommand},
  };
  return commands;
}

}  // namespace umanip
