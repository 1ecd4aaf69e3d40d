// SPDX-License-Identifier: GPL-3.0-or-later
// Running root-mean-square and maximum of error magnitudes, for the experiments' metrics.
#pragma once

#include <algorithm>
#include <cmath>

namespace umanip {

struct ErrorAccum {
  double se = 0.0;   ///< sum of squares
  double max = 0.0;  ///< largest error added
  int n = 0;
  void add(double e) {
    se += e * e;
    max = std::max(max, e);
    ++n;
  }
  double rmse() const { return n > 0 ? std::sqrt(se / n) : 0.0; }
};

}  // namespace umanip
