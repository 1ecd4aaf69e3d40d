// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip-cli calibrations [--store DIR]: the calibration store as one JSON object (every
// accepted calibration: camera, stage, zoom, method, date, residuals, file; and the files it
// refused, with their path and line). The store is the one the window uses
// ($XDG_DATA_HOME/micromanip/calibrations) unless --store names another. Exit 0, or 2 when the
// store cannot be read.
#include <ostream>
#include <string>
#include <vector>

#include "app/cli/Cli.h"
#include "app/session/ExitCodes.h"
#include "core/calibration/CalibrationStore.h"

namespace umanip {

int calibrationsCommand(const std::vector<std::string>& args, const CliEnvironment& /*env*/,
                        std::ostream& out, std::ostream& err) {
  std::optional<std::filesystem::path> dir;
  for (std::size_t i = 0; i < args.size(); ++i) {
    if (args[i] == "--store" && i + 1 < args.size()) {
      dir = args[++i];
    } else {
      err << "micromanip-cli calibrations: unexpected argument '" << args[i]
          << "' (usage: calibrations [--store DIR])\n";
      return kExitUsage;
    }
  }
  if (!dir) {
    auto d = calib::defaultStoreDirectory();
    if (!d) {
      err << "micromanip-cli calibrations: " << d.error().message() << '\n';
      return kExitUsage;
    }
    dir = *d;
  }
  auto store = calib::CalibrationStore::open(*dir);
  if (!store) {
    err << "micromanip-cli calibrations: " << store.error().message() << '\n';
    return kExitUsage;
  }
  nlohmann::json listing = store->toJson();
  // One summary line per calibration first (what an operator scans), then the records.
  nlohmann::json summary = nlohmann::json::array();
  for (const auto& c : store->list()) {
    const auto& r = c.record;
    summary.push_back({{"camera", r.camera},
                       {"stage", r.stage},
                       {"zoom", r.zoom},
                       {"method", r.method},
                       {"date", r.date},
                       {"M", r.model.M},
                       {"reprojection_mean_px", r.residuals.reprojection_mean_px},
                       {"file", c.file.string()}});
  }
  listing["summary"] = summary;
  out << listing.dump(2) << '\n';
  for (const auto& p : store->problems()) {
    err << "micromanip-cli calibrations: refused " << p.message << '\n';
  }
  return kExitRan;
}

}  // namespace umanip
