// SPDX-License-Identifier: GPL-3.0-or-later
// The window's media on the simulated workstation: a view recorded to video holds every frame the
// camera delivered while it recorded (read back through OpenCV), with the frames' content; the
// force plot draws both sensors raw and smoothed with the supervisor's thresholds and exports to
// PNG, PDF and CSV in the run folder; the window has its icon.
#include <cmath>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <QAction>
#include <QDir>
#include <QFile>
#include <QIcon>
#include <QImage>
#include <QTextStream>
#include <qcustomplot.h>

#include "tests/ui/WindowBench.h"
#include "ui/CameraWidget.h"
#include "ui/PlotPanel.h"
#include "ui/VideoRecorder.h"

namespace umanip {
namespace {

using MediaTest = WindowBench;

/// Every frame of a video file, decoded by OpenCV's own Motion-JPEG reader.
std::vector<cv::Mat> readVideo(const QString& path) {
  cv::VideoCapture cap(path.toStdString(), cv::CAP_OPENCV_MJPEG);
  std::vector<cv::Mat> frames;
  cv::Mat f;
  while (cap.isOpened() && cap.read(f)) {
    frames.push_back(f.clone());
  }
  return frames;
}

TEST_F(MediaTest, ARecordedViewHoldsEveryFrameTheCameraDeliveredWhileRecording) {
  VideoRecorder* rec = window->recorder();
  ASSERT_NE(rec, nullptr);
  EXPECT_EQ(rec->dir(), dir.filePath(QStringLiteral("videos")));
  const std::uint64_t seq0 = bridge->snapshot()->cameras.at("fine").frame->sequence;
  window->toggleRecording(QStringLiteral("fine"));
  ASSERT_TRUE(rec->isRecording(QStringLiteral("fine")));
  EXPECT_TRUE(window->view(QStringLiteral("fine"))->isRecording());
  EXPECT_TRUE(window->recordAction()->isChecked());
  for (int i = 0; i < 25; ++i) {
    step(1);  // the window sees every tick (one poll each)
  }
  const FramePtr last = bridge->snapshot()->cameras.at("fine").frame;
  const std::uint64_t delivered = last->sequence - seq0 + 1;  // the first one on screen, too
  EXPECT_EQ(rec->skipped(QStringLiteral("fine")), 0u);
  window->toggleRecording(QStringLiteral("fine"));
  EXPECT_FALSE(rec->isRecording(QStringLiteral("fine")));
  EXPECT_FALSE(window->recordAction()->isChecked());

  const QStringList files = QDir(rec->dir()).entryList({QStringLiteral("fine-*.avi")}, QDir::Files);
  ASSERT_EQ(files.size(), 1);
  const std::vector<cv::Mat> frames = readVideo(QDir(rec->dir()).filePath(files.front()));
  ASSERT_EQ(frames.size(), delivered);
  EXPECT_GE(delivered, 25u);
  // The last frame is the camera's last (Motion-JPEG is lossy: a few grey levels on average).
  cv::Mat grey;
  if (frames.back().channels() == 3) {
    cv::cvtColor(frames.back(), grey, cv::COLOR_BGR2GRAY);
  } else {
    grey = frames.back();
  }
  ASSERT_EQ(grey.cols, last->image.cols);
  ASSERT_EQ(grey.rows, last->image.rows);
  cv::Mat diff;
  cv::absdiff(grey, last->image, diff);
  EXPECT_LT(cv::mean(diff)[0], 3.0);
}

TEST_F(MediaTest, TheRecordActionRecordsEveryView) {
  QAction* record = window->findChild<QAction*>(QStringLiteral("record"));
  ASSERT_NE(record, nullptr);
  record->trigger();
  EXPECT_EQ(window->recorder()->recording().size(), 3);
  for (int i = 0; i < 10; ++i) {
    step(1);
  }
  record->trigger();
  EXPECT_TRUE(window->recorder()->recording().isEmpty());
  const QStringList files = QDir(window->videoDir()).entryList({QStringLiteral("*.avi")});
  ASSERT_EQ(files.size(), 3);
  for (const QString& f : files) {
    EXPECT_GE(readVideo(QDir(window->videoDir()).filePath(f)).size(), 10u) << f.toStdString();
  }
}

TEST_F(MediaTest, TheForcePlotDrawsBothSensorsSmoothedWithTheThresholdsAndExports) {
  for (int i = 0; i < 60; ++i) {
    step(1);  // two seconds of force samples, every tick's seen by the window
  }
  PlotPanel* plots = window->plotPanel();
  ASSERT_NE(plots, nullptr);
  const QStringList sensors = plots->sensors();
  ASSERT_TRUE(sensors.contains(QStringLiteral("probe")));
  ASSERT_TRUE(sensors.contains(QStringLiteral("gripper")));
  const SafetyConfig& safety = rig->engine().supervisor().config();
  for (const QString& name : sensors) {
    const ForceLimits& lim = safety.force.at(name.toStdString());
    EXPECT_DOUBLE_EQ(plots->warnLevel(name), lim.warn_uN);
    EXPECT_DOUBLE_EQ(plots->stopLevel(name), lim.stop_uN);
    EXPECT_GT(lim.warn_uN, 0.0);
  }
  // The probe's raw samples are noisy about a still load; the smoothed trace follows their mean
  // with much less scatter (an average over 50 ms of 1 kHz samples).
  QCPGraph* raw = plots->rawGraph(QStringLiteral("probe"));
  QCPGraph* smooth = plots->smoothGraph(QStringLiteral("probe"));
  ASSERT_TRUE(raw && smooth);
  ASSERT_EQ(raw->dataCount(), smooth->dataCount());
  ASSERT_GT(raw->dataCount(), 500);
  auto stats = [](QCPGraph* g, int from) {
    double s = 0.0, s2 = 0.0;
    const int n = g->dataCount() - from;
    for (int i = from; i < g->dataCount(); ++i) {
      const double v = g->data()->at(i)->value;
      s += v;
      s2 += v * v;
    }
    const double mean = s / n;
    return std::make_pair(mean, std::sqrt(std::max(0.0, s2 / n - mean * mean)));
  };
  const int from = raw->dataCount() / 2;  // after the smoothing's start
  const auto [rawMean, rawStd] = stats(raw, from);
  const auto [smoothMean, smoothStd] = stats(smooth, from);
  ASSERT_GT(rawStd, 0.0);
  EXPECT_LT(smoothStd, 0.3 * rawStd);
  EXPECT_NEAR(smoothMean, rawMean, rawStd);

  const QStringList written = window->exportPlots();
  const QDir plotDir(dir.filePath(QStringLiteral("plots")));
  EXPECT_EQ(window->plotDir(), plotDir.path());
  for (const char* f : {"force.png", "force.pdf", "force.csv"}) {
    EXPECT_TRUE(written.contains(plotDir.filePath(QLatin1String(f)))) << f;
  }
  EXPECT_FALSE(QImage(plotDir.filePath(QStringLiteral("force.png"))).isNull());
  QFile pdf(plotDir.filePath(QStringLiteral("force.pdf")));
  ASSERT_TRUE(pdf.open(QIODevice::ReadOnly));
  EXPECT_TRUE(pdf.read(5).startsWith("%PDF"));
  QFile csv(plotDir.filePath(QStringLiteral("force.csv")));
  ASSERT_TRUE(csv.open(QIODevice::ReadOnly | QIODevice::Text));
  QTextStream in(&csv);
  EXPECT_EQ(in.readLine(), QStringLiteral("t_s,sensor,raw_uN,smoothed_uN"));
  std::map<QString, int> rows;
  while (!in.atEnd()) {
    const QStringList cells = in.readLine().split(QLatin1Char(','));
    ASSERT_EQ(cells.size(), 4);
    ++rows[cells[1]];
  }
  for (const QString& name : sensors) {
    EXPECT_EQ(rows[name], plots->rawGraph(name)->dataCount()) << name.toStdString();
  }
}

TEST_F(MediaTest, TheWindowHasItsIcon) {
  const QIcon icon = window->windowIcon();
  ASSERT_FALSE(icon.isNull());
  const QImage img = icon.pixmap(64, 64).toImage();
  ASSERT_FALSE(img.isNull());
  // The SVG was rendered (not an empty pixmap): some pixels are opaque.
  int opaque = 0;
  for (int y = 0; y < img.height(); ++y) {
    for (int x = 0; x < img.width(); ++x) {
      opaque += qAlpha(img.pixel(x, y)) > 0 ? 1 : 0;
    }
  }
  EXPECT_GT(opaque, 64 * 64 / 10);
}

}  // namespace
}  // namespace umanip
