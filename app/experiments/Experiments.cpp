// SPDX-License-Identifier: GPL-3.0-or-later
// The list of experiments this build knows. Each experiment lives in its own file and exposes a
// register function; add yours here.
#include "app/experiments/AutofocusExperiment.h"
#include "app/experiments/CalibrationExperiment.h"
#include "app/experiments/EmbryoExperiment.h"
#include "app/experiments/Experiment.h"
#include "app/experiments/OnlineCalibrationExperiment.h"
#include "app/experiments/PatternExperiment.h"
#include "app/experiments/PushExperiment.h"
#include "app/experiments/ServoExperiments.h"

namespace umanip {

void registerDetectExperiment(ExperimentRegistry& registry);  // DetectExperiment.cpp

void registerExperiments(ExperimentRegistry& registry) {
  registerServoExperiments(registry);
  registerDetectExperiment(registry);
  registerAutofocusExperiment(registry);
  registerOnlineCalibrationExperiment(registry);
  registerCalibrationExperiment(registry);
  registerEmbryoExperiment(registry);
  registerPushExperiment(registry);
  registerPatternExperiment(registry);
}

}  // namespace umanip
