// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/api/Device.h"

namespace umanip {

std::string_view lifecycleStateName(LifecycleState s) noexcept {
  switch (s) {
    case LifecycleState::Unconfigured:
      return "unconfigured";
    case LifecycleState::Inactive:
      return "inactive";
    case LifecycleState::Active:
      return "active";
    case LifecycleState::Finalized:
      return "finalized";
  }
  return "unknown";
}

std::string Device::describe() const {
  return m_info.kind + " '" + m_info.label + "'";
}

void Device::setIdentity(std::string vendor, std::string model, std::string serial) {
  m_info.vendor = std::move(vendor);
  m_info.model = std::move(model);
  m_info.serial = std::move(serial);
}

Status Device::requireActive(std::string_view operation) const {
  LifecycleState s = state();
  if (s == LifecycleState::Active) {
    return {};
  }
  return makeError(ErrorCode::InvalidState, describe() + ": " + std::string(operation) +
                                                " needs state active, is " +
                                                std::string(lifecycleStateName(s)));
}

Status Device::requireConfigured(std::string_view operation) const {
  LifecycleState s = state();
  if (s == LifecycleState::Active || s == LifecycleState::Inactive) {
    return {};
  }
  return makeError(ErrorCode::InvalidState, describe() + ": " + std::string(operation) +
                                                " needs a configured device, state is " +
                                                std::string(lifecycleStateName(s)));
}

Status Device::transition(std::string_view op, LifecycleState from, LifecycleState to,
                          Status (Device::*hook)()) {
  LifecycleState s = state();
  if (s != from) {
    return makeError(ErrorCode::InvalidState, describe() + ": " + std::string(op) +
                                                  "() needs state " +
                                                  std::string(lifecycleStateName(from)) + ", is " +
                                                  std::string(lifecycleStateName(s)));
  }
  Status st = (this->*hook)();
  if (st.ok()) {
    m_state.store(to, std::memory_order_release);
    return {};
  }
  return st.withContext(describe() + ": " + std::string(op));
}

Status Device::configure(const DeviceConfig& config) {
  std::lock_guard lock(m_lifecycleMutex);
  LifecycleState s = state();
  if (s != LifecycleState::Unconfigured) {
    return makeError(ErrorCode::InvalidState, describe() +
                                                  ": configure() needs state unconfigured, is " +
                                                  std::string(lifecycleStateName(s)));
  }
  Status st = onConfigure(config);
  if (!st.ok()) {
    return st.withContext(describe() + ": configure");
  }
  m_config = config;
  m_configured_once = true;
  m_state.store(LifecycleState::Inactive, std::memory_order_release);
  return {};
}

Status Device::reopen() {
  std::lock_guard lock(m_lifecycleMutex);
  const LifecycleState s = state();
  if (s == LifecycleState::Active || s == LifecycleState::Finalized || !m_configured_once) {
    return makeError(ErrorCode::InvalidState,
                     describe() +
                         ": reopen() needs a device that was configured and is no longer "
                         "active, state is " +
                         std::string(lifecycleStateName(s)) +
                         (m_configured_once ? "" : " (never configured)"));
  }
  // A fault left the state Unconfigured without releasing anything: release it now, so the
  // configure below opens a fresh connection instead of a second one.
  if (Status st = onCleanup(); !st.ok()) {
    return st.withContext(describe() + ": reopen: cleanup");
  }
  m_state.store(LifecycleState::Unconfigured, std::memory_order_release);
  if (Status st = onConfigure(m_config); !st.ok()) {
    return st.withContext(describe() + ": reopen: configure");
  }
  m_state.store(LifecycleState::Inactive, std::memory_order_release);
  if (Status st = onActivate(); !st.ok()) {
    return st.withContext(describe() + ": reopen: activate");
  }
  m_state.store(LifecycleState::Active, std::memory_order_release);
  if (Status st = onReopened(); !st.ok()) {
    return st.withContext(describe() + ": reopen");
  }
  std::lock_guard errors(m_errorMutex);
  m_lastError = {};  // recovered: the fault stays counted (faultCount) and in the session's log
  return {};
}

Status Device::activate() {
  std::lock_guard lock(m_lifecycleMutex);
  return transition("activate", LifecycleState::Inactive, LifecycleState::Active,
                    &Device::onActivate);
}

Status Device::deactivate() {
  std::lock_guard lock(m_lifecycleMutex);
  LifecycleState s = state();
  if (s != LifecycleState::Active) {
    return makeError(
        ErrorCode::InvalidState,
        describe() + ": deactivate() needs state active, is " + std::string(lifecycleStateName(s)));
  }
  Status st = onDeactivate();
  // Whatever the hook says, the device must no longer be treated as moving or streaming.
  m_state.store(LifecycleState::Inactive, std::memory_order_release);
  return st.withContext(describe() + ": deactivate");
}

Status Device::cleanup() {
  std::lock_guard lock(m_lifecycleMutex);
  return transition("cleanup", LifecycleState::Inactive, LifecycleState::Unconfigured,
                    &Device::onCleanup);
}

Status Device::shutdown() {
  std::lock_guard lock(m_lifecycleMutex);
  LifecycleState s = state();
  if (s == LifecycleState::Finalized) {
    return {};  // idempotent
  }
  Status first;
  if (s == LifecycleState::Active) {
    first = onDeactivate().withContext(describe() + ": shutdown: deactivate");
  }
  Status st = onShutdown().withContext(describe() + ": shutdown");
  m_state.store(LifecycleState::Finalized, std::memory_order_release);
  return first.ok() ? st : first;
}

Status Device::reportFault(const Status& fault) {
  Status labelled = fault.ok() ? makeError(ErrorCode::Internal, "reportFault called with Ok")
                               : fault.withContext(describe());
  {
    std::lock_guard lock(m_errorMutex);
    m_lastError = labelled;
  }
  m_faults.fetch_add(1, std::memory_order_relaxed);
  LifecycleState expected = LifecycleState::Active;
  m_state.compare_exchange_strong(expected, LifecycleState::Unconfigured,
                                  std::memory_order_acq_rel);
  expected = LifecycleState::Inactive;
  m_state.compare_exchange_strong(expected, LifecycleState::Unconfigured,
                                  std::memory_order_acq_rel);
  return labelled;
}

Status Device::lastError() const {
  std::lock_guard lock(m_errorMutex);
  return m_lastError;
}

}  // namespace umanip
