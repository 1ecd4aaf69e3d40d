// SPDX-License-Identifier: GPL-3.0-or-later
// Small statistics shared by the core modules (header only, no dependency but the standard
// library): the one median, so the detectors and the calibration agree on what it means.
// Any thread.
#pragma once

#include <algorithm>
#include <cstddef>
#include <vector>

namespace umanip {

/// The median of v (taken by value: it is partially sorted): the middle value, or the mean of the
/// two middle values for an even count. 0 for an empty vector (the callers test the count where
/// it matters).
inline double median(std::vector<double> v) {
  if (v.empty()) {
    return 0.0;
  }
  const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  if (v.size() % 2 == 1) {
    return *mid;
  }
  const double hi = *mid;
  const double lo = *std::max_element(v.begin(), mid);
  return 0.5 * (lo + hi);
}

}  // namespace umanip
