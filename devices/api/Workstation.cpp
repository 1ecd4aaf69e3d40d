// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/api/Workstation.h"

namespace umanip {

std::vector<Device*> Workstation::allDevices() const {
  std::vector<Device*> out;
  for (const auto& [_, c] : cameras) {
    out.push_back(c.get());
  }
  for (const auto& [_, s] : stages) {
    out.push_back(s.get());
  }
  for (const auto& [_, f] : forceSensors) {
    out.push_back(f.get());
  }
  if (zoomFocus) {
    out.push_back(zoomFocus.get());
  }
  if (light) {
    out.push_back(light.get());
  }
  return out;
}

Status Workstation::activateAll() {
  for (Device* d : allDevices()) {
    if (d->state() == LifecycleState::Active) {
      continue;
    }
    if (Status s = d->activate(); !s) {
      return s;
    }
  }
  return {};
}

void Workstation::stopAllStages() {
  for (const auto& [_, s] : stages) {
    (void)s->stop();  // best effort on every stage; one failure must not skip the others
  }
}

Status Workstation::shutdownAll() {
  stopAllStages();
  Status first;
  for (Device* d : allDevices()) {
    Status s = d->shutdown();
    if (first.ok() && !s.ok()) {
      first = s;
    }
  }
  return first;
}

}  // namespace umanip
