// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/api/Checks.h"
#include "devices/api/ForceSensor.h"
#include "devices/api/ZoomFocus.h"

namespace umanip {

Status ForceSensor::tare() {
  if (Status s = requireActive("tare"); !s) {
    return s;
  }
  return doTare();
}

Status ZoomFocus::setZoom(double zoom) {
  if (Status s = requireActive("setZoom"); !s) {
    return s;
  }
  if (Status s = checkInRange(describe(), "zoom", zoom, minZoom(), maxZoom()); !s) {
    return s;
  }
  return doSetZoom(zoom);
}

Status ZoomFocus::setFocusUm(double focus_um) {
  if (Status s = requireActive("setFocusUm"); !s) {
    return s;
  }
  if (Status s = checkInRange(describe(), "focus_um", focus_um, minFocusUm(), maxFocusUm()); !s) {
    return s;
  }
  return doSetFocusUm(focus_um);
}

Status Light::setIntensity(double level) {
  if (Status s = requireActive("setIntensity"); !s) {
    return s;
  }
  if (Status s = checkInRange(describe(), "intensity", level, 0.0, 1.0); !s) {
    return s;
  }
  return doSetIntensity(level);
}

}  // namespace umanip
