// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/session/ExitCodes.h"

namespace umanip {

int exitCodeFor(const Status& s) noexcept {
  switch (s.code()) {
    case ErrorCode::Ok:
      return kExitRan;
    case ErrorCode::InvalidArgument:
    case ErrorCode::OutOfRange:
    case ErrorCode::Io:
      return kExitUsage;
    case ErrorCode::NotConnected:
    case ErrorCode::Timeout:
    case ErrorCode::HardwareFault:
    case ErrorCode::Busy:
    case ErrorCode::InvalidState:
    case ErrorCode::NotSupported:
      return kExitDevice;
    case ErrorCode::SafetyStop:
    case ErrorCode::Cancelled:
      return kExitSafety;
    case ErrorCode::Internal:
      return kExitFailure;
  }
  return kExitFailure;
}

}  // namespace umanip
