// SPDX-License-Identifier: GPL-3.0-or-later
// How the engine holds a device (DESIGN.md "Shapes to follow"): a wrapper that refuses calls
// unless the device is Active, counts failed calls, and notices when the device faulted (left
// Active, or its fault counter moved) so the supervisor can latch. Engine thread only, except
// StageHandle::stop() (the emergency path, any thread: it calls Stage::stop directly).
#pragma once

#include <atomic>
#include <memory>
#include <span>
#include <string>

#include "core/engine/Snapshot.h"
#include "devices/api/Stage.h"

namespace umanip {

class DeviceHandle {
 public:
  DeviceHandle(std::shared_ptr<Device> device, std::string kind);
  Device& device() const noexcept { return *m_device; }
  const std::string& label() const noexcept { return m_device->label(); }
  /// Ok when Active, else InvalidState (counted).
  Status require(std::string_view operation);
  /// Counts a failed call and keeps its message; returns s unchanged.
  Status track(Status s);
  /// A fault since the engine took the device: it left Active or reported a fault. The message
  /// names the device and its last error. Once reported, stays reported until rearm().
  std::optional<std::string> newFault();
  void rearm();
  /// The device was reopened (Device::reopen): its old error is forgotten and its faults rearmed.
  void reopened();
  DeviceHealth health() const;

 private:
  std::shared_ptr<Device> m_device;
  std::string m_kind;
  std::uint64_t m_errors = 0;
  std::string m_last_error;
  std::uint64_t m_faults_at_start = 0;
  bool m_fault_reported = false;
};

class StageHandle : public DeviceHandle {
 public:
  explicit StageHandle(std::shared_ptr<Stage> stage);
  Stage& stage() const noexcept { return *m_stage; }
  Status setVelocityUmS(std::span<const double> v_um_s);
  Status moveAbsoluteUm(std::span<const double> target_um);
  Status halt();
  /// Reference move (Stage::reference).
  Status reference();
  /// Emergency path: any thread, any state.
  Status stop() { return m_stage->stop(); }
  Expected<std::vector<double>> positionUm();

 private:
  std::shared_ptr<Stage> m_stage;
};

}  // namespace umanip
