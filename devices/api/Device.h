// SPDX-License-Identifier: GPL-3.0-or-later
// Lifecycle base of every device (the states of ros2_control's hardware components). The public
// transitions are non-virtual: this class checks that each is legal in the current state and
// calls the implementation's hook only then, so no device has to re-implement the rules.
//
//   Unconfigured --configure--> Inactive --activate--> Active
//   Active --deactivate--> Inactive --cleanup--> Unconfigured
//   any --shutdown--> Finalized (idempotent; an Active device is deactivated first)
//
// A hook that fails leaves the state where it was, except deactivate (motion must be treated as
// stopped: the device goes to Inactive and the error is returned) and shutdown (Finalized anyway).
// A device that detects a fault while Active calls reportFault(): the state becomes Unconfigured
// (re-configure to recover), the fault is counted and kept in lastError(). reopen() is that
// recovery in one call: what the lost connection held is released (onCleanup), the device is
// configured again with the config it was last configured with, and activated (then onReopened:
// a camera streams again).
#pragma once

#include <atomic>
#include <cstdint>
#include <mutex>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

#include "devices/api/Status.h"

namespace umanip {

enum class LifecycleState : std::uint8_t {
  Unconfigured,  ///< created; no connection to the hardware
  Inactive,      ///< connected and configured; no motion, no acquisition
  Active,        ///< moving / streaming / sampling allowed
  Finalized,     ///< shut down for good; every call is refused
};
std::string_view lifecycleStateName(LifecycleState s) noexcept;

/// Per-device configuration: the device's object from the workstation config file.
using DeviceConfig = nlohmann::json;

struct DeviceInfo {
  std::string label;   ///< unique in the workstation: "fine", "probe", "probe-force"
  std::string kind;    ///< "camera", "stage", "force", "zoomfocus", "light"
  std::string vendor;  ///< "MicroManip simulator", "PI", an Aravis vendor name
  std::string model;
  std::string serial;
};

/// Thread safety: lifecycle calls are serialized by an internal mutex and may come from any
/// thread (in practice the engine thread). state() is lock-free and may be read from any thread.
class Device {
 public:
  explicit Device(DeviceInfo info) : m_info(std::move(info)) {}
  virtual ~Device() = default;
  Device(const Device&) = delete;
  Device& operator=(const Device&) = delete;

  Status configure(const DeviceConfig& config);
  Status activate();
  Status deactivate();
  Status cleanup();
  Status shutdown();
  /// Reconnects a device that faulted (or was cleaned up): Unconfigured or Inactive -> onCleanup
  /// -> configure(the last config that configured it) -> activate -> onReopened. Refused for a
  /// device never configured, an Active one (nothing to recover) and a Finalized one. Any thread
  /// that owns the device's calls (in practice the engine thread).
  Status reopen();

  LifecycleState state() const noexcept { return m_state.load(std::memory_order_acquire); }
  bool isActive() const noexcept { return state() == LifecycleState::Active; }
  const DeviceInfo& info() const noexcept { return m_info; }
  const std::string& label() const noexcept { return m_info.label; }

  /// The last fault reported by the device (Ok if none), and how many there were.
  Status lastError() const;
  std::uint64_t faultCount() const noexcept { return m_faults.load(std::memory_order_relaxed); }

 protected:
  virtual Status onConfigure(const DeviceConfig& config) = 0;
  virtual Status onActivate() = 0;
  virtual Status onDeactivate() = 0;
  virtual Status onCleanup() { return {}; }
  virtual Status onShutdown() = 0;
  /// After reopen() activated the device again (a camera restarts its stream). Default: nothing.
  virtual Status onReopened() { return {}; }

  /// Ok when Active, else InvalidState naming the device, the operation and the state.
  Status requireActive(std::string_view operation) const;
  /// Ok when Inactive or Active (configured), else InvalidState.
  Status requireConfigured(std::string_view operation) const;
  /// Called by an implementation that detects a fault while Active (a stall, a disconnect):
  /// records it, leaves Active for Unconfigured, and returns the fault with the device label.
  Status reportFault(const Status& fault);
  /// "camera 'fine'" for messages.
  std::string describe() const;
  /// The identity the device itself reports (a camera's vendor, model and serial), which the
  /// constructor cannot know: onConfigure only, before anyone else reads info(). The calibration
  /// store keys a camera's calibrations by it.
  void setIdentity(std::string vendor, std::string model, std::string serial);

 private:
  Status transition(std::string_view op, LifecycleState from, LifecycleState to,
                    Status (Device::*hook)());

  DeviceInfo m_info;
  std::atomic<LifecycleState> m_state{LifecycleState::Unconfigured};
  std::atomic<std::uint64_t> m_faults{0};
  mutable std::mutex m_lifecycleMutex;  // serializes transitions
  mutable std::mutex m_errorMutex;      // guards m_lastError
  Status m_lastError;
  DeviceConfig m_config;  ///< of the last successful configure (reopen's); m_lifecycleMutex
  bool m_configured_once = false;
};

}  // namespace umanip
