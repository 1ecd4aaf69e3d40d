// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/experiments/SimBench.h"

#include <algorithm>
#include <cmath>

#include "app/experiments/ServoExperiments.h"
#include "app/workstation/WorkstationFactory.h"

namespace umanip {

int probeRoiHalfPx(double zoom) {
  return static_cast<int>(std::max(46.0, 24.0 * zoom));
}

std::optional<PointPx> SimBench::truthTipPx(const std::string& camera) const {
  auto p = world->probeTipApex(camera);
  if (!p) {
    return std::nullopt;
  }
  return PointPx{p->u_px, p->v_px};
}

Status SimBench::advanceTo(Timestamp t) {
  if (Status s = clock->set(t); !s) {
    return s;
  }
  return session->devices().advanceTo(clock->now());
}

std::function<Status(sim::SimWorld&)> probeAtViewCentre(double zoom, double clear_px,
                                                        bool clear_scene) {
  return [zoom, clear_px, clear_scene](sim::SimWorld& w) -> Status {
    if (clear_scene) {
      w.setSpheres({});
      w.clearDust();
    }
    const sim::CameraTruth cam = w.cameraTruth("fine");
    auto placed =
        placeProbeTipClear(w, {0.5 * (cam.width - 1), 0.5 * (cam.height - 1)}, clear_px, {}, zoom);
    return placed ? Status() : placed.error();
  };
}

Expected<SimBench> openSimBench(const nlohmann::json& config, std::uint64_t seed,
                                const SimBenchOptions& opt) {
  nlohmann::json cfg = config;
  cfg.merge_patch(opt.config_patch);
  if (cfg.value("/workstation/backend"_json_pointer, std::string("sim")) != "sim") {
    return makeError(ErrorCode::InvalidArgument,
                     "experiments run on the simulated workstation: workstation.backend must be "
                     "\"sim\" (use micromanip-cli check or the window for a lab)");
  }
  if (opt.zoom) {
    cfg["sim"]["zoom_focus"]["zoom"] = *opt.zoom;
  }
  SimBench b;
  b.clock = std::make_shared<ManualClock>();
  auto built = buildWorkstation(cfg, seed, b.clock);
  if (!built) {
    return built.error();
  }
  b.world = built->world;
  sim::SimWorld& w = *b.world;
  Workstation& ws = built->devices;
  if (opt.only_tick_camera) {
    for (auto& [role, cam] : ws.cameras) {
      const bool keep =
          role == "fine" || std::find(opt.also_streaming.begin(), opt.also_streaming.end(), role) !=
                                opt.also_streaming.end();
      if (!keep && cam->isStreaming()) {
        (void)cam->stopStream();
      }
    }
  }
  if (opt.probe_tip_px) {
    const sim::CameraTruth cam = w.cameraTruth("fine");
    auto p = w.worldAtPixel("fine", opt.probe_tip_px->u_px, opt.probe_tip_px->v_px, cam.focus_z_um);
    if (!p) {
      return makeError(ErrorCode::Internal, "bench: no world point under the fine camera's pixel");
    }
    if (Status s = w.placeProbeTipUm(*p); !s) {
      return s.withContext("bench: placing the probe tip");
    }
  }
  if (opt.scene) {
    if (Status s = opt.scene(w); !s) {
      return s;
    }
  }
  // Frames exposed before the scene was set are still in flight: let them be delivered (and
  // dropped by the mailbox) before the session sees a frame.
  {
    const double fps = ws.cameras.count("fine") ? ws.cameras.at("fine")->frameRateHz() : 30.0;
    (void)b.clock->advance(fromSeconds(3.0 / fps));
    if (Status s = ws.advanceTo(b.clock->now()); !s) {
      return s;
    }
    for (auto& [role, cam] : ws.cameras) {
      (void)cam->latestFrame();
    }
  }
  SessionOptions so;
  so.pacing = SessionOptions::Pacing::Lockstep;
  so.record_folder = opt.run;
  so.record = SessionOptions::Record::None;
  so.store = opt.store_dir ? SessionOptions::Store::Directory : SessionOptions::Store::None;
  so.store_dir = opt.store_dir.value_or(std::filesystem::path());
  if (opt.extra_truth) {
    std::shared_ptr<const sim::SimWorld> world = b.world;
    auto extra = opt.extra_truth;
    so.extra_sample = [world, extra](const Snapshot& snap) { return extra(snap, *world); };
  }
  so.safety = opt.safety;
  so.program = "micromanip-cli";
  auto session = Session::open(cfg, std::move(ws), so);
  if (!session) {
    return session.error();
  }
  b.session = std::move(*session);
  if (opt.find_probe_tip) {
    if (Status s = b.session->waitForFeature("probe_tip", 5.0); !s) {
      return s;
    }
  }
  return b;
}

}  // namespace umanip
