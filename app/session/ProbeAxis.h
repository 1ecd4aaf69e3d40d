// SPDX-License-Identifier: GPL-3.0-or-later
// The probe force sensor's sensing axis in the world (= probe stage) frame, from the workstation
// config: sim.force.probe.axis when given, else the probe's long axis from its azimuth and tilt
// (sim.probe.azimuth_deg, tilt_deg; the simulator's defaults 200 and 20 deg when absent), pointing
// from the probe's back toward its tip. This is the instrument's geometry, as a lab would measure
// it, not a value read from the simulator: the compression task pushes along its horizontal part.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace umanip {

inline std::vector<double> probeSensingAxis(const nlohmann::json& config) {
  const auto num = [&](const char* ptr, double def) {
    const auto p = nlohmann::json::json_pointer(ptr);
    return config.contains(p) && config.at(p).is_number() ? config.at(p).get<double>() : def;
  };
  const auto p = nlohmann::json::json_pointer("/sim/force/probe/axis");
  if (config.contains(p) && config.at(p).is_array() && config.at(p).size() == 3) {
    std::vector<double> a = config.at(p).get<std::vector<double>>();
    const double n = std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
    if (n > 1e-9) {
      for (double& x : a) {
        x /= n;
      }
      return a;
    }
  }
  constexpr double kDeg = M_PI / 180.0;
  const double az = num("/sim/probe/azimuth_deg", 200.0) * kDeg;
  const double tl = num("/sim/probe/tilt_deg", 20.0) * kDeg;
  return {-std::cos(az) * std::cos(tl), -std::sin(az) * std::cos(tl), -std::sin(tl)};
}

}  // namespace umanip
