// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/api/Camera.h"

#include <cmath>

#include "devices/api/Checks.h"

namespace umanip {

std::string_view pixelFormatName(PixelFormat f) noexcept {
  switch (f) {
    case PixelFormat::Mono8:
      return "Mono8";
    case PixelFormat::Mono16:
      return "Mono16";
  }
  return "unknown";
}

Status Camera::setExposureUs(double exposure_us) {
  if (Status s = requireConfigured("setExposureUs"); !s) {
    return s;
  }
  if (Status s = checkPositive(describe(), "exposure_us", exposure_us); !s) {
    return s;
  }
  return doSetExposureUs(exposure_us);
}

Status Camera::setGainDb(double gain_db) {
  if (Status s = requireConfigured("setGainDb"); !s) {
    return s;
  }
  if (Status s = checkFinite(describe(), "gain_db", gain_db); !s) {
    return s;
  }
  return doSetGainDb(gain_db);
}

Status Camera::setFrameRateHz(double rate_hz) {
  if (Status s = requireConfigured("setFrameRateHz"); !s) {
    return s;
  }
  if (Status s = checkPositive(describe(), "rate_hz", rate_hz); !s) {
    return s;
  }
  if (rate_hz > maxFrameRateHz()) {
    return makeError(ErrorCode::OutOfRange, describe() + ": rate_hz=" + formatNumber(rate_hz) +
                                                " is above the maximum " +
                                                formatNumber(maxFrameRateHz()));
  }
  return doSetFrameRateHz(rate_hz);
}

Status Camera::startStream() {
  if (Status s = requireActive("startStream"); !s) {
    return s;
  }
  return doStartStream();
}

Status Camera::stopStream() {
  if (Status s = requireConfigured("stopStream"); !s) {
    return s;
  }
  return doStopStream();
}

}  // namespace umanip
