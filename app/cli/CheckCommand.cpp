// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip-cli check [--config FILE] [--seed N]: connect to every device of the configured
// workstation (simulated or lab), print what each is (state, axes and travel, image size,
// position) as one JSON object, and shut everything down again. A lab engineer's first command
// after wiring a workstation. Exit 0 all devices up, 2 bad config, 3 a device failed.
#include <ostream>
#include <string>
#include <vector>

#include "app/cli/Cli.h"
#include "app/experiments/Experiment.h"
#include "app/session/Config.h"
#include "app/workstation/WorkstationFactory.h"

namespace umanip {

int checkCommand(const std::vector<std::string>& args, const CliEnvironment& env, std::ostream& out,
                 std::ostream& err) {
  std::optional<std::string> config_file;
  std::uint64_t seed = 1;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if ((a == "--config" || a == "--seed") && i + 1 >= args.size()) {
      err << "micromanip-cli check: " << a << " needs a value\n";
      return kExitUsage;
    }
    if (a == "--config") {
      config_file = args[++i];
    } else if (a == "--seed") {
      auto s = parseSeed(args[++i]);
      if (!s) {
        err << "micromanip-cli check: " << s.error().message() << '\n';
        return kExitUsage;
      }
      seed = *s;
    } else {
      err << "micromanip-cli check: unexpected argument '" << a << "'\n";
      return kExitUsage;
    }
  }
  auto loaded = loadCliConfig(config_file, env);
  if (!loaded) {
    err << "micromanip-cli check: " << loaded.error().message() << '\n';
    return kExitUsage;
  }
  const nlohmann::json& config = *loaded;
  std::string backend = config.value("/workstation/backend"_json_pointer, std::string("sim"));
  auto ws = buildWorkstation(config, seed, std::make_shared<SteadyClock>());
  if (!ws) {
    out << nlohmann::json{{"backend", backend}, {"ok", false}, {"error", ws.error().toString()}}
               .dump(2)
        << '\n';
    err << "micromanip-cli check: " << ws.error().toString() << '\n';
    int code = exitCodeFor(ws.error());
    return code == kExitRan ? kExitDevice : code;
  }
  nlohmann::json devices = describeWorkstation(ws->devices);
  bool ok = true;
  for (const auto& d : devices) {
    ok = ok && d.value("state", std::string()) == "active" && !d.contains("error");
  }
  out << nlohmann::json{{"backend", backend}, {"ok", ok}, {"devices", devices}}.dump(2) << '\n';
  (void)ws->devices.shutdownAll();
  return ok ? kExitRan : kExitDevice;
}

}  // namespace umanip
