// SPDX-License-Identifier: GPL-3.0-or-later
// `push` (thesis 5.1.2): one microsphere pushed to an operator target in the fine view, round an
// obstacle sphere, with vision and force feedback (core/engine/PushTask), judged against the
// simulator's truth.
#pragma once

#include "app/experiments/Experiment.h"

namespace umanip {

void registerPushExperiment(ExperimentRegistry& registry);

}  // namespace umanip
