// SPDX-License-Identifier: GPL-3.0-or-later
// Sub-commands of micromanip-cli besides run/list/help. Add yours to the table.
#include "app/cli/Cli.h"

namespace umanip {

const std::vector<CliCommand>& extraCliCommands() {
  static const std::vector<CliCommand> commands = {};
  return commands;
}

}  // namespace umanip
