// SPDX-License-Identifier: GPL-3.0-or-later
// A PI stage (M-111.1DG on a C-884 or C-863) through GCS 2, behind the devices/api Stage
// interface. The controller works in its own units (mm for the M-111: units_per_um = 0.001); this
// driver speaks micrometres to the rest of the system.
//
// Velocity mode (visual servoing): GCS controllers of DC-motor stages have no open velocity
// command, so setVelocityUmS(v) sends VEL |v| and MOV to pos + v * lookahead_s (stopping at the
// travel limit). The next servo command arrives long before that target is reached; if commands
// stop arriving (a crashed loop) the stage stops by itself within lookahead_s: a dead-man's
// handle in the protocol itself.
//
// Config:
//   "transport": "tcp" (+ "host", "port" = 50000) or "serial" (+ "device", "baud" = 115200)
//   "timeout_ms": 2000               answer timeout, and the bound on each write
//   "axes": [{"name": "x", "id": "1", "max_velocity_um_s": 1500, "min_increment_um": 0.05}, ...]
//   "units_per_um": 0.001            controller units per micrometre
//   "velocity_lookahead_s": 0.1
//   "reference_timeout_s": 60        bound on a reference move (FRF)
//   "reference_on_activate": false   true: activation references axes the controller reports
//                                    unreferenced (FRF: each axis drives to its reference switch,
//                                    so the lab must know the probe is clear). A controller after
//                                    power-up refuses every move (error 5) until referenced, and
//                                    the window has no reference button.
// Travel limits come from the controller (TMN?/TMX?).
//
// Thread safety: engine thread, except stop(), which any thread may call: every exchange with the
// controller is serialized by one mutex, so an emergency stop waits at most one answer timeout.
#pragma once

#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "devices/api/ConfigFields.h"
#include "devices/api/Stage.h"
#include "devices/pigcs/GcsClient.h"

namespace umanip::pigcs {

class PiStage final : public Stage {
 public:
  explicit PiStage(std::string label);
  ~PiStage() override;

  const std::vector<AxisInfo>& axes() const noexcept override { return m_axes; }
  Expected<std::vector<double>> positionUm() const override;
  Expected<std::vector<double>> targetUm() const override;
  Expected<bool> onTarget() const override;
  bool isReferenced() const noexcept override { return m_referenced; }
  /// The controller's *IDN? answer (after configure).
  const std::string& identity() const noexcept { return m_identity; }
  /// The keys of a stage's config object, their types and ranges (the whole-file check uses it).
  static const std::vector<FieldSpec>& configFields();

 protected:
  Status onConfigure(const DeviceConfig& config) override;
  Status onActivate() override;
  Status onDeactivate() override;
  Status onCleanup() override;
  Status onShutdown() override;
  Status doMoveAbsoluteUm(std::span<const double> target_um) override;
  Status doSetVelocityUmS(std::span<const double> v_um_s) override;
  Status doStop() override;
  Status doHalt() override;
  Status doReference() override;

 private:
  /// "1 2 3"
  std::string axisIds() const;
  /// "1 a 2 b 3 c" with values converted to controller units.
  std::string axisArgs(std::span<const double> values_um) const;
  Expected<std::vector<double>> queryAxesUm(const std::string& q) const;
  /// A transport failure (not a controller answer) is a device fault: the stage leaves Active.
  Status check(const Status& s) const;
  /// A motion command's result: a controller error (5 not referenced, 7 out of limits, 1 syntax,
  /// ...) stops every axis (#24) and names the controller (*IDN?); m_io held.
  Status stopAfterRefusal(const Status& s);
  /// FRF and the wait for it; m_io held.
  Status referenceLocked();

  mutable std::mutex m_io;  // serializes every exchange with the controller
  std::unique_ptr<GcsClient> m_client;
  std::vector<AxisInfo> m_axes;
  std::vector<std::string> m_ids;
  double m_units_per_um = 0.001;
  double m_lookahead_s = 0.1;
  double m_reference_timeout_s = 60.0;
  bool m_reference_on_activate = false;
  bool m_referenced = false;
  std::string m_identity;
};

}  // namespace umanip::pigcs
