// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/engine/SafetySupervisor.h"

#include <cmath>

#include "devices/api/Checks.h"

namespace umanip {

Status checkSafetyConfig(const SafetyConfig& c) {
  constexpr std::string_view who = "safety";
  for (const auto& [stage, axes] : c.soft_limits) {
    for (std::size_t i = 0; i < axes.size(); ++i) {
      if (!(axes[i].min_um < axes[i].max_um)) {
        return makeError(ErrorCode::InvalidArgument,
                         "safety: soft_limits." + stage + "[" + std::to_string(i) +
                             "] min_um=" + formatNumber(axes[i].min_um) +
                             " is not below max_um=" + formatNumber(axes[i].max_um));
      }
    }
  }
  for (const auto& [stage, v] : c.velocity_limits_um_s) {
    for (double x : v) {
      if (Status s = checkPositive(who, "velocity_limits_um_s." + stage, x); !s) {
        return s;
      }
    }
  }
  for (const auto& [sensor, f] : c.force) {
    if (Status s = checkPositive(who, "force." + sensor + ".stop_uN", f.stop_uN); !s) {
      return s;
    }
    if (Status s = checkInRange(who, "force." + sensor + ".warn_uN", f.warn_uN, 0.0, f.stop_uN);
        !s) {
      return s;
    }
    if (Status s = checkInRange(who, "force." + sensor + ".retract_um", f.retract_um, 0.0, 1e4);
        !s) {
      return s;
    }
  }
  if (Status s = checkPositive(who, "stale_frame_s", c.stale_frame_s); !s) {
    return s;
  }
  if (Status s = checkPositive(who, "stale_sensor_s", c.stale_sensor_s); !s) {
    return s;
  }
  return checkInRange(who, "warn_velocity_scale", c.warn_velocity_scale, 0.0, 1.0);
}

void SafetySupervisor::addStage(const std::string& label, const std::vector<AxisInfo>& axes) {
  auto sit = m_config.soft_limits.find(label);
  std::vector<AxisLimitsUm> soft;
  std::vector<double> vel;
  for (std::size_t i = 0; i < axes.size(); ++i) {
    AxisLimitsUm l{axes[i].min_um, axes[i].max_um};
    if (sit != m_config.soft_limits.end() && i < sit->second.size()) {
      // Soft limits lie inside the hardware range.
      l.min_um = std::max(l.min_um, sit->second[i].min_um);
      l.max_um = std::min(l.max_um, sit->second[i].max_um);
    }
    soft.push_back(l);
    double v = axes[i].max_velocity_um_s;
    auto vit = m_config.velocity_limits_um_s.find(label);
    if (vit != m_config.velocity_limits_um_s.end() && i < vit->second.size()) {
      v = std::min(v, vit->second[i]);
    }
    vel.push_back(v);
  }
  m_soft[label] = std::move(soft);
  m_velocity[label] = std::move(vel);
}

Status SafetySupervisor::checkTarget(const std::string& stage,
                                     const std::vector<double>& target_um) const {
  auto it = m_soft.find(stage);
  if (it == m_soft.end()) {
    return makeError(ErrorCode::SafetyStop, "safety: unknown stage '" + stage + "'");
  }
  for (std::size_t i = 0; i < target_um.size() && i < it->second.size(); ++i) {
    const auto& l = it->second[i];
    if (!std::isfinite(target_um[i]) || target_um[i] < l.min_um || target_um[i] > l.max_um) {
      return makeError(ErrorCode::SafetyStop,
                       "safety: stage '" + stage + "' axis " + std::to_string(i) + " target_um=" +
                           formatNumber(target_um[i]) + " is outside the soft limits [" +
                           formatNumber(l.min_um) + ", " + formatNumber(l.max_um) + "]");
    }
  }
  return {};
}

void SafetySupervisor::trip(TripKind kind, std::string reason, nlohmann::json details,
                            SafetyActions& actions) {
  ++m_trips;
  Trip t{kind, std::move(reason), std::move(details)};
  if (!latched()) {
    m_latch = t;
  }
  actions.stop_all = true;
  actions.trips.push_back(std::move(t));
}

std::vector<StageCommand> SafetySupervisor::filter(
    const std::vector<StageCommand>& commands,
    const std::map<std::string, std::vector<double>>& positions_um, double period_s,
    SafetyActions& actions) {
  std::vector<StageCommand> allowed;
  if (latched()) {
    return allowed;
  }
  for (const auto& c : commands) {
    if (c.kind == StageCommand::Kind::Halt) {
      allowed.push_back(c);
      continue;
    }
    if (c.kind == StageCommand::Kind::MoveAbsolute) {
      if (Status s = checkTarget(c.stage, c.values); !s) {
        actions.warnings.push_back({0.0, "soft_limit_refused", s.message(), {{"stage", c.stage}}});
        continue;
      }
      allowed.push_back(c);
      continue;
    }
    auto vit = m_velocity.find(c.stage);
    auto sit = m_soft.find(c.stage);
    auto pit = positions_um.find(c.stage);
    if (vit == m_velocity.end() || sit == m_soft.end()) {
      trip(TripKind::VelocityLimit, "velocity command for unknown stage '" + c.stage + "'", {},
           actions);
      return {};
    }
    double norm = 0.0;
    for (std::size_t i = 0; i < c.values.size(); ++i) {
      const double v = c.values[i];
      const double lim = i < vit->second.size() ? vit->second[i] : 0.0;
      if (!std::isfinite(v) || std::abs(v) > lim * (1.0 + 1e-9)) {
        trip(TripKind::VelocityLimit,
             "stage '" + c.stage + "' axis " + std::to_string(i) + " v_um_s=" + formatNumber(v) +
                 " exceeds the limit " + formatNumber(lim),
             {{"stage", c.stage}, {"axis", i}, {"v_um_s", v}, {"limit_um_s", lim}}, actions);
        return {};
      }
      if (pit != positions_um.end() && i < pit->second.size() && i < sit->second.size()) {
        // Where this command takes the axis by the next tick (two periods: the command may run
        // one period longer if the next tick is late).
        const double next = pit->second[i] + v * 2.0 * period_s;
        const auto& l = sit->second[i];
        if ((next < l.min_um && v < 0.0) || (next > l.max_um && v > 0.0)) {
          trip(TripKind::SoftLimit,
               "stage '" + c.stage + "' axis " + std::to_string(i) +
                   " would leave the soft limits [" + formatNumber(l.min_um) + ", " +
                   formatNumber(l.max_um) + "] (at " + formatNumber(pit->second[i]) +
                   " um, v_um_s=" + formatNumber(v) + ")",
               {{"stage", c.stage}, {"axis", i}, {"position_um", pit->second[i]}, {"v_um_s", v}},
               actions);
          return {};
        }
      }
      norm += v * v;
    }
    if (norm > 0.0) {
      std::vector<double> dir(c.values.size());
      for (std::size_t i = 0; i < dir.size(); ++i) {
        dir[i] = c.values[i] / std::sqrt(norm);
      }
      m_last_motion_dir[c.stage] = std::move(dir);
    }
    allowed.push_back(c);
  }
  return allowed;
}

void SafetySupervisor::observeForces(const std::map<std::string, std::vector<ForceSample>>& samples,
                                     const std::map<std::string, double>& sample_age_s,
                                     const std::map<std::string, std::vector<double>>& positions_um,
                                     bool motion_expected, double t_s, SafetyActions& actions) {
  bool warning = false;
  for (const auto& [sensor, lim] : m_config.force) {
    auto sit = samples.find(sensor);
    double peak = 0.0;
    if (sit != samples.end()) {
      for (const auto& s : sit->second) {
        const double f =
            s.saturated ? std::max(std::abs(s.force_uN), lim.stop_uN) : std::abs(s.force_uN);
        peak = std::max(peak, std::isfinite(f) ? f : lim.stop_uN);
      }
    }
    if (peak >= lim.stop_uN && !latched()) {
      trip(TripKind::ForceStop,
           "force sensor '" + sensor + "' read " + formatNumber(peak) +
               " uN, at or above the stop "
               "threshold " +
               formatNumber(lim.stop_uN) + " uN",
           {{"sensor", sensor}, {"force_uN", peak}, {"stop_uN", lim.stop_uN}}, actions);
      // Halt (decelerating) instead of the abrupt stop, then back off along the approach.
      actions.stop_all = false;
      for (const auto& [st, pos] : positions_um) {
        actions.halt_stages.push_back(st);
      }
      auto pit = positions_um.find(lim.stage);
      auto dit = m_last_motion_dir.find(lim.stage);
      if (pit != positions_um.end() && dit != m_last_motion_dir.end() && lim.retract_um > 0.0) {
        std::vector<double> target = pit->second;
        for (std::size_t i = 0; i < target.size() && i < dit->second.size(); ++i) {
          target[i] -= dit->second[i] * lim.retract_um;
        }
        if (checkTarget(lim.stage, target)) {
          actions.retract_to_um.emplace_back(lim.stage, std::move(target));
        }
      }
      continue;
    }
    if (peak >= lim.warn_uN && lim.warn_uN > 0.0) {
      warning = true;
      if (!m_force_warning) {
        actions.warnings.push_back({t_s,
                                    "force_warning",
                                    "force sensor '" + sensor + "' read " + formatNumber(peak) +
                                        " uN, above the warn threshold " +
                                        formatNumber(lim.warn_uN),
                                    {{"sensor", sensor}, {"force_uN", peak}}});
      }
    }
    auto ait = sample_age_s.find(sensor);
    if (motion_expected && !latched() && ait != sample_age_s.end() &&
        ait->second > m_config.stale_sensor_s) {
      trip(TripKind::StaleSensor,
           "force sensor '" + sensor + "' sent no sample for " + formatNumber(ait->second) +
               " s (limit " + formatNumber(m_config.stale_sensor_s) + " s)",
           {{"sensor", sensor}, {"age_s", ait->second}}, actions);
    }
  }
  m_force_warning = warning;
}

void SafetySupervisor::observeFrames(const std::map<std::string, double>& frame_age_s,
                                     bool motion_expected, SafetyActions& actions) {
  if (!motion_expected || latched()) {
    return;
  }
  for (const auto& cam : m_config.watched_cameras) {
    auto it = frame_age_s.find(cam);
    if (it != frame_age_s.end() && it->second > m_config.stale_frame_s) {
      trip(TripKind::StaleFrame,
           "camera '" + cam + "' delivered no frame for " + formatNumber(it->second) +
               " s (limit " + formatNumber(m_config.stale_frame_s) + " s)",
           {{"camera", cam}, {"age_s", it->second}}, actions);
      return;
    }
  }
}

void SafetySupervisor::reset() {
  m_latch = Trip{};
  m_force_warning = false;
}

}  // namespace umanip
