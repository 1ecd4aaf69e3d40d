// SPDX-License-Identifier: GPL-3.0-or-later
// Camera frames to QImage. toQImage shares the frame without copying (the QImage keeps it alive
// through its cleanup function). For the screen, toDisplayImage maps a display window [black,
// white] of an 8- or 16-bit frame to 8 bits: a 12-bit camera's Mono16 frame (0-4095) drawn raw
// would use 1/16 of the grey range. The window comes from the operator (manual) or from the
// frame's histogram (percentileLevels).
#pragma once

#include <cstdint>
#include <vector>

#include <QImage>

#include "devices/api/Camera.h"

namespace umanip {

/// A Grayscale8 (Mono8) or Grayscale16 (Mono16) view of frame; a null QImage for an empty or
/// unsupported frame. Any thread; the result may be painted on the GUI thread.
QImage toQImage(const FramePtr& frame);

/// The grey levels shown black and white; values outside are clipped (white > black).
struct DisplayLevels {
  double black = 0.0;
  double white = 255.0;
};

/// The exact histogram of a single-channel 8- or 16-bit image: one count per grey value (256 or
/// 65536), sampled every `stride` pixels in both directions (1: every pixel).
struct PixelHistogram {
  std::vector<std::uint32_t> counts;
  std::uint64_t total = 0;   ///< pixels counted
  int max_value = 0;         ///< the largest grey value present
  bool sixteen_bit = false;  ///< a CV_16U image
  /// The top of the range the camera's data occupies: 255 for 8 bits; for 16 bits the smallest
  /// 2^k - 1 (k >= 8) at or above max_value (4095 for a 12-bit camera).
  int fullScale() const;
};
/// Empty (total 0) for an empty image or one that is not CV_8UC1 / CV_16UC1.
PixelHistogram pixelHistogram(const cv::Mat& image, int stride = 1);

/// The levels at the low_pct and high_pct percentiles (0-100) of the histogram: the lowest grey
/// value with at least low_pct % of the pixels at or below it, likewise for high_pct. When both
/// fall on one value (a flat image), white is black + 1.
DisplayLevels percentileLevels(const PixelHistogram& h, double low_pct, double high_pct);

/// The histogram rebinned into `bins` equal bins over [0, h.fullScale()] (for drawing).
std::vector<double> displayBins(const PixelHistogram& h, int bins);

/// A Grayscale8 image of frame with levels.black shown black and levels.white white (linear
/// between, clipped outside); a null QImage for an empty or unsupported frame. Any thread.
QImage toDisplayImage(const FramePtr& frame, const DisplayLevels& levels);

}  // namespace umanip
