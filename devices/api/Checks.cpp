// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/api/Checks.h"

#include <charconv>
#include <cmath>

namespace umanip {

std::string formatNumber(double v) {
  if (std::isnan(v)) {
    return "nan";
  }
  if (std::isinf(v)) {
    return v > 0 ? "inf" : "-inf";
  }
  char buf[64];
  auto res = std::to_chars(buf, buf + sizeof(buf), v);
  return std::string(buf, res.ptr);
}

namespace {
std::string head(std::string_view who, std::string_view field, double v) {
  std::string s(who);
  if (!s.empty()) {
    s += ": ";
  }
  s += field;
  s += '=';
  s += formatNumber(v);
  return s;
}
}  // namespace

Status checkFinite(std::string_view who, std::string_view field, double v) {
  if (std::isfinite(v)) {
    return {};
  }
  return makeError(ErrorCode::InvalidArgument, head(who, field, v) + " is not a finite number");
}

Status checkPositive(std::string_view who, std::string_view field, double v) {
  if (std::isfinite(v) && v > 0.0) {
    return {};
  }
  return makeError(ErrorCode::InvalidArgument, head(who, field, v) + " must be a positive number");
}

Status checkNonNegative(std::string_view who, std::string_view field, double v) {
  if (std::isfinite(v) && v >= 0.0) {
    return {};
  }
  return makeError(ErrorCode::InvalidArgument, head(who, field, v) + " must be finite and >= 0");
}

Status checkInRange(std::string_view who, std::string_view field, double v, double lo, double hi) {
  if (Status s = checkFinite(who, field, v); !s) {
    return s;
  }
  if (v >= lo && v <= hi) {
    return {};
  }
  return makeError(ErrorCode::OutOfRange, head(who, field, v) + " is outside [" + formatNumber(lo) +
                                              ", " + formatNumber(hi) + "]");
}

}  // namespace umanip
