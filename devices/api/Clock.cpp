// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/api/Clock.h"

#include <cmath>
#include <string>

namespace umanip {

Duration fromSeconds(double t_s) noexcept {
  return Duration{static_cast<std::int64_t>(std::llround(t_s * 1e9))};
}

Status ManualClock::advance(Duration d) {
  if (d.count() < 0) {
    return makeError(ErrorCode::InvalidArgument,
                     "ManualClock::advance: d=" + std::to_string(d.count()) + " ns is negative");
  }
  m_ns.fetch_add(d.count(), std::memory_order_acq_rel);
  return {};
}

Status ManualClock::advanceSeconds(double dt_s) {
  if (!std::isfinite(dt_s) || dt_s < 0.0) {
    return makeError(ErrorCode::InvalidArgument,
                     "ManualClock::advanceSeconds: dt_s=" + std::to_string(dt_s) +
                         " is not a finite non-negative number");
  }
  return advance(fromSeconds(dt_s));
}

Status ManualClock::set(Timestamp t) {
  std::int64_t cur = m_ns.load(std::memory_order_acquire);
  if (t.count() < cur) {
    return makeError(ErrorCode::InvalidArgument,
                     "ManualClock::set: t=" + std::to_string(t.count()) +
                         " ns is before now=" + std::to_string(cur) + " ns");
  }
  m_ns.store(t.count(), std::memory_order_release);
  return {};
}

}  // namespace umanip
