// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/ImageConvert.h"

#include <algorithm>
#include <cmath>

namespace umanip {

namespace {
void releaseFrame(void* info) {
  delete static_cast<FramePtr*>(info);
}
void releaseMat(void* info) {
  delete static_cast<cv::Mat*>(info);
}
}  // namespace

QImage toQImage(const FramePtr& frame) {
  if (!frame || frame->image.empty() || frame->image.channels() != 1) {
    return {};
  }
  const cv::Mat& m = frame->image;
  QImage::Format fmt;
  if (m.depth() == CV_8U) {
    fmt = QImage::Format_Grayscale8;
  } else if (m.depth() == CV_16U) {
    fmt = QImage::Format_Grayscale16;
  } else {
    return {};
  }
  // QImage's const-data constructor never writes to the buffer; the frame lives until the last
  // QImage copy is gone.
  return QImage(m.data, m.cols, m.rows, static_cast<qsizetype>(m.step), fmt, &releaseFrame,
                new FramePtr(frame));
}

int PixelHistogram::fullScale() const {
  if (!sixteen_bit) {
    return 255;
  }
  int full = 255;
  while (full < max_value) {
    full = full * 2 + 1;
  }
  return full;
}

PixelHistogram pixelHistogram(const cv::Mat& image, int stride) {
  PixelHistogram h;
  if (image.empty() || image.channels() != 1 ||
      (image.depth() != CV_8U && image.depth() != CV_16U)) {
    return h;
  }
  stride = std::max(1, stride);
  h.sixteen_bit = image.depth() == CV_16U;
  h.counts.assign(h.sixteen_bit ? 65536 : 256, 0);
  for (int r = 0; r < image.rows; r += stride) {
    if (h.sixteen_bit) {
      const auto* p = image.ptr<std::uint16_t>(r);
      for (int c = 0; c < image.cols; c += stride) {
        ++h.counts[p[c]];
      }
    } else {
      const auto* p = image.ptr<std::uint8_t>(r);
      for (int c = 0; c < image.cols; c += stride) {
        ++h.counts[p[c]];
      }
    }
  }
  for (std::size_t v = 0; v < h.counts.size(); ++v) {
    if (h.counts[v] > 0) {
      h.total += h.counts[v];
      h.max_value = static_cast<int>(v);
    }
  }
  return h;
}

DisplayLevels percentileLevels(const PixelHistogram& h, double low_pct, double high_pct) {
  if (h.total == 0) {
    return {0.0, static_cast<double>(h.sixteen_bit ? 65535 : 255)};
  }
  auto at = [&](double pct) {
    const double want = std::clamp(pct, 0.0, 100.0) / 100.0 * static_cast<double>(h.total);
    std::uint64_t cum = 0;
    for (std::size_t v = 0; v < h.counts.size(); ++v) {
      cum += h.counts[v];
      if (h.counts[v] > 0 && static_cast<double>(cum) >= want) {
        return static_cast<double>(v);
      }
    }
    return static_cast<double>(h.max_value);
  };
  DisplayLevels l{at(std::min(low_pct, high_pct)), at(std::max(low_pct, high_pct))};
  if (l.white <= l.black) {
    l.white = l.black + 1.0;
  }
  return l;
}

std::vector<double> displayBins(const PixelHistogram& h, int bins) {
  bins = std::max(1, bins);
  std::vector<double> out(static_cast<std::size_t>(bins), 0.0);
  if (h.total == 0) {
    return out;
  }
  const double per = (h.fullScale() + 1.0) / bins;
  const auto n =
      std::min<std::size_t>(h.counts.size(), static_cast<std::size_t>(h.fullScale()) + 1);
  for (std::size_t v = 0; v < n; ++v) {
    const auto b = std::min<std::size_t>(static_cast<std::size_t>(static_cast<double>(v) / per),
                                         out.size() - 1);
    out[b] += h.counts[v];
  }
  return out;
}

QImage toDisplayImage(const FramePtr& frame, const DisplayLevels& levels) {
  if (!frame || frame->image.empty() || frame->image.channels() != 1 ||
      (frame->image.depth() != CV_8U && frame->image.depth() != CV_16U)) {
    return {};
  }
  const double span = std::max(levels.white - levels.black, 1e-9);
  const double alpha = 255.0 / span;
  auto* out = new cv::Mat;
  frame->image.convertTo(*out, CV_8U, alpha, -levels.black * alpha);  // saturating: clipped
  return QImage(out->data, out->cols, out->rows, static_cast<qsizetype>(out->step),
                QImage::Format_Grayscale8, &releaseMat, out);
}

}  // namespace umanip
