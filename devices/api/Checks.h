// SPDX-License-Identifier: GPL-3.0-or-later
// Small input checks shared by the device interfaces: each returns Ok or an error that names the
// device, the field and the value.
#pragma once

#include <string>
#include <string_view>

#include "devices/api/Status.h"

namespace umanip {

/// Shortest round-trip text of a number ("0.1", "15000", "nan").
std::string formatNumber(double v);

Status checkFinite(std::string_view who, std::string_view field, double v);
Status checkPositive(std::string_view who, std::string_view field, double v);
/// Ok when v is finite and >= 0, else InvalidArgument "who: field=v must be finite and >= 0".
Status checkNonNegative(std::string_view who, std::string_view field, double v);
/// Ok when lo <= v <= hi (and v finite), else OutOfRange "who: field=v is outside [lo, hi]".
Status checkInRange(std::string_view who, std::string_view field, double v, double lo, double hi);

}  // namespace umanip
