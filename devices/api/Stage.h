// SPDX-License-Identifier: GPL-3.0-or-later
// A multi-axis positioning stage (PI M-111-like: probe x-y-z, gripper x-y-z, sample x-y-theta).
// Positions are in micrometres, velocities in um/s; a rotary axis (AxisInfo::rotary) uses degrees
// and deg/s in the same slots. This base checks every command before the device sees it: the
// vector length, finiteness, the travel and velocity limits. A target outside the limits is
// refused with OutOfRange, never clamped.
#pragma once

#include <span>
#include <string>
#include <vector>

#include "devices/api/Device.h"

namespace umanip {

struct AxisInfo {
  std::string name;     ///< "x", "y", "z", "theta"
  double min_um = 0.0;  ///< travel limits (hardware); degrees for a rotary axis
  double max_um = 0.0;
  double max_velocity_um_s = 0.0;  ///< maximum commanded speed
  double min_increment_um = 0.0;   ///< minimum incremental motion (resolution of a move)
  bool rotary = false;
  /// The axis's rated acceleration (um/s^2, deg/s^2 for a rotary axis) and the lag of its position
  /// loop behind its reference (s): what a controller that plans its braking needs (the servo's
  /// predictive law). From the controller or the device config; 0 = not known.
  double acceleration_um_s2 = 0.0;
  double servo_lag_s = 0.0;
};

/// Thread safety: commands and readouts from the engine thread; stop() from any thread (it is the
/// emergency path and must be safe to call concurrently with anything else).
class Stage : public Device {
 public:
  using Device::Device;

  virtual const std::vector<AxisInfo>& axes() const noexcept = 0;
  std::size_t axisCount() const noexcept { return axes().size(); }
  /// Index of the axis called name, or -1.
  int axisIndex(std::string_view name) const noexcept;

  /// Move every axis to target (one value per axis, in axes() order).
  Status moveAbsoluteUm(std::span<const double> target_um);
  /// Move one axis, the others keep their targets.
  Status moveAxisAbsoluteUm(std::size_t axis, double target_um);
  /// Move by delta from the current target.
  Status moveRelativeUm(std::span<const double> delta_um);
  /// Velocity mode (visual servoing): each axis moves at v until the next command or stop.
  /// |v| above the axis maximum is refused. The move stops at the travel limit.
  Status setVelocityUmS(std::span<const double> v_um_s);

  /// Measured position (encoders), one value per axis.
  virtual Expected<std::vector<double>> positionUm() const = 0;
  /// Commanded target, one value per axis.
  virtual Expected<std::vector<double>> targetUm() const = 0;
  /// True when every axis has settled on its target (GCS ONT?).
  virtual Expected<bool> onTarget() const = 0;

  /// Immediate stop of every axis (GCS STP): the emergency path. Callable in any state; a
  /// device that is not active is not moving and answers Ok.
  Status stop();
  /// Decelerating stop of every axis (GCS HLT).
  Status halt();
  /// Reference move (GCS FRF): find the reference switch, after which absolute moves are allowed.
  Status reference();
  virtual bool isReferenced() const noexcept = 0;

 protected:
  virtual Status doMoveAbsoluteUm(std::span<const double> target_um) = 0;
  virtual Status doSetVelocityUmS(std::span<const double> v_um_s) = 0;
  virtual Status doStop() = 0;
  virtual Status doHalt() = 0;
  virtual Status doReference() = 0;

 private:
  Status checkTarget(std::string_view op, std::span<const double> target_um) const;
};

}  // namespace umanip
