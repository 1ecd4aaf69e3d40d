// SPDX-License-Identifier: GPL-3.0-or-later
// Snaps: the TIFF a snap records has the frame (its bit depth and every pixel) and its metadata
// (an ImageJ description with the camera, time, exposure, zoom, stage positions and the pixel size
// from the engine's image Jacobian, which is the simulator's to the calibration's accuracy; the
// resolution tags in pixels per micron). Read back with libtiff.
#include <cmath>
#include <cstring>
#include <tiffio.h>

#include <QAction>
#include <QDir>
#include <QFileInfo>
#include <QRegularExpression>

#include "tests/ui/WindowBench.h"
#include "ui/CameraWidget.h"
#include "ui/Snap.h"

namespace umanip {
namespace {

struct ReadTiff {
  int width = 0, height = 0, bits = 0;
  std::vector<std::uint8_t> data;  ///< rows packed
  QString description;
  float xres = 0, yres = 0;
  std::uint16_t resunit = 0;
};

ReadTiff readTiff(const QString& path) {
  ReadTiff r;
  TIFF* t = TIFFOpen(QFile::encodeName(path).constData(), "r");
  if (!t) {
    return r;
  }
  std::uint32_t w = 0, h = 0;
  std::uint16_t bits = 0;
  TIFFGetField(t, TIFFTAG_IMAGEWIDTH, &w);
  TIFFGetField(t, TIFFTAG_IMAGELENGTH, &h);
  TIFFGetField(t, TIFFTAG_BITSPERSAMPLE, &bits);
  char* desc = nullptr;
  if (TIFFGetField(t, TIFFTAG_IMAGEDESCRIPTION, &desc) && desc) {
    r.description = QString::fromUtf8(desc);
  }
  TIFFGetField(t, TIFFTAG_XRESOLUTION, &r.xres);
  TIFFGetField(t, TIFFTAG_YRESOLUTION, &r.yres);
  TIFFGetField(t, TIFFTAG_RESOLUTIONUNIT, &r.resunit);
  r.width = static_cast<int>(w);
  r.height = static_cast<int>(h);
  r.bits = bits;
  const auto line = static_cast<std::size_t>(TIFFScanlineSize(t));
  r.data.resize(line * h);
  for (std::uint32_t y = 0; y < h; ++y) {
    TIFFReadScanline(t, r.data.data() + y * line, y, 0);
  }
  TIFFClose(t);
  return r;
}

/// The value of a "key=value" line of an ImageJ description.
QString value(const QString& description, const QString& key) {
  for (const QString& l : description.split(QLatin1Char('\n'))) {
    if (l.startsWith(key + QLatin1Char('='))) {
      return l.mid(key.size() + 1);
    }
  }
  return {};
}

bool samePixels(const ReadTiff& r, const cv::Mat& m) {
  const std::size_t row = m.elemSize() * static_cast<std::size_t>(m.cols);
  if (r.data.size() != row * static_cast<std::size_t>(m.rows)) {
    return false;
  }
  for (int y = 0; y < m.rows; ++y) {
    if (std::memcmp(r.data.data() + row * static_cast<std::size_t>(y), m.ptr(y), row) != 0) {
      return false;
    }
  }
  return true;
}

TEST(Snap, ASixteenBitFrameKeepsItsBitsAndItsMetadata) {
  QTemporaryDir dir;
  ASSERT_TRUE(dir.isValid());
  Frame f;
  f.image = cv::Mat(48, 64, CV_16UC1);
  for (int y = 0; y < 48; ++y) {
    for (int x = 0; x < 64; ++x) {
      f.image.at<std::uint16_t>(y, x) = static_cast<std::uint16_t>((x * 64 + y) % 4096);  // 12 bits
    }
  }
  SnapInfo info;
  info.camera = QStringLiteral("fine");
  info.t_s = 12.5;
  info.sequence = 375;
  info.exposure_us = 8000;
  info.gain_db = 3;
  info.zoom = 2.5;
  info.um_per_px = 1.55;
  info.pixel_size_source = QStringLiteral("image Jacobian fine/probe");
  info.stages_um = {{"probe", {7500.25, 7499.5, 7000}}, {"sample", {1, 2, 0.5}}};
  info.utc = QStringLiteral("2026-12-18T12:00:00.000Z");
  const QString path = dir.filePath(QStringLiteral("a.tif"));
  ASSERT_EQ(writeSnapTiff(path, f, info), QString());
  const ReadTiff r = readTiff(path);
  EXPECT_EQ(r.width, 64);
  EXPECT_EQ(r.height, 48);
  EXPECT_EQ(r.bits, 16);
  EXPECT_TRUE(samePixels(r, f.image));
  EXPECT_TRUE(r.description.startsWith(QStringLiteral("ImageJ=")));
  EXPECT_EQ(value(r.description, QStringLiteral("unit")), QStringLiteral("micron"));
  EXPECT_EQ(value(r.description, QStringLiteral("micromanip.camera")), QStringLiteral("fine"));
  EXPECT_EQ(value(r.description, QStringLiteral("micromanip.t_s")), QStringLiteral("12.5"));
  EXPECT_EQ(value(r.description, QStringLiteral("micromanip.exposure_us")), QStringLiteral("8000"));
  EXPECT_EQ(value(r.description, QStringLiteral("micromanip.zoom")), QStringLiteral("2.5"));
  EXPECT_EQ(value(r.description, QStringLiteral("micromanip.pixel_size_um")),
            QStringLiteral("1.55"));
  EXPECT_EQ(value(r.description, QStringLiteral("micromanip.stage.probe_um")),
            QStringLiteral("7500.25,7499.5,7000"));
  EXPECT_EQ(value(r.description, QStringLiteral("micromanip.stage.sample_um")),
            QStringLiteral("1,2,0.5"));
  EXPECT_NEAR(r.xres, 1.0 / 1.55, 1e-6);
  EXPECT_NEAR(r.yres, 1.0 / 1.55, 1e-6);
  EXPECT_EQ(r.resunit, RESUNIT_NONE);
  // An unsupported frame is refused, naming the file, and leaves none.
  Frame rgb;
  rgb.image = cv::Mat(2, 2, CV_8UC3);
  const QString bad = dir.filePath(QStringLiteral("b.tif"));
  EXPECT_TRUE(writeSnapTiff(bad, rgb, info).contains(bad));
  EXPECT_FALSE(QFileInfo::exists(bad));
}

using SnapWindowTest = WindowBench;

TEST_F(SnapWindowTest, TheSnapActionRecordsEveryViewIntoTheRunFolder) {
  // With the image Jacobian measured, the snap knows the pixel size.
  auto j = rig->session->ensureJacobian("fine", "probe");
  ASSERT_TRUE(j) << j.status().toString();
  step(2);
  auto* action = window->findChild<QAction*>(QStringLiteral("snap"));
  ASSERT_NE(action, nullptr);
  action->trigger();
  const SnapshotPtr s = bridge->snapshot();
  const QDir snaps(dir.filePath(QStringLiteral("snaps")));
  EXPECT_EQ(window->snapDir(), snaps.path());
  const QStringList files = snaps.entryList({QStringLiteral("*.tif")}, QDir::Files);
  ASSERT_EQ(files.size(), 3) << files.join(' ').toStdString();
  for (const char* cam : {"fine", "coarse", "side"}) {
    const FramePtr& frame = s->cameras.at(cam).frame;
    ASSERT_TRUE(frame);
    const QStringList mine = files.filter(QRegularExpression(QStringLiteral("^%1-").arg(cam)));
    ASSERT_EQ(mine.size(), 1) << cam;
    const ReadTiff r = readTiff(snaps.filePath(mine[0]));
    EXPECT_EQ(r.width, frame->image.cols) << cam;
    EXPECT_EQ(r.height, frame->image.rows) << cam;
    EXPECT_EQ(r.bits, frame->image.depth() == CV_16U ? 16 : 8) << cam;
    EXPECT_TRUE(samePixels(r, frame->image)) << cam;
    EXPECT_EQ(value(r.description, QStringLiteral("micromanip.camera")), QLatin1String(cam));
    EXPECT_DOUBLE_EQ(value(r.description, QStringLiteral("micromanip.t_s")).toDouble(),
                     toSeconds(frame->timestamp));
    EXPECT_DOUBLE_EQ(value(r.description, QStringLiteral("micromanip.exposure_us")).toDouble(),
                     frame->exposure_us);
    EXPECT_DOUBLE_EQ(value(r.description, QStringLiteral("micromanip.zoom")).toDouble(),
                     s->optics->zoom);
    const QStringList probe =
        value(r.description, QStringLiteral("micromanip.stage.probe_um")).split(',');
    ASSERT_EQ(probe.size(), 3);
    for (int k = 0; k < 3; ++k) {
      EXPECT_NEAR(probe[k].toDouble(),
                  s->stages.at("probe").position_um[static_cast<std::size_t>(k)], 1e-6);
    }
  }
  // The fine view's pixel size is the Jacobian's, which is the simulator's to its 0.1 %.
  const QStringList fine = files.filter(QRegularExpression(QStringLiteral("^fine-")));
  const ReadTiff r = readTiff(snaps.filePath(fine[0]));
  const double um_per_px =
      value(r.description, QStringLiteral("micromanip.pixel_size_um")).toDouble();
  const double truth = rig->world->cameraTruth("fine").um_per_px;
  EXPECT_NEAR(um_per_px, truth, 2e-3 * truth);
  EXPECT_EQ(value(r.description, QStringLiteral("unit")), QStringLiteral("micron"));
  EXPECT_NEAR(r.xres, 1.0 / um_per_px, 1e-4 / um_per_px);
  // The coarse view has no Jacobian here: no pixel size claimed.
  const QStringList coarse = files.filter(QRegularExpression(QStringLiteral("^coarse-")));
  EXPECT_TRUE(value(readTiff(snaps.filePath(coarse[0])).description,
                    QStringLiteral("micromanip.pixel_size_um"))
                  .isEmpty());
}

}  // namespace
}  // namespace umanip

