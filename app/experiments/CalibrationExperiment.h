// SPDX-License-Identifier: GPL-3.0-or-later
// The optical calibration experiment of thesis 5.2.1 (tables 5.3-5.8) on the simulated
// workstation: `micromanip-cli run calibrate --set pattern=virtual|circles|squares --set zoom=Z`.
//  - virtual: the session's "calibrate" task (VirtualPatternTask) moves the probe over a grid in the
//    fine view and solves the weak-perspective model from (stage encoders, detected tip); the
//    engine then holds the calibrated image-to-stage Jacobian, and a short servo step with it
//    checks that it works.
//  - circles / squares: a lithographic glass on the sample, its features detected in one frame.
// Every recovered number is compared with the simulator's truth: M, kappa1, the angles (for a
// coplanar pattern against the nearer of the two tilt solutions, which weak perspective cannot
// tell apart), the reprojection error (5.1), and the error of the model's predictions at points it
// was not calibrated on.
#pragma once

#include "app/experiments/Experiment.h"

namespace umanip {

void registerCalibrationExperiment(ExperimentRegistry& registry);

}  // namespace umanip
