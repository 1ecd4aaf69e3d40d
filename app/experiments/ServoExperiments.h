// SPDX-License-Identifier: GPL-3.0-or-later
// The visual-servoing experiments of thesis 5.1.1 (servo-step: table 5.1, servo-track: table 5.2)
// on a SimBench: the probe tip placed in free space in the fine view (the scene), a Session that
// finds it by searching its images and measures the image Jacobian by its bootstrap of small
// moves, then the servo or trajectory task of the session's task factory. Errors are measured
// against the simulator's ground truth (the true visible tip), sampled every 1 ms between the
// engine's ticks, never against the tracker.
#pragma once

#include <optional>
#include <vector>

#include <Eigen/Core>

#include "app/experiments/Experiment.h"
#include "app/experiments/SimBench.h"

namespace umanip {

/// Places the probe tip in focus at the fine-view pixel nearest `want_px` whose surroundings are
/// free: no sphere closer than clear_px (plus its radius) to it or to any of the path's points
/// (offsets from it), and two tracking windows from the image border. The servo experiments of
/// 5.1.1 move the probe in free space; a sphere touching the tip's end changes its silhouette.
/// clear_px = 0: exactly at want_px. Returns the pixel used; InvalidArgument when none is free.
Expected<PointPx> placeProbeTipClear(sim::SimWorld& world, PointPx want_px, double clear_px,
                                     const std::vector<PointPx>& path_px, double zoom);

/// The true image-to-stage Jacobian of the fine camera and the probe stage at the tip now (finite
/// differences of the simulator's projection; the stage moves the tip rigidly): for the
/// experiments' bounds and scores, never for the loop.
ImageJacobian trueProbeJacobian(const sim::SimWorld& world, const std::string& camera = "fine");

/// The reading of thesis 5.1.1 kept by identify-plant (resources/configs/SOURCES.md): the thesis's
/// servo image had pixels of 4.26 of our fine pixels (16.5 um at 1x, 4.1 um at 4x: the 1x settling
/// time of table 5.1 sets it, and it makes the thesis's "subpixel" accuracy 0.6 px at 1x and 0.3 px
/// at 4x), and its settling time is to 5 % of the 50 px step (2.5 of its pixels). servo-step takes
/// them as --set servo_px=4.26 --set band_px=2.5.
struct ThesisServoReading {
  static constexpr double servo_px = 4.26;
  static constexpr double band_px = 2.5;
  static constexpr double step_px = 50.0;  ///< table 5.1
};

/// servo-step's parameters and run (identify-plant runs it on candidate plants).
std::vector<ParamSpec> servoStepParams();
Expected<ExperimentOutcome> runServoStepExperiment(ExperimentContext& ctx);

void registerServoExperiments(ExperimentRegistry& registry);
/// identify-plant (IdentifyExperiment.cpp); registered with the servo experiments.
void registerIdentifyExperiment(ExperimentRegistry& registry);

}  // namespace umanip
