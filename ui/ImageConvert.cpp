// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/ImageConvert.h"

namespace umanip {

namespace {
void releaseFrame(void* info) {
  delete static_cast<FramePtr*>(info);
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

}  // namespace umanip
