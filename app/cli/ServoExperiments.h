// SPDX-License-Identifier: GPL-3.0-or-later
// The visual-servoing experiments of thesis 5.1.1 (servo-step: table 5.1, servo-track: table 5.2)
// on the simulated workstation in lockstep, and the rig they share with the sim tests: the
// simulator at a zoom, the probe tip placed in the fine view, the vision tracker as the engine's
// perception, the image-to-stage Jacobian, and the engine. Errors are measured against the
// simulator's ground truth (the true tip projected into the fine camera), never the tracker.
#pragma once

#include <memory>
#include <vector>

#include <nlohmann/json.hpp>

#include "app/cli/Experiment.h"
#include "core/engine/Engine.h"
#include "core/vision/Probe.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

struct ServoRig {
  std::shared_ptr<ManualClock> clock;
  sim::SimWorkstation sim;
  std::unique_ptr<Engine> engine;
  ImageJacobian jacobian;  ///< fine camera / probe stage, px per um
  double um_per_px = 0.0;  ///< object-space size of one fine-camera pixel
  int width_px = 0, height_px = 0;
  vision::ProbeTopParams tip_params;  ///< the top-view tip detector's, found from the first frame

  /// The true probe tip as the fine camera sees it (SimWorld::probeTipApex: the end of the
  /// silhouette, not the lower edge), unbounded by the image.
  std::optional<PointPx> truthTipPx() const;
};

struct ServoRigOptions {
  double zoom = 1.0;
  PointPx start_px;                ///< where the tip is placed in the fine image
  bool image_centre_start = true;  ///< ignore start_px and use the image centre
  /// The tip starts where no sphere comes closer than this (plus the sphere's radius): the nearest
  /// such point to the asked start, searched on growing rings. The servo experiments of 5.1.1 move
  /// the probe in free space; a sphere touching the tip's end changes its silhouette and biases
  /// the tracker's reference. 0: start exactly where asked.
  double clear_of_spheres_px = 30.0;
  /// Offsets from the start (image px) that must be clear too: the path the tip will travel.
  std::vector<PointPx> clear_path_px;
  EngineConfig engine;  ///< tick camera, safety; the Jacobian is filled in
  RunFolder* run = nullptr;
};

/// Builds and initializes the rig (devices active, zoom reached, tip placed and tracked).
Expected<std::unique_ptr<ServoRig>> makeServoRig(const nlohmann::json& config, std::uint64_t seed,
                                                 const ServoRigOptions& options);

/// Half-size of the probe-tip tracking window at a zoom (it must hold a stretch of the probe's
/// edges, so it grows with the magnification).
int probeRoiHalfPx(double zoom);

/// An error for a latched safety trip of the engine: HardwareFault for a device fault (exit 3),
/// SafetyStop otherwise (exit 4); Ok when nothing tripped.
Status safetyStatus(const Snapshot& s);

void registerServoExperiments(ExperimentRegistry& registry);

}  // namespace umanip
