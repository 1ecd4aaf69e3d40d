// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip-cli: see app/cli/Cli.h.
#include <iostream>
#include <string>
#include <vector>

#include "app/cli/Cli.h"

int main(int argc, char** argv) {
  std::vector<std::string> args(argv + 1, argv + argc);
  // The installed programs read /etc/micromanip and ~/.config/micromanip when no --config is given.
  return umanip::runCli(args, std::cout, std::cerr,
                        umanip::CliEnvironment{umanip::installedConfigSearch()});
}
