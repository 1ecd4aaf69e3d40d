// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip-cli config show [--config FILE]: the configuration in effect, as one JSON object,
// after the merges (the built-in default, then --config FILE, or the installed files) and the
// whole-file check. The output is a complete config: `--config` takes it back and shows the same.
// The files read are named on stderr. Exit 0, or 2 when the config is refused (the key and value
// named).
#include <ostream>
#include <string>
#include <vector>

#include "app/cli/Cli.h"
#include "app/session/ExitCodes.h"
#include "app/workstation/ConfigCheck.h"

namespace umanip {

int configCommand(const std::vector<std::string>& args, const CliEnvironment& env,
                  std::ostream& out, std::ostream& err) {
  if (args.empty() || args[0] != "show") {
    err << "micromanip-cli config: usage: config show [--config FILE]\n";
    return kExitUsage;
  }
  std::optional<std::filesystem::path> file;
  for (std::size_t i = 1; i < args.size(); ++i) {
    if (args[i] == "--config" && i + 1 < args.size()) {
      file = args[++i];
    } else {
      err << "micromanip-cli config show: unexpected argument '" << args[i] << "'\n";
      return kExitUsage;
    }
  }
  std::vector<std::filesystem::path> sources;
  auto config = loadCheckedConfig(file, env.config_search, &sources);
  if (!config) {
    err << "micromanip-cli config show: " << config.error().message() << '\n';
    return kExitUsage;
  }
  err << "micromanip-cli config show: the built-in simulated workstation";
  for (const auto& s : sources) {
    err << ", then " << s.string();
  }
  err << '\n';
  out << config->dump(2) << '\n';
  return kExitRan;
}

}  // namespace umanip
