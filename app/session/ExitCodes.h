// SPDX-License-Identifier: GPL-3.0-or-later
// The exit codes of the headless contract (DESIGN.md), shared by micromanip-cli and the window:
// 0 ran, 2 bad usage or config, 3 device fault, 4 safety stop; 1 only for a bug.
#pragma once

#include "devices/api/Status.h"

namespace umanip {

enum ExitCode : int {
  kExitRan = 0,
  kExitFailure = 1,  ///< an internal error (a bug)
  kExitUsage = 2,    ///< bad usage or config
  kExitDevice = 3,   ///< device fault
  kExitSafety = 4,   ///< safety stop
};
/// The exit code for a failed run's status.
int exitCodeFor(const Status& s) noexcept;

}  // namespace umanip
