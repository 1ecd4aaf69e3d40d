// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/workstation/WorkstationFactory.h"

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

Expected<Workstation> buildLab(const nlohmann::json& lab, std::shared_ptr<Clock> clock) {
  Workstation ws;
  ws.clock = clock;
  auto fail = [&ws](Status s) {
    (void)ws.shutdownAll();
    return s;
  };
  if (!lab.is_object()) {
    return makeError(ErrorCode::InvalidArgument,
                     "workstation.backend is \"lab\" but the config has no \"lab\" object");
  }
  const nlohmann::json cameras = lab.value("cameras", nlohmann::json::object());
  const nlohmann::json stages = lab.value("stages", nlohmann::json::object());
  for (const auto& [role, cfg] : cameras.items()) {
    std::string driver = cfg.value("driver", std::string());
#ifdef UMANIP_WITH_ARAVIS
    if (driver == "aravis") {
      auto cam = std::make_shared<aravis::AravisCamera>(role, clock);
      if (Status s = cam->configure(cfg); !s) {
        return fail(s.withContext("lab.cameras." + role));
      }
      ws.cameras[role] = cam;
      continue;
    }
#endif
    return fail(makeError(ErrorCode::InvalidArgument,
                          "lab.cameras." + role + ".driver=\"" + driver +
                              "\" is not available in this build (known: aravis)"));
  }
  for (const auto& [role, cfg] : stages.items()) {
    std::string driver = cfg.value("driver", std::string());
    if (driver != "pigcs") {
      return fail(
          makeError(ErrorCode::InvalidArgument,
                    "lab.stages." + role + ".driver=\"" + driver + "\" is unknown (known: pigcs)"));
    }
    auto stage = std::make_shared<pigcs::PiStage>(role);
    if (Status s = stage->configure(cfg); !s) {
      return fail(s.withContext("lab.stages." + role));
    }
    ws.stages[role] = stage;
  }
  const nlohmann::json force = lab.value("force", nlohmann::json::object());
  for (const auto& [role, cfg] : force.items()) {
    std::string driver = cfg.value("driver", std::string());
#ifdef UMANIP_WITH_COMEDI
    if (driver == "comedi") {
      auto sensor = std::make_shared<comedi::ComediForceSensor>(role, clock);
      if (Status s = sensor->configure(cfg); !s) {
        return fail(s.withContext("lab.force." + role));
      }
      ws.forceSensors[role] = sensor;
      continue;
    }
#endif
    return fail(makeError(ErrorCode::InvalidArgument,
                          "lab.force." + role + ".driver=\"" + driver +
                              "\" is not available in this build (known: comedi)"));
  }
  if (Status s = ws.activateAll(); !s) {
    return fail(s);
  }
  for (const auto& [role, cam] : ws.cameras) {
    if (Status s = cam->startStream(); !s) {
      return fail(s.withContext("lab.cameras." + role));
    }
  }
  return ws;
}

}  // namespace

std::shared_ptr<Clock> clockFor(const nlohmann::json& config) {
  const std::string backend = config.value("/workstation/backend"_json_pointer, std::string("sim"));
  if (backend == "sim") {
    return std::make_shared<ManualClock>();
  }
  return std::make_shared<SteadyClock>();
}

Expected<BuiltWorkstation> buildWorkstation(const nlohmann::json& config, std::uint64_t seed,
                                            std::shared_ptr<Clock> clock) {
  if (!clock) {
    return makeError(ErrorCode::Internal, "buildWorkstation: no clock");
  }
  std::string backend = config.value("/workstation/backend"_json_pointer, std::string("sim"));
  if (backend == "sim") {
    auto sim = sim::makeSimWorkstation(config, seed, clock);
    if (!sim) {
      return sim.error();
    }
    return BuiltWorkstation{std::move(sim->devices), sim->world};
  }
  if (backend == "lab") {
    auto lab = buildLab(config.value("lab", nlohmann::json()), clock);
    if (!lab) {
      return lab.error();
    }
    return BuiltWorkstation{std::move(*lab), nullptr};
  }
  return makeError(ErrorCode::InvalidArgument,
                   "workstation.backend=\"" + backend + "\" (expected sim or lab)");
}

nlohmann::json describeWorkstation(const Workstation& ws) {
  nlohmann::json out = nlohmann::json::array();
  auto base = [](const std::string& role, const Device& d) {
    nlohmann::json j = {{"role", role},
                        {"kind", d.info().kind},
                        {"state", std::string(lifecycleStateName(d.state()))}};
    if (!d.lastError().ok()) {
      j["last_error"] = d.lastError().toString();
    }
    return j;
  };
  for (const auto& [role, c] : ws.cameras) {
    nlohmann::json j = base(role, *c);
    j["width_px"] = c->widthPx();
    j["height_px"] = c->heightPx();
    j["pixel_um"] = c->pixelSizeUm();
    j["frame_rate_hz"] = c->frameRateHz();
    j["streaming"] = c->isStreaming();
    out.push_back(j);
  }
  for (const auto& [role, s] : ws.stages) {
    nlohmann::json j = base(role, *s);
    for (const AxisInfo& a : s->axes()) {
      j["axes"].push_back({{"name", a.name},
                           {"min", a.min_um},
                           {"max", a.max_um},
                           {"unit", a.rotary ? "deg" : "um"},
                           {"max_velocity", a.max_velocity_um_s}});
    }
    if (auto p = s->positionUm()) {
      j["position"] = *p;
    } else {
      j["error"] = p.error().toString();
    }
    j["referenced"] = s->isReferenced();
    out.push_back(j);
  }
  for (const auto& [role, f] : ws.forceSensors) {
    nlohmann::json j = base(role, *f);
    j["range_uN"] = f->rangeUN();
    j["resolution_uN"] = f->resolutionUN();
    out.push_back(j);
  }
  if (ws.zoomFocus) {
    nlohmann::json j = base("zoomfocus", *ws.zoomFocus);
    if (auto z = ws.zoomFocus->zoom()) {
      j["zoom"] = *z;
    }
    out.push_back(j);
  }
  if (ws.light) {
    nlohmann::json j = base("light", *ws.light);
    j["intensity"] = ws.light->intensity();
    out.push_back(j);
  }
  return out;
}

}  // namespace umanip
