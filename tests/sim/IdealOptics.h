// SPDX-License-Identifier: GPL-3.0-or-later
// The bench's optical error sources of issue 11 (uneven light, flicker, field curvature,
// fixed-pattern noise, bead spread, drifting dust) switched off in a sim config, for tests whose
// tolerances are derived from shot and read noise alone (a detector's accuracy against the truth).
// With them on (the shipped default) those detectors lose accuracy: sphere recall falls to 0.91
// at some zooms, the side tip's noise-free error doubles, a glass grid's bias passes 0.05 px
// (resources/configs/SOURCES.md).
#pragma once

#include <nlohmann/json.hpp>

namespace umanip::testing {

inline nlohmann::json withIdealOptics(nlohmann::json sim) {
  for (const char* cam : {"fine", "coarse", "side"}) {
    sim["cameras"][cam]["illumination_tilt"] = {0.0, 0.0};
    sim["cameras"][cam]["prnu_fraction"] = 0.0;
    sim["cameras"][cam]["dsnu_dn"] = 0.0;
  }
  sim["optics"]["flicker_fraction"] = 0.0;
  sim["optics"]["field_curvature_um_per_mm2"] = 0.0;
  sim["scene"]["dust_drift_um_s"] = 0.0;
  sim["scene"]["sphere_diameter_sd_um"] = 0.0;
  return sim;
}

// The stages' mechanics of issue 11 (backlash, lead-screw error, axis skew, vibration, the tools'
// thermal drift) switched off, for tests that score a detector or a solver against the truth with
// a tolerance derived from pixel noise alone: with them on, the tool is not where its encoders say
// by up to a micrometre, which is the product's problem to correct (the servo, push and fusion do),
// not the detector's. Each source is tested on its own in tests/unit/sim/SimMechanicsTest.cpp.
inline nlohmann::json withIdealMechanics(nlohmann::json sim) {
  auto& d = sim["stage_defaults"];
  d["backlash_um"] = 0.0;
  d["leadscrew_error_um"] = 0.0;
  d["axis_skew_urad"] = {0.0, 0.0, 0.0};
  d["vibration_um"] = 0.0;
  for (const char* st : {"probe", "gripper", "sample"}) {
    sim["stages"][st]["tool_drift_um_per_min"] = {0.0, 0.0, 0.0};
  }
  return sim;
}

}  // namespace umanip::testing
