// SPDX-License-Identifier: GPL-3.0-or-later
// The session's perception (Session::buildPerception): the pipelines of core/perception the
// workstation can feed, composed in one CompositePerception, configured by the config's
// "perception" object:
//   "perception": {
//     "spheres":  {"enabled": true, "camera": "fine", "stage": "sample", "diameter_um": 0,
//                  "radius_px": 0},
//     "gripper":  {"enabled": true, "camera": "fine", "stage": "gripper", "min_jaw_width_px": 4,
//                  "min_opening_px": 5, "max_opening_px": 400},
//     "side_tip": {"enabled": true, "camera": "side", "stage": "probe", "automatic": true,
//                  "border": "any"}
//   }
// Every key is optional; a pipeline whose camera (and stage) the workstation lacks is left out.
// The probe tip comes first (the servo's feature), then the sphere map, the gripper, the side tip.
#include <cmath>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "app/session/Session.h"
#include "core/perception/CompositePerception.h"
#include "core/perception/GripperPipeline.h"
#include "core/perception/ProbeTipPipeline.h"
#include "core/perception/SideTipPipeline.h"
#include "core/perception/SphereMap.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

/// One key of a pipeline's settings: how to read it.
struct Key {
  std::string name;
  std::function<Status(const std::string& path, const nlohmann::json& v)> read;
};

Status wrong(const std::string& path, const nlohmann::json& v, const std::string& want) {
  return makeError(ErrorCode::InvalidArgument,
                   "config: " + path + "=" + v.dump() + ": expected " + want);
}

Key text(const std::string& name, std::string& out) {
  return {name, [&out](const std::string& path, const nlohmann::json& v) -> Status {
            if (!v.is_string() || v.get<std::string>().empty()) {
              return wrong(path, v, "a device role (text)");
            }
            out = v.get<std::string>();
            return {};
          }};
}

Key flag(const std::string& name, bool& out) {
  return {name, [&out](const std::string& path, const nlohmann::json& v) -> Status {
            if (!v.is_boolean()) {
              return wrong(path, v, "true or false");
            }
            out = v.get<bool>();
            return {};
          }};
}

Key number(const std::string& name, double& out, double lo, double hi) {
  return {name, [&out, lo, hi](const std::string& path, const nlohmann::json& v) -> Status {
            if (!v.is_number() || !std::isfinite(v.get<double>()) || v.get<double>() < lo ||
                v.get<double>() > hi) {
              return wrong(path, v,
                           "a number in [" + formatNumber(lo) + ", " + formatNumber(hi) + "]");
            }
            out = v.get<double>();
            return {};
          }};
}

/// Reads perception.<part> with these keys; absent: the defaults stay.
Status readPart(const nlohmann::json& config, const std::string& part,
                const std::vector<Key>& keys) {
  auto p = config.find("perception");
  if (p == config.end() || p->is_null()) {
    return {};
  }
  if (!p->is_object()) {
    return makeError(ErrorCode::InvalidArgument, "config: perception must be an object");
  }
  auto it = p->find(part);
  if (it == p->end() || it->is_null()) {
    return {};
  }
  const std::string base = "perception." + part;
  if (!it->is_object()) {
    return wrong(base, *it, "an object");
  }
  for (const auto& [k, v] : it->items()) {
    const Key* key = nullptr;
    for (const Key& c : keys) {
      key = c.name == k ? &c : key;
    }
    if (!key) {
      std::string known;
      for (const Key& c : keys) {
        known += (known.empty() ? "" : ", ") + c.name;
      }
      return makeError(ErrorCode::InvalidArgument,
                       "config: " + base + "." + k + " is not a setting (known: " + known + ")");
    }
    if (Status s = key->read(base + "." + k, v); !s) {
      return s;
    }
  }
  return {};
}

Status unknownParts(const nlohmann::json& config) {
  auto p = config.find("perception");
  if (p == config.end() || !p->is_object()) {
    return {};
  }
  for (const auto& [k, v] : p->items()) {
    (void)v;
    if (k != "spheres" && k != "gripper" && k != "side_tip") {
      return makeError(
          ErrorCode::InvalidArgument,
          "config: perception." + k + " is not a pipeline (known: spheres, gripper, side_tip)");
    }
  }
  return {};
}

/// The perception section as read: which pipelines are wanted and their settings (the cameras and
/// stages are checked against the workstation when the session builds them).
struct PerceptionSettings {
  bool spheres_enabled = true;
  SphereMapConfig spheres;
  bool gripper_enabled = true;
  GripperPipelineConfig gripper;
  bool side_tip_enabled = true;
  SideTipPipelineConfig side_tip;
};

