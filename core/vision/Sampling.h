// SPDX-License-Identifier: GPL-3.0-or-later
// Internal helpers of umanip_vision: bilinear sampling and small fits. Not part of the public API.
#pragma once

#include <cmath>
#include <cstdint>

#include <opencv2/core/mat.hpp>

namespace umanip::vision::detail {

/// Bilinear sample of a single-channel image of pixel type T (std::uint8_t for CV_8UC1, float for
/// CV_32FC1) at (x, y); false when the 2x2 neighbourhood is outside.
template <typename T>
inline bool sampleBilinearAs(const cv::Mat& img, double x, double y, double& out) {
  const double fx = std::floor(x);
  const double fy = std::floor(y);
  const int x0 = static_cast<int>(fx);
  const int y0 = static_cast<int>(fy);
  if (x0 < 0 || y0 < 0 || x0 + 1 >= img.cols || y0 + 1 >= img.rows) {
    return false;
  }
  const double ax = x - fx;
  const double ay = y - fy;
  const T* r0 = img.ptr<T>(y0) + x0;
  const T* r1 = img.ptr<T>(y0 + 1) + x0;
  const double top = r0[0] + ax * (double(r0[1]) - double(r0[0]));
  const double bottom = r1[0] + ax * (double(r1[1]) - double(r1[0]));
  out = top + ay * (bottom - top);
  return true;
}

/// Bilinear sample of a CV_8UC1 image.
inline bool sampleBilinear(const cv::Mat& img, double x, double y, double& out) {
  return sampleBilinearAs<std::uint8_t>(img, x, y, out);
}

/// Vertex offset in [-0.5, 0.5] of the parabola through (-1, a), (0, b), (1, c); 0 if degenerate.
inline double parabolaPeak(double a, double b, double c) {
  const double den = a - 2.0 * b + c;
  if (std::abs(den) < 1e-12) {
    return 0.0;
  }
  const double d = 0.5 * (a - c) / den;
  return d < -0.5 ? -0.5 : (d > 0.5 ? 0.5 : d);
}

/// Gaussian kernel size for a sigma (odd, >= 3).
inline int kernelSize(double sigma) {
  int k = 2 * static_cast<int>(std::ceil(3.0 * sigma)) + 1;
  return k < 3 ? 3 : k;
}

}  // namespace umanip::vision::detail
