// SPDX-License-Identifier: GPL-3.0-or-later
// Display contrast on synthetic frames: a 12-bit camera's Mono16 frame fills the grey range (it
// used to be drawn at 1/16 of it), percentile levels are the histogram's, manual levels clip, and
// the contrast panel renders by each camera's settings.
#include <cmath>
#include <memory>

#include <gtest/gtest.h>

#include <QCheckBox>
#include <QDoubleSpinBox>

#include "ui/ContrastPanel.h"
#include "ui/ImageConvert.h"

namespace umanip {
namespace {

/// A 256 x 16 Mono16 frame of a 12-bit camera: column c holds c * 16 (0 to 4080), and one pixel
/// holds 4095, the sensor's top.
FramePtr twelveBitRamp() {
  auto f = std::make_shared<Frame>();
  f->image = cv::Mat(16, 256, CV_16UC1);
  for (int r = 0; r < 16; ++r) {
    for (int c = 0; c < 256; ++c) {
      f->image.at<std::uint16_t>(r, c) = static_cast<std::uint16_t>(c * 16);
    }
  }
  f->image.at<std::uint16_t>(0, 255) = 4095;
  f->format = PixelFormat::Mono16;
  f->camera = "fine";
  return f;
}

int grey(const QImage& img, int x, int y) {
  return qGray(img.pixel(x, y));
}

TEST(ImageConvert, TwelveBitFrameFillsTheGreyRangeWithAutoLevels) {
  const FramePtr f = twelveBitRamp();
  // Drawn raw (the old path) its brightest pixel is 4095/65535 of white: 1/16.
  const QImage raw = toQImage(f);
  ASSERT_EQ(raw.format(), QImage::Format_Grayscale16);
  EXPECT_LE(grey(raw.convertToFormat(QImage::Format_Grayscale8), 255, 0), 16);

  const PixelHistogram h = pixelHistogram(f->image);
  EXPECT_EQ(h.total, 256u * 16u);
  EXPECT_EQ(h.max_value, 4095);
  EXPECT_EQ(h.fullScale(), 4095);  // 12 bits, found from the data
  const DisplayLevels full = percentileLevels(h, 0.0, 100.0);
  EXPECT_DOUBLE_EQ(full.black, 0.0);
  EXPECT_DOUBLE_EQ(full.white, 4095.0);
  const QImage img = toDisplayImage(f, full);
  ASSERT_EQ(img.format(), QImage::Format_Grayscale8);
  ASSERT_EQ(img.size(), QSize(256, 16));
  EXPECT_EQ(grey(img, 255, 0), 255);
  EXPECT_EQ(grey(img, 0, 0), 0);
  EXPECT_NEAR(grey(img, 128, 5), 128.0 * 16 / 4095 * 255, 0.6);  // linear between
  // The 1st and 99th percentiles of a uniform ramp of 256 values: the 3rd and the 254th.
  const DisplayLevels p = percentileLevels(h, 1.0, 99.0);
  EXPECT_DOUBLE_EQ(p.black, 2.0 * 16);
  EXPECT_DOUBLE_EQ(p.white, 253.0 * 16);
  const std::vector<double> bins = displayBins(h, 64);
  ASSERT_EQ(bins.size(), 64u);
  double sum = 0.0;
  for (double b : bins) {
    sum += b;
    EXPECT_DOUBLE_EQ(b, 4.0 * 16);  // 4 columns of 16 pixels in each bin of 64 grey levels
  }
  EXPECT_DOUBLE_EQ(sum, 256.0 * 16);
}

TEST(ImageConvert, ManualLevelsClipAnEightBitFrame) {
  auto f = std::make_shared<Frame>();
  f->image = cv::Mat(1, 5, CV_8UC1);
  const std::uint8_t v[] = {10, 50, 100, 150, 200};
  for (int c = 0; c < 5; ++c) {
    f->image.at<std::uint8_t>(0, c) = v[c];
  }
  const QImage img = toDisplayImage(f, {50.0, 150.0});
  ASSERT_FALSE(img.isNull());
  EXPECT_EQ(grey(img, 0, 0), 0);             // below black
  EXPECT_EQ(grey(img, 1, 0), 0);             // black
  EXPECT_NEAR(grey(img, 2, 0), 127.5, 0.5);  // half way
  EXPECT_EQ(grey(img, 3, 0), 255);           // white
  EXPECT_EQ(grey(img, 4, 0), 255);           // above white
  EXPECT_EQ(pixelHistogram(f->image).fullScale(), 255);
  // A flat image still has white above black.
  auto flat = std::make_shared<Frame>();
  flat->image = cv::Mat(4, 4, CV_8UC1, cv::Scalar(77));
  const DisplayLevels l = percentileLevels(pixelHistogram(flat->image), 0.1, 99.9);
  EXPECT_DOUBLE_EQ(l.black, 77.0);
  EXPECT_DOUBLE_EQ(l.white, 78.0);
  // Unsupported frames give no image rather than garbage.
  auto rgb = std::make_shared<Frame>();
  rgb->image = cv::Mat(2, 2, CV_8UC3);
  EXPECT_TRUE(toDisplayImage(rgb, {0, 255}).isNull());
  EXPECT_EQ(pixelHistogram(rgb->image).total, 0u);
}

TEST(ContrastPanel, RendersEachCameraByItsOwnSettings) {
  ContrastPanel panel({QStringLiteral("fine"), QStringLiteral("side")});
  const FramePtr f = twelveBitRamp();
  // Auto by default: the 12-bit frame's top is white.
  QImage img = panel.render(QStringLiteral("fine"), f);
  EXPECT_EQ(grey(img, 255, 1), 255);  // 4080, above the 99.9th percentile
  EXPECT_LE(panel.levels(QStringLiteral("fine")).white, 4095.0);
  EXPECT_GE(panel.levels(QStringLiteral("fine")).white, 4000.0);
  // Typing a level turns auto off for that camera only and re-renders the same frame.
  auto* white = panel.findChild<QDoubleSpinBox*>(QStringLiteral("contrast_white"));
  auto* black = panel.findChild<QDoubleSpinBox*>(QStringLiteral("contrast_black"));
  auto* automatic = panel.findChild<QCheckBox*>(QStringLiteral("contrast_auto"));
  ASSERT_TRUE(white && black && automatic);
  black->setValue(0.0);
  white->setValue(2048.0);
  EXPECT_FALSE(automatic->isChecked());
  EXPECT_FALSE(panel.settings(QStringLiteral("fine")).automatic);
  EXPECT_TRUE(panel.settings(QStringLiteral("side")).automatic);
  img = panel.render(QStringLiteral("fine"), f);
  EXPECT_EQ(grey(img, 128, 1), 255);          // 2048 is white now
  EXPECT_NEAR(grey(img, 64, 1), 127.5, 0.5);  // 1024: half way
  EXPECT_DOUBLE_EQ(panel.levels(QStringLiteral("fine")).white, 2048.0);
  // Auto again: back to the frame's percentiles.
  automatic->setChecked(true);
  img = panel.render(QStringLiteral("fine"), f);
  EXPECT_LT(grey(img, 128, 1), 140);
}

}  // namespace
}  // namespace umanip
