// SPDX-License-Identifier: GPL-3.0-or-later
// Sub-commands of micromanip-cli besides run/list/help. Add yours to the table.
#include "app/cli/Cli.h"

namespace umanip {

using Handler = int(const std::vector<std::string>&, const CliEnvironment&, std::ostream&,
                    std::ostream&);
Handler snapshotCommand;      // app/cli/SnapshotCommand.cpp
Handler checkCommand;         // app/cli/CheckCommand.cpp
Handler calibrationsCommand;  // app/cli/CalibrationsCommand.cpp
Handler devicesCommand;       // app/cli/DevicesCommand.cpp
Handler grabCommand;          // app/cli/GrabCommand.cpp
Handler configCommand;        // app/cli/ConfigCommand.cpp

const std::vector<CliCommand>& extraCliCommands() {
  static const std::vector<CliCommand> commands = {
      {"snapshot",
       "--camera coarse|fine|side --out FILE.png [--seed N] [--set k=v]... [--truth FILE.json]: "
       "one simulated frame and its ground truth",
       &snapshotCommand},
      {"check", "[--config FILE] [--seed N]: connect to every device of the workstation and report",
       &checkCommand},
      {"devices",
       "[--json] [--probe-tcp HOST[:PORT]]... [--no-probe-serial] [--no-cameras]: the cameras, "
       "serial ports and PI controllers attached (probes send *IDN? only)",
       &devicesCommand},
      {"grab",
       "--camera ID --frames N --out DIR [--config FILE] [--format png|tiff] [--metadata "
       "json|csv]: save frames of a GenICam camera with their metadata",
       &grabCommand},
      {"config", "show [--config FILE]: the configuration in effect, as JSON", &configCommand},
      {"calibrations",
       "[--store DIR]: the calibration store (every accepted calibration, and refused files)",
       &calibrationsCommand},
  };
  return commands;
}

}  // namespace umanip
