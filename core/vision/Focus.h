// SPDX-License-Identifier: GPL-3.0-or-later
// Focus measures of thesis 3.1.4 (3.8) on a region of interest, for autofocus (a Fibonacci search
// over z maximises one of them). Each is (3.8) divided by the number of pixels, so values from
// ROIs of different sizes compare; the argmax over z is unchanged by that.
//  - Tenengrad: mean of Ix^2 + Iy^2 (3x3 Sobel derivatives).
//  - Energy of Laplacian: mean of (Laplacian)^2 (3x3 Laplacian; the thesis's C(u,v) squared:
//    the energy, not the signed sum, which is ~0 on any image).
//  - Normalized variance: variance / mean (the thesis's recommendation: unimodal, selective).
// Free functions, reentrant; any thread.
#pragma once

#include <string_view>

#include <opencv2/core/mat.hpp>

#include "devices/api/Status.h"

namespace umanip::vision {

enum class FocusMeasure { Tenengrad, EnergyOfLaplacian, NormalizedVariance };
/// "tenengrad", "energy_of_laplacian", "normalized_variance".
std::string_view focusMeasureName(FocusMeasure m) noexcept;
/// The inverse; InvalidArgument naming the value and the choices.
Expected<FocusMeasure> parseFocusMeasure(std::string_view name);

/// The measure on `roi` of a CV_8UC1 image (empty ROI: the whole image). Errors: empty or
/// non-CV_8UC1 image, ROI not inside the frame or smaller than 3x3, an all-black or saturated
/// region. A flat (featureless, fully defocused) region is valid and gives ~0.
Expected<double> focusMeasure(const cv::Mat& image, FocusMeasure measure, const cv::Rect& roi = {});

Expected<double> tenengrad(const cv::Mat& image, const cv::Rect& roi = {});
Expected<double> energyOfLaplacian(const cv::Mat& image, const cv::Rect& roi = {});
Expected<double> normalizedVariance(const cv::Mat& image, const cv::Rect& roi = {});

}  // namespace umanip::vision
