// SPDX-License-Identifier: GPL-3.0-or-later
// Experiment "online-calibration" (thesis 5.2.2): the sample stage moves a microsphere on a circle
// under the fine camera, its centre is detected in every frame (core/vision), and the pairs
// (sample-stage encoders at the frame's exposure, detected centre) feed the online RLS projection
// estimator (core/estimation/OnlineCalibration.h) while the zoom is stepped from zoom_from to
// zoom_to at iteration change_at, forgetting faster while the zoom motor turns. Measured against
// the simulator's true magnification and rotation of each frame. --set mode=servo-during-zoom: a
// servo step of the probe while the zoom turns, the engine's online recalibration
// (app/session/OnlineRecalibration.h) against a fixed calibration.
#pragma once

#include "app/experiments/Experiment.h"

namespace umanip {

void registerOnlineCalibrationExperiment(ExperimentRegistry& registry);

}  // namespace umanip
