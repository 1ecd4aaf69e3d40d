// SPDX-License-Identifier: GPL-3.0-or-later
// Input checks shared by every vision function: an image that cannot carry a detection (empty,
// wrong type, all black, saturated) or a ROI that is not inside the frame is refused with an error
// that names the problem, so no caller ever gets a fake detection from bad data.
// Free functions, reentrant; any thread.
#pragma once

#include <array>
#include <string_view>

#include <opencv2/core/mat.hpp>

#include "devices/api/Status.h"

namespace umanip::vision {

/// Ok when `image` is a non-empty CV_8UC1 image (Mono8 frames; convert Mono16 before calling).
Status checkMono8(const cv::Mat& image, std::string_view who);

/// The ROI to work on: `roi` itself when it lies fully inside the image, the whole image when
/// `roi` is empty (area 0). A ROI that is partly or fully outside is an OutOfRange error (never
/// clipped silently: clip it yourself with clipRoi() if that is what you mean).
Expected<cv::Rect> resolveRoi(const cv::Mat& image, const cv::Rect& roi, std::string_view who);

/// `roi` intersected with the image bounds (possibly empty).
cv::Rect clipRoi(const cv::Size& image_size, const cv::Rect& roi) noexcept;

/// Gray-level histogram of a CV_8UC1 region, sampling every `step`-th row and column.
using Histogram256 = std::array<long long, 256>;
Histogram256 histogram(const cv::Mat& region, int step = 1);

/// Ok unless the region is all black (mean below 2 gray levels) or saturated (more than half of
/// its pixels at 255), or has no contrast at all (max - min below 3 gray levels).
Status checkExposure(const cv::Mat& region, std::string_view who);
Status checkExposure(const Histogram256& h, std::string_view who);

}  // namespace umanip::vision
