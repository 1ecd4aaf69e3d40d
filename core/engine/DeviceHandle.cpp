// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/engine/DeviceHandle.h"

namespace umanip {

DeviceHandle::DeviceHandle(std::shared_ptr<Device> device, std::string kind)
    : m_device(std::move(device)), m_kind(std::move(kind)) {
  m_faults_at_start = m_device->faultCount();
}

Status DeviceHandle::require(std::string_view operation) {
  if (m_device->isActive()) {
    return {};
  }
  return track(
      makeError(ErrorCode::InvalidState, m_kind + " '" + m_device->label() +
                                             "': " + std::string(operation) + " refused in state " +
                                             std::string(lifecycleStateName(m_device->state()))));
}

Status DeviceHandle::track(Status s) {
  if (!s) {
    ++m_errors;
    m_last_error = s.toString();
  }
  return s;
}

std::optional<std::string> DeviceHandle::newFault() {
  if (m_fault_reported) {
    return std::nullopt;
  }
  const bool faulted = m_device->faultCount() > m_faults_at_start;
  if (!faulted && m_device->isActive()) {
    return std::nullopt;
  }
  m_fault_reported = true;
  Status last = m_device->lastError();
  return m_kind + " '" + m_device->label() + "' " +
         (faulted ? "reported a fault" : "is no longer active") + " (state " +
         std::string(lifecycleStateName(m_device->state())) + ")" +
         (last.ok() ? std::string() : ": " + last.toString());
}

void DeviceHandle::rearm() {
  if (m_device->isActive()) {
    m_fault_reported = false;
    m_faults_at_start = m_device->faultCount();
  }
}

void DeviceHandle::reopened() {
  m_last_error.clear();
  rearm();
}

DeviceHealth DeviceHandle::health() const {
  DeviceHealth h;
  h.label = m_device->label();
  h.kind = m_kind;
  h.state = m_device->state();
  h.errors = m_errors;
  h.faults = m_device->faultCount();
  Status last = m_device->lastError();
  h.last_error = !last.ok() ? last.toString() : m_last_error;
  return h;
}

StageHandle::StageHandle(std::shared_ptr<Stage> stage)
    : DeviceHandle(stage, "stage"), m_stage(std::move(stage)) {}

Status StageHandle::setVelocityUmS(std::span<const double> v_um_s) {
  if (Status s = require("setVelocityUmS"); !s) {
    return s;
  }
  return track(m_stage->setVelocityUmS(v_um_s));
}

Status StageHandle::moveAbsoluteUm(std::span<const double> target_um) {
  if (Status s = require("moveAbsoluteUm"); !s) {
    return s;
  }
  return track(m_stage->moveAbsoluteUm(target_um));
}

Status StageHandle::reference() {
  if (Status s = require("reference"); !s) {
    return s;
  }
  return track(m_stage->reference());
}

Status StageHandle::halt() {
  return track(m_stage->halt());
}

Expected<std::vector<double>> StageHandle::positionUm() {
  if (Status s = require("positionUm"); !s) {
    return s;
  }
  auto p = m_stage->positionUm();
  if (!p) {
    (void)track(p.status());
  }
  return p;
}

}  // namespace umanip
