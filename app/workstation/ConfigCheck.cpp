// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/workstation/ConfigCheck.h"

#include <algorithm>

#include "devices/api/ConfigFields.h"
#include "devices/pigcs/PiStage.h"
#include "devices/sim/SimWorld.h"
#ifdef UMANIP_WITH_ARAVIS
#include "devices/aravis/AravisCamera.h"
#endif
#ifdef UMANIP_WITH_COMEDI
#include "devices/comedi/ComediForceSensor.h"
#endif

namespace umanip {

namespace {

/// The drivers this build has for one kind of lab device, with their field tables.
struct Driver {
  std::string name;
  const std::vector<FieldSpec>* fields;
};

std::vector<Driver> driversFor(const std::string& kind) {
  std::vector<Driver> d;
  if (kind == "cameras") {
#ifdef UMANIP_WITH_ARAVIS
    d.push_back({"aravis", &aravis::AravisCamera::configFields()});
#endif
  } else if (kind == "stages") {
    d.push_back({"pigcs", &pigcs::PiStage::configFields()});
  } else if (kind == "force") {
#ifdef UMANIP_WITH_COMEDI
    d.push_back({"comedi", &comedi::ComediForceSensor::configFields()});
#endif
  }
  return d;
}

Status checkLab(const nlohmann::json& lab) {
  if (!lab.is_object()) {
    return makeError(ErrorCode::InvalidArgument, "lab=" + lab.dump() + ": expected an object");
  }
  for (const auto& [kind, roles] : lab.items()) {
    if (kind != "cameras" && kind != "stages" && kind != "force") {
      return makeError(ErrorCode::InvalidArgument,
                       "lab." + kind + " is not a known key (known: cameras, stages, force)");
    }
    if (!roles.is_object()) {
      return makeError(ErrorCode::InvalidArgument, "lab." + kind + "=" + roles.dump() +
                                                       ": expected an object of devices by role");
    }
    const std::vector<Driver> drivers = driversFor(kind);
    std::string known;
    for (const auto& d : drivers) {
      known += (known.empty() ? "" : ", ") + d.name;
    }
    for (const auto& [role, cfg] : roles.items()) {
      const std::string path = "lab." + kind + "." + role;
      if (!cfg.is_object()) {
        return makeError(ErrorCode::InvalidArgument,
                         path + "=" + cfg.dump() + ": expected an object");
      }
      auto drv = cfg.find("driver");
      if (drv == cfg.end() || !drv->is_string()) {
        return makeError(ErrorCode::InvalidArgument,
                         path + ".driver is required (known in this build: " +
                             (known.empty() ? "none" : known) + ")");
      }
      const std::string name = drv->get<std::string>();
      auto it = std::find_if(drivers.begin(), drivers.end(),
                             [&name](const Driver& d) { return d.name == name; });
      if (it == drivers.end()) {
        return makeError(ErrorCode::InvalidArgument,
                         path + ".driver=\"" + name + "\" is not available in this build (known: " +
                             (known.empty() ? "none" : known) + ")");
      }
      if (Status s = checkFields(cfg, path, *it->fields); !s) {
        return s;
      }
    }
  }
  return {};
}

}  // namespace

Status checkWorkstationConfig(const nlohmann::json& config) {
  if (!config.is_object()) {
    return makeError(ErrorCode::InvalidArgument, "config: the top level must be an object");
  }
  for (const auto& [k, v] : config.items()) {
    if (k != "workstation" && k != "sim" && k != "lab" && k != "session" && k != "perception") {
      return makeError(
          ErrorCode::InvalidArgument,
          k + " is not a known section (known: workstation, sim, lab, session, perception)");
    }
  }
  static const std::vector<FieldSpec> workstation = {field::text("name"),
                                                     field::text("backend", {"sim", "lab"})};
  if (auto w = config.find("workstation"); w != config.end()) {
    if (Status s = checkFields(*w, "workstation", workstation); !s) {
      return s;
    }
  }
  // The simulator's own reader is the check of its section: every key, type and range, and no
  // unknown key (a world is built and dropped; nothing renders).
  if (auto sim = config.find("sim"); sim != config.end()) {
    auto world = sim::SimWorld::create(*sim, 1);
    if (!world) {
      return world.error();
    }
  }
  const std::string backend = config.value("/workstation/backend"_json_pointer, std::string("sim"));
  if (auto lab = config.find("lab"); lab != config.end()) {
    if (Status s = checkLab(*lab); !s) {
      return s;
    }
  } else if (backend == "lab") {
    return makeError(ErrorCode::InvalidArgument,
                     "workstation.backend=lab but the config has no \"lab\" section");
  }
  if (Status s = checkSessionSection(config); !s) {
    return s;
  }
  return checkPerceptionSection(config);
}

Expected<nlohmann::json> loadCheckedConfig(const std::optional<std::filesystem::path>& file,
                                           const ConfigSearch& search,
                                           std::vector<std::filesystem::path>* sources) {
  std::vector<std::filesystem::path> read;
  Expected<nlohmann::json> config =
      file ? loadWorkstationConfig(*file) : loadDefaultWorkstationConfig(search, &read);
  if (!config) {
    return config.error();
  }
  if (file) {
    read.push_back(*file);
  }
  if (sources) {
    *sources = read;
  }
  if (Status s = checkWorkstationConfig(*config); !s) {
    const std::string where = read.empty() ? std::string("(built in)") : read.back().string();
    return makeError(s.code(), "config " + where + ": " + s.message());
  }
  return config;
}

}  // namespace umanip
