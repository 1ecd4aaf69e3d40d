// SPDX-License-Identifier: GPL-3.0-or-later
// An experiment's bench: the simulated workstation built by the one factory, the scene set up
// through the simulator (where the probe stands, which spheres lie on the glass: what an operator
// arranges before starting), then a Session opened on the devices alone (lockstep, no calibration
// store: a run must not depend on the user's history) that finds the probe tip by searching its
// images. The simulator's world stays beside the session for the score only: the loop never sees
// it (DESIGN.md "The truth firewall").
#pragma once

#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>

#include <nlohmann/json.hpp>

#include "app/session/Session.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

struct SimBenchOptions {
  /// The zoom drive's position at start (the workstation is built there: no motor wait).
  std::optional<double> zoom;
  /// Where the probe tip starts, in fine-camera pixels, in focus (the world point the fine camera
  /// sees there at the focal plane's height). nullopt: where the config puts it.
  std::optional<PointPx> probe_tip_px;
  /// Scene set-up on the world before the session opens (spheres, glass, the embryo).
  std::function<Status(sim::SimWorld&)> scene;
  /// Only the tick camera streams (the others only cost rendering), and those named here.
  bool only_tick_camera = false;
  std::vector<std::string> also_streaming;
  /// Wait for the probe-tip pipeline to find the tip (its image search) before returning.
  bool find_probe_tip = true;
  RunFolder* run = nullptr;  ///< the experiment's run folder (the session records into it)
  /// Extra numbers for samples.csv from the simulator's truth, after every tick (the scores'
  /// time series).
  std::function<std::map<std::string, double>(const Snapshot&, const sim::SimWorld&)> extra_truth;
  std::optional<SafetyConfig> safety;
  /// A calibration store for the session (tests of the store); none by default.
  std::optional<std::filesystem::path> store_dir;
  nlohmann::json config_patch = nlohmann::json::object();  ///< merged over the config first
};

struct SimBench {
  std::shared_ptr<ManualClock> clock;
  std::shared_ptr<sim::SimWorld> world;  ///< the truth: scene and score only
  std::unique_ptr<Session> session;

  Engine& engine() { return session->engine(); }
  /// The true visible tip in a camera (SimWorld::probeTipApex), unbounded by the image.
  std::optional<PointPx> truthTipPx(const std::string& camera = "fine") const;
  /// Advances the clock and the simulator to t between engine ticks (finer truth sampling).
  Status advanceTo(Timestamp t);
};

/// A scene for SimBenchOptions::scene: the probe tip in focus at the fine view's centre, or the
/// nearest point there whose surroundings are clear of spheres by clear_px (0: exactly there), with
/// the spheres and dust removed first when clear_scene.
std::function<Status(sim::SimWorld&)> probeAtViewCentre(double zoom, double clear_px,
                                                        bool clear_scene);

Expected<SimBench> openSimBench(const nlohmann::json& config, std::uint64_t seed,
                                const SimBenchOptions& options);

/// Half-size of the probe-tip tracking window at a zoom (for experiments' view margins).
int probeRoiHalfPx(double zoom);

}  // namespace umanip
