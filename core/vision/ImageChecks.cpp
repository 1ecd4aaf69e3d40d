// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/ImageChecks.h"

#include <algorithm>
#include <cstdint>
#include <string>

#include <opencv2/core.hpp>

namespace umanip::vision {

namespace {
std::string rectText(const cv::Rect& r) {
  return "(x=" + std::to_string(r.x) + ", y=" + std::to_string(r.y) +
         ", w=" + std::to_string(r.width) + ", h=" + std::to_string(r.height) + ")";
}
}  // namespace

Status checkMono8(const cv::Mat& image, std::string_view who) {
  if (image.empty()) {
    return makeError(ErrorCode::InvalidArgument, std::string(who) + ": the image is empty");
  }
  if (image.type() != CV_8UC1) {
    return makeError(ErrorCode::InvalidArgument, std::string(who) + ": image type " +
                                                     cv::typeToString(image.type()) +
                                                     " is not CV_8UC1 (Mono8)");
  }
  return {};
}

cv::Rect clipRoi(const cv::Size& image_size, const cv::Rect& roi) noexcept {
  return roi & cv::Rect(0, 0, image_size.width, image_size.height);
}

Expected<cv::Rect> resolveRoi(const cv::Mat& image, const cv::Rect& roi, std::string_view who) {
  const cv::Rect full(0, 0, image.cols, image.rows);
  if (roi.width == 0 && roi.height == 0) {
    return full;
  }
  if (roi.width <= 0 || roi.height <= 0 || (roi & full) != roi) {
    return makeError(ErrorCode::OutOfRange, std::string(who) + ": ROI " + rectText(roi) +
                                                " is not inside the " + std::to_string(image.cols) +
                                                "x" + std::to_string(image.rows) + " image");
  }
  return roi;
}

Histogram256 histogram(const cv::Mat& region, int step) {
  Histogram256 h{};
  step = step < 1 ? 1 : step;
  for (int y = 0; y < region.rows; y += step) {
    const std::uint8_t* row = region.ptr<std::uint8_t>(y);
    for (int x = 0; x < region.cols; x += step) {
      ++h[row[x]];
    }
  }
  return h;
}

Status checkExposure(const Histogram256& h, std::string_view who) {
  long long n = 0;
  long long sum = 0;
  int lo = 255;
  int hi = 0;
  for (int g = 0; g < 256; ++g) {
    if (h[g] == 0) {
      continue;
    }
    n += h[g];
    sum += static_cast<long long>(g) * h[g];
    lo = std::min(lo, g);
    hi = std::max(hi, g);
  }
  if (n == 0) {
    return makeError(ErrorCode::InvalidArgument, std::string(who) + ": the region has no pixels");
  }
  const double mean = static_cast<double>(sum) / static_cast<double>(n);
  if (mean < 2.0) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": the image is all black (mean " + std::to_string(mean) +
                         " gray): no backlight or no exposure");
  }
  if (h[255] * 2 > n) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": the image is saturated (" + std::to_string(h[255]) +
                         " of " + std::to_string(n) +
                         " sampled pixels at 255): lower the backlight, exposure or gain");
  }
  if (hi - lo < 3) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": the image has no contrast (gray levels " +
                         std::to_string(lo) + " to " + std::to_string(hi) + ")");
  }
  return {};
}

Status checkExposure(const cv::Mat& region, std::string_view who) {
  return checkExposure(histogram(region, 1), who);
}

}  // namespace umanip::vision