namespace umanip {
namespace {

TEST_F(SnapWindowTest, TheViewsShowTheCursorInPxAndUmAndAScaleBar) {
  auto j = rig->session->ensureJacobian("fine", "probe");
  ASSERT_TRUE(j) << j.status().toString();
  step(2);
  CameraWidget* fine = window->view(QStringLiteral("fine"));
  CameraWidget* coarse = window->view(QStringLiteral("coarse"));
  ASSERT_TRUE(fine->hasImage() && coarse->hasImage());
  const double s = fine->pixelSizeUm();
  const double truth = rig->world->cameraTruth("fine").um_per_px;
  EXPECT_NEAR(s, truth, 2e-3 * truth);
  EXPECT_DOUBLE_EQ(coarse->pixelSizeUm(), 0.0);  // no Jacobian for the coarse camera here

  const QPoint w = fine->widgetFromImage(QPointF(300.0, 200.0)).toPoint();
  QTest::mouseMove(fine, w);
  const QPointF px = fine->imageFromWidget(QPointF(w));
  EXPECT_EQ(fine->cursorText(), QStringLiteral("%1, %2 px  |  %3, %4 um")
                                    .arg(px.x(), 0, 'f', 1)
                                    .arg(px.y(), 0, 'f', 1)
                                    .arg(px.x() * s, 0, 'f', 1)
                                    .arg(px.y() * s, 0, 'f', 1));
  QTest::mouseMove(coarse, coarse->widgetFromImage(QPointF(50.0, 60.0)).toPoint());
  EXPECT_TRUE(coarse->cursorText().endsWith(QStringLiteral(" px")))
      << coarse->cursorText().toStdString();

  // The scale bar: a round length within a fifth of the image, the next round one too long.
  const double bar = fine->scaleBarUm();
  const double fifth = 0.2 * fine->image().width() * s;
  EXPECT_GT(bar, 0.0);
  EXPECT_LE(bar, fifth);
  EXPECT_GT(bar * 2.5, fifth);
  const double mantissa = bar / std::pow(10.0, std::floor(std::log10(bar)));
  EXPECT_TRUE(std::abs(mantissa - 1) < 1e-9 || std::abs(mantissa - 2) < 1e-9 ||
              std::abs(mantissa - 5) < 1e-9)
      << bar;
  EXPECT_DOUBLE_EQ(coarse->scaleBarUm(), 0.0);
}

}  // namespace
}  // namespace umanip
