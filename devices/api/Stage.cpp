// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/api/Stage.h"

#include <cmath>

#include "devices/api/Checks.h"

namespace umanip {

int Stage::axisIndex(std::string_view name) const noexcept {
  const auto& a = axes();
  for (std::size_t i = 0; i < a.size(); ++i) {
    if (a[i].name == name) {
      return static_cast<int>(i);
    }
  }
  return -1;
}

Status Stage::checkTarget(std::string_view op, std::span<const double> target_um) const {
  const auto& a = axes();
  if (target_um.size() != a.size()) {
    return makeError(ErrorCode::InvalidArgument, describe() + ": " + std::string(op) + " got " +
                                                     std::to_string(target_um.size()) +
                                                     " values for " + std::to_string(a.size()) +
                                                     " axes");
  }
  for (std::size_t i = 0; i < a.size(); ++i) {
    std::string field = a[i].name + (a[i].rotary ? "_deg" : "_um");
    if (Status s = checkInRange(describe() + ": " + std::string(op), field, target_um[i],
                                a[i].min_um, a[i].max_um);
        !s) {
      return s;
    }
  }
  return {};
}

Status Stage::moveAbsoluteUm(std::span<const double> target_um) {
  if (Status s = requireActive("moveAbsoluteUm"); !s) {
    return s;
  }
  if (Status s = checkTarget("moveAbsoluteUm", target_um); !s) {
    return s;
  }
  return doMoveAbsoluteUm(target_um);
}

Status Stage::moveAxisAbsoluteUm(std::size_t axis, double target_um) {
  if (Status s = requireActive("moveAxisAbsoluteUm"); !s) {
    return s;
  }
  if (axis >= axisCount()) {
    return makeError(ErrorCode::InvalidArgument,
                     describe() + ": axis index " + std::to_string(axis) + " does not exist");
  }
  auto target = targetUm();
  if (!target) {
    return target.status();
  }
  std::vector<double> t = *target;
  t[axis] = target_um;
  if (Status s = checkTarget("moveAxisAbsoluteUm", t); !s) {
    return s;
  }
  return doMoveAbsoluteUm(t);
}

Status Stage::moveRelativeUm(std::span<const double> delta_um) {
  if (Status s = requireActive("moveRelativeUm"); !s) {
    return s;
  }
  if (delta_um.size() != axisCount()) {
    return makeError(ErrorCode::InvalidArgument,
                     describe() + ": moveRelativeUm got " + std::to_string(delta_um.size()) +
                         " values for " + std::to_string(axisCount()) + " axes");
  }
  auto target = targetUm();
  if (!target) {
    return target.status();
  }
  std::vector<double> t = *target;
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (Status s = checkFinite(describe(), "delta_um", delta_um[i]); !s) {
      return s;
    }
    t[i] += delta_um[i];
  }
  if (Status s = checkTarget("moveRelativeUm", t); !s) {
    return s;
  }
  return doMoveAbsoluteUm(t);
}

Status Stage::setVelocityUmS(std::span<const double> v_um_s) {
  if (Status s = requireActive("setVelocityUmS"); !s) {
    return s;
  }
  const auto& a = axes();
  if (v_um_s.size() != a.size()) {
    return makeError(ErrorCode::InvalidArgument,
                     describe() + ": setVelocityUmS got " + std::to_string(v_um_s.size()) +
                         " values for " + std::to_string(a.size()) + " axes");
  }
  for (std::size_t i = 0; i < a.size(); ++i) {
    if (Status s = checkInRange(describe() + ": setVelocityUmS", "v_" + a[i].name, v_um_s[i],
                                -a[i].max_velocity_um_s, a[i].max_velocity_um_s);
        !s) {
      return s;
    }
  }
  return doSetVelocityUmS(v_um_s);
}

Status Stage::stop() {
  if (state() != LifecycleState::Active) {
    return {};  // nothing can be moving
  }
  return doStop();
}

Status Stage::halt() {
  if (state() != LifecycleState::Active) {
    return {};
  }
  return doHalt();
}

Status Stage::reference() {
  if (Status s = requireActive("reference"); !s) {
    return s;
  }
  return doReference();
}

}  // namespace umanip