Expected<PerceptionSettings> readPerceptionSettings(const nlohmann::json& config) {
  if (Status s = unknownParts(config); !s) {
    return s;
  }
  PerceptionSettings ps;
  {
    SphereMapConfig& sc = ps.spheres;
    if (Status s = readPart(config, "spheres",
                            {flag("enabled", ps.spheres_enabled), text("camera", sc.camera),
                             text("stage", sc.stage), number("diameter_um", sc.diameter_um, 0, 1e4),
                             number("radius_px", sc.radius_px, 0, 1e3)});
        !s) {
      return s;
    }
  }
  {
    GripperPipelineConfig& gc = ps.gripper;
    vision::GripperTopParams& d = gc.search.detector;
    if (Status s = readPart(
            config, "gripper",
            {flag("enabled", ps.gripper_enabled), text("camera", gc.camera),
             text("stage", gc.stage), number("min_jaw_width_px", d.min_jaw_width_px, 1, 1e3),
             number("min_opening_px", d.min_opening_px, 1, 1e4),
             number("max_opening_px", d.max_opening_px, 2, 1e4)});
        !s) {
      return s;
    }
  }
  {
    std::string border = "any";
    SideTipPipelineConfig& tc = ps.side_tip;
    if (Status s = readPart(config, "side_tip",
                            {flag("enabled", ps.side_tip_enabled), text("camera", tc.camera),
                             text("stage", tc.stage), flag("automatic", tc.search_automatically),
                             text("border", border)});
        !s) {
      return s;
    }
    const std::map<std::string, vision::ImageBorder> borders = {
        {"any", vision::ImageBorder::Any},
        {"left", vision::ImageBorder::Left},
        {"right", vision::ImageBorder::Right},
        {"top", vision::ImageBorder::Top},
        {"bottom", vision::ImageBorder::Bottom}};
    auto b = borders.find(border);
    if (b == borders.end()) {
      return makeError(ErrorCode::InvalidArgument,
                       "config: perception.side_tip.border=\"" + border +
                           "\": expected any, left, right, top or bottom");
    }
    tc.search.border = b->second;
  }
  return ps;
}

}  // namespace

Status checkPerceptionSection(const nlohmann::json& config) {
  auto ps = readPerceptionSettings(config);
  return ps ? Status{} : ps.error();
}

Expected<std::shared_ptr<Perception>> Session::buildPerception() {
  auto settings = readPerceptionSettings(m_config);
  if (!settings) {
    return settings.error();
  }
  PerceptionSettings& ps = *settings;
  auto hasCamera = [this](const std::string& role) {
    auto c = m_devices.cameras.find(role);
    return c != m_devices.cameras.end() && c->second != nullptr;
  };
  auto hasStage = [this](const std::string& role) {
    auto s = m_devices.stages.find(role);
    return s != m_devices.stages.end() && s->second != nullptr;
  };
  std::vector<CompositePerception::Part> parts;

  // The probe tip in its camera, when the workstation has both (the servo's feature).
  if (m_options.track_probe && hasCamera(m_probe_camera) && hasStage(m_probe_stage)) {
    ProbeTipPipelineConfig pc;
    pc.camera = m_probe_camera;
    pc.stage = m_probe_stage;
    // The top cameras look through the zoom microscope (the side camera has its own optics): the
    // tracker follows the image through a zoom change. Read on the engine thread, as the engine
    // reads it for the snapshot's optics.
    if (std::shared_ptr<ZoomFocus> zf = m_devices.zoomFocus; zf && m_probe_camera != "side") {
      pc.zoom = [zf]() -> std::optional<double> {
        if (!zf->isActive()) {
          return std::nullopt;
        }
        auto z = zf->zoom();
        return z ? std::optional<double>(*z) : std::nullopt;
      };
    }
    m_probe_tip = std::make_shared<ProbeTipPipeline>(pc);
    parts.push_back({"probe_tip", m_probe_tip});
  }

  // The sphere map of a top camera.
  if (ps.spheres_enabled && hasCamera(ps.spheres.camera)) {
    auto map = SphereMap::create(ps.spheres);
    if (!map) {
      return map.error();
    }
    m_sphere_map = std::move(*map);
    parts.push_back({"spheres", m_sphere_map});
  }

  // The gripper opening, when the workstation has the gripper stage and its camera.
  if (ps.gripper_enabled && hasCamera(ps.gripper.camera) && hasStage(ps.gripper.stage)) {
    auto g = GripperPipeline::create(ps.gripper);
    if (!g) {
      return g.error().withContext("config: perception.gripper");
    }
    m_gripper = std::move(*g);
    parts.push_back({"gripper", m_gripper});
  }

  // The probe tip in the side camera.
  if (ps.side_tip_enabled && hasCamera(ps.side_tip.camera) && hasStage(ps.side_tip.stage)) {
    auto t = SideTipPipeline::create(ps.side_tip);
    if (!t) {
      return t.error().withContext("config: perception.side_tip");
    }
    m_side_tip = std::move(*t);
    parts.push_back({"side_tip", m_side_tip});
  }

  if (parts.empty()) {
    return std::shared_ptr<Perception>();
  }
  auto composite = CompositePerception::create(std::move(parts));
  if (!composite) {
    return composite.error();
  }
  m_perception = std::move(*composite);
  return std::shared_ptr<Perception>(m_perception);
}

}  // namespace umanip
