// SPDX-License-Identifier: GPL-3.0-or-later
// `push-pattern` (thesis 3.3, 5.1.2): spheres scattered in the fine view pushed into a pattern by
// the session's "pattern" task, scored against the simulator's truth. The scene set-up is shared
// with the window's test (the same scene, clicked by hand there).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "app/experiments/Experiment.h"
#include "core/perception/Perception.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

struct PatternSceneOptions {
  std::string pattern = "line3";  ///< line3 | square4 | circle8 | grid9
  double sphere_um = 70.0;
  double spacing_um = 0.0;  ///< between neighbouring targets; 0: two diameters
  int spares = 2;           ///< spheres beyond the targets' count
  double zoom = 2.0;
  std::uint64_t seed = 1;
  /// The probe tip starts this far above the spheres' equator (the z movement brings it down);
  /// 0: at the equator (in the fine camera's focus).
  double start_lift_um = 0.0;
  /// Spheres beyond the fine view (a diameter clear of its edge) but in the coarse view: only the
  /// coarse view can map them.
  int outside = 0;
};

/// The targets in the sample plane (world um) and their fine-camera image points.
struct PatternScene {
  std::vector<Eigen::Vector2d> targets_w;
  std::vector<PointPx> targets_px;
  double z_c_um = 35.0;  ///< sphere centres' height
  double um_per_px = 0.0;
};

/// The target offsets (um) of a named pattern round its centre; an error names an unknown name.
Expected<std::vector<Eigen::Vector2d>> patternOffsetsUm(const std::string& pattern,
                                                        double spacing_um);

/// On the world (before the session opens): the probe tip in focus at the fine view's centre, no
/// dust, the pattern's targets ahead of the tip, targets + spares spheres scattered (seeded) in
/// the view round them, clear of the probe, the targets and each other. `scene` receives the
/// targets.
Status setUpPatternScene(sim::SimWorld& world, const PatternSceneOptions& options,
                         PatternScene& scene);

void registerPatternExperiment(ExperimentRegistry& registry);

}  // namespace umanip
