// SPDX-License-Identifier: GPL-3.0-or-later
// The list of experiments this build knows. Each experiment lives in its own file and exposes a
// register function; add yours here.
#include "app/cli/AutofocusExperiment.h"
#include "app/cli/CalibrationExperiment.h"
#include "app/cli/EmbryoExperiment.h"
#include "app/cli/Experiment.h"
#include "app/cli/OnlineCalibrationExperiment.h"
#include "app/cli/PushExperiment.h"
#include "app/cli/ServoExperiments.h"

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
}

}  // namespace umanip
