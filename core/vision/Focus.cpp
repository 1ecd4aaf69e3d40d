// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/Focus.h"

#include <string>

#include <opencv2/imgproc.hpp>

#include "core/vision/ImageChecks.h"

namespace umanip::vision {

std::string_view focusMeasureName(FocusMeasure m) noexcept {
  switch (m) {
    case FocusMeasure::Tenengrad:
      return "tenengrad";
    case FocusMeasure::EnergyOfLaplacian:
      return "energy_of_laplacian";
    case FocusMeasure::NormalizedVariance:
      return "normalized_variance";
  }
  return "?";
}

Expected<FocusMeasure> parseFocusMeasure(std::string_view name) {
  for (FocusMeasure m : {FocusMeasure::NormalizedVariance, FocusMeasure::Tenengrad,
                         FocusMeasure::EnergyOfLaplacian}) {
    if (name == focusMeasureName(m)) {
      return m;
    }
  }
  return makeError(ErrorCode::InvalidArgument,
                   "measure=\"" + std::string(name) +
                       "\" is not one of normalized_variance, tenengrad, energy_of_laplacian");
}

namespace {

Expected<cv::Mat> focusRegion(const cv::Mat& image, const cv::Rect& roi_in, const char* who) {
  if (Status s = checkMono8(image, who); !s) {
    return s;
  }
  auto roi = resolveRoi(image, roi_in, who);
  if (!roi) {
    return roi.error();
  }
  if (roi->width < 3 || roi->height < 3) {
    return makeError(ErrorCode::OutOfRange,
                     std::string(who) + ": ROI of " + std::to_string(roi->width) + "x" +
                         std::to_string(roi->height) + " px is smaller than 3x3");
  }
  const cv::Mat region = image(*roi);
  const Histogram256 h = histogram(region);
  long long n = 0;
  long long sum = 0;
  for (int g = 0; g < 256; ++g) {
    n += h[g];
    sum += static_cast<long long>(g) * h[g];
  }
  if (static_cast<double>(sum) < 2.0 * static_cast<double>(n)) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": the region is all black: no backlight or no exposure");
  }
  if (h[255] * 2 > n) {
    return makeError(ErrorCode::InvalidArgument, std::string(who) + ": the region is saturated (" +
                                                     std::to_string(h[255]) + " of " +
                                                     std::to_string(n) + " pixels at 255)");
  }
  return region;
}

/// Derivative filters see the true neighbours at the ROI border when the ROI is inside the image.
cv::Mat withBorder(const cv::Mat& image, const cv::Rect& roi, cv::Rect& inner) {
  const cv::Rect full(0, 0, image.cols, image.rows);
  const cv::Rect grown = cv::Rect(roi.x - 1, roi.y - 1, roi.width + 2, roi.height + 2) & full;
  inner = cv::Rect(roi.x - grown.x, roi.y - grown.y, roi.width, roi.height);
  return image(grown);
}

cv::Rect effectiveRoi(const cv::Mat& image, const cv::Rect& roi) {
  return roi.area() == 0 ? cv::Rect(0, 0, image.cols, image.rows) : roi;
}

}  // namespace

Expected<double> tenengrad(const cv::Mat& image, const cv::Rect& roi) {
  auto region = focusRegion(image, roi, "tenengrad");
  if (!region) {
    return region.error();
  }
  cv::Rect inner;
  const cv::Mat src = withBorder(image, effectiveRoi(image, roi), inner);
  cv::Mat gx;
  cv::Mat gy;
  cv::Sobel(src, gx, CV_32F, 1, 0, 3, 1.0, 0.0, cv::BORDER_REPLICATE);
  cv::Sobel(src, gy, CV_32F, 0, 1, 3, 1.0, 0.0, cv::BORDER_REPLICATE);
  const double s = gx(inner).dot(gx(inner)) + gy(inner).dot(gy(inner));
  return s / static_cast<double>(inner.area());
}

Expected<double> energyOfLaplacian(const cv::Mat& image, const cv::Rect& roi) {
  auto region = focusRegion(image, roi, "energyOfLaplacian");
  if (!region) {
    return region.error();
  }
  cv::Rect inner;
  const cv::Mat src = withBorder(image, effectiveRoi(image, roi), inner);
  cv::Mat lap;
  cv::Laplacian(src, lap, CV_32F, 1, 1.0, 0.0, cv::BORDER_REPLICATE);
  return lap(inner).dot(lap(inner)) / static_cast<double>(inner.area());
}

Expected<double> normalizedVariance(const cv::Mat& image, const cv::Rect& roi) {
  auto region = focusRegion(image, roi, "normalizedVariance");
  if (!region) {
    return region.error();
  }
  cv::Scalar mean;
  cv::Scalar stddev;
  cv::meanStdDev(*region, mean, stddev);
  return stddev[0] * stddev[0] / mean[0];
}

Expected<double> focusMeasure(const cv::Mat& image, FocusMeasure measure, const cv::Rect& roi) {
  switch (measure) {
    case FocusMeasure::Tenengrad:
      return tenengrad(image, roi);
    case FocusMeasure::EnergyOfLaplacian:
      return energyOfLaplacian(image, roi);
    case FocusMeasure::NormalizedVariance:
      return normalizedVariance(image, roi);
  }
  return makeError(ErrorCode::InvalidArgument, "focusMeasure: unknown measure");
}

}  // namespace umanip::vision
