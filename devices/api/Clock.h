// SPDX-License-Identifier: GPL-3.0-or-later
// Time for the whole system. Everything that needs "now" asks a Clock, so that a headless run on
// the simulator can drive time by hand (lockstep, faster than real time, deterministic) and the
// GUI can run the same code against the steady clock.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>

#include "devices/api/Status.h"

namespace umanip {

/// Time since the clock's origin. Nanosecond integers: exact, ordered, no drift from summing.
using Duration = std::chrono::nanoseconds;
using Timestamp = std::chrono::nanoseconds;

constexpr double toSeconds(Duration d) noexcept {
  return static_cast<double>(d.count()) * 1e-9;
}
/// Seconds to a Duration, rounded to the nearest nanosecond.
Duration fromSeconds(double t_s) noexcept;

/// Thread safety: now() may be called from any thread.
class Clock {
 public:
  virtual ~Clock() = default;
  virtual Timestamp now() const noexcept = 0;
  /// True for clocks that only move when told (ManualClock): loops must not sleep on them.
  virtual bool isManual() const noexcept = 0;
  double nowSeconds() const noexcept { return toSeconds(now()); }
};

/// std::chrono::steady_clock, with its origin at construction.
class SteadyClock final : public Clock {
 public:
  SteadyClock() : m_origin(std::chrono::steady_clock::now()) {}
  Timestamp now() const noexcept override {
    return std::chrono::duration_cast<Duration>(std::chrono::steady_clock::now() - m_origin);
  }
  bool isManual() const noexcept override { return false; }

 private:
  std::chrono::steady_clock::time_point m_origin;
};

/// A clock that moves only when advanced: tests and lockstep simulation. Never goes back.
/// Thread safety: any thread may read; advance/set from one driving thread at a time.
class ManualClock final : public Clock {
 public:
  explicit ManualClock(Timestamp start = Timestamp{0}) : m_ns(start.count()) {}
  Timestamp now() const noexcept override {
    return Timestamp{m_ns.load(std::memory_order_acquire)};
  }
  bool isManual() const noexcept override { return true; }

  /// Moves time forward by d; a negative d is refused (InvalidArgument) and time is unchanged.
  Status advance(Duration d);
  Status advanceSeconds(double dt_s);
  /// Jumps to t; a t before now() is refused (InvalidArgument) and time is unchanged.
  Status set(Timestamp t);

 private:
  std::atomic<std::int64_t> m_ns;
};

}  // namespace umanip
