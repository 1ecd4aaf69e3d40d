// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/api/Status.h"

namespace umanip {

std::string_view errorCodeName(ErrorCode code) noexcept {
  switch (code) {
    case ErrorCode::Ok:
      return "ok";
    case ErrorCode::InvalidArgument:
      return "invalid_argument";
    case ErrorCode::OutOfRange:
      return "out_of_range";
    case ErrorCode::InvalidState:
      return "invalid_state";
    case ErrorCode::NotConnected:
      return "not_connected";
    case ErrorCode::Timeout:
      return "timeout";
    case ErrorCode::Busy:
      return "busy";
    case ErrorCode::HardwareFault:
      return "hardware_fault";
    case ErrorCode::NotSupported:
      return "not_supported";
    case ErrorCode::Io:
      return "io";
    case ErrorCode::Cancelled:
      return "cancelled";
    case ErrorCode::SafetyStop:
      return "safety_stop";
    case ErrorCode::Internal:
      return "internal";
  }
  return "unknown";
}

Status Status::withContext(std::string_view context) const {
  if (ok()) {
    return *this;
  }
  std::string msg(context);
  msg += ": ";
  msg += m_message;
  return {m_code, std::move(msg)};
}

std::string Status::toString() const {
  if (ok()) {
    return "ok";
  }
  std::string s(errorCodeName(m_code));
  if (!m_message.empty()) {
    s += ": ";
    s += m_message;
  }
  return s;
}

Status makeError(ErrorCode code, std::string message) {
  if (code == ErrorCode::Ok) {
    return {ErrorCode::Internal, "makeError called with ErrorCode::Ok: " + message};
  }
  return {code, std::move(message)};
}

}  // namespace umanip
