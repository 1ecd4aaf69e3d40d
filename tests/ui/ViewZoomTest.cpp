// SPDX-License-Identifier: GPL-3.0-or-later
// Zoom and pan of a camera view: the wheel zooms about the cursor (the image point under it stays),
// a middle-button drag pans, a double click fits the image again; clicks (the servo's targets) and
// the cursor's readout map to the right image pixel under any zoom and pan, computed here from the
// geometry alone (the image fitted, then scaled about the cursor, then moved).
#include <gtest/gtest.h>

#include <QApplication>
#include <QMouseEvent>
#include <QSignalSpy>
#include <QTest>
#include <QWheelEvent>

#include "ui/CameraWidget.h"

namespace umanip {
namespace {

constexpr int kImageW = 1024, kImageH = 768;
constexpr int kWidgetW = 800, kWidgetH = 600;  // the same aspect: the image fills the widget
constexpr double kFit = 800.0 / 1024.0;        // widget px per image px at zoom 1

void wheel(QWidget& w, QPointF at, int notches) {
  QWheelEvent e(at, w.mapToGlobal(at), QPoint(), QPoint(0, 120 * notches), Qt::NoButton,
                Qt::NoModifier, Qt::NoScrollPhase, false);
  QApplication::sendEvent(&w, &e);
}

void send(QWidget& w, QEvent::Type type, QPointF at, Qt::MouseButton button,
          Qt::MouseButtons buttons) {
  QMouseEvent e(type, at, w.mapToGlobal(at), button, buttons, Qt::NoModifier);
  QApplication::sendEvent(&w, &e);
}

class ViewZoomTest : public ::testing::Test {
 protected:
  void SetUp() override {
    QImage img(kImageW, kImageH, QImage::Format_Grayscale8);
    img.fill(128);
    view.setFrame(img);
    view.resize(kWidgetW, kWidgetH);
    view.show();
    ASSERT_TRUE(QTest::qWaitForWindowExposed(&view));
  }
  CameraWidget view{QStringLiteral("fine"), QStringLiteral("fine")};
};

void expectNear(QPointF a, QPointF b, double tol = 1e-6) {
  EXPECT_NEAR(a.x(), b.x(), tol);
  EXPECT_NEAR(a.y(), b.y(), tol);
}

TEST_F(ViewZoomTest, WheelZoomsAboutTheCursorAndClicksMapToTheImageUnderAnyZoomAndPan) {
  const QPointF p(300, 200), q(500, 400);
  const QPointF under = p / kFit;  // (384, 256): the fitted image starts at the widget's corner
  expectNear(view.imageFromWidget(p), under);

  wheel(view, p, 2);  // two notches: 1.25^2
  const double z = 1.25 * 1.25;
  EXPECT_NEAR(view.zoom(), z, 1e-12);
  expectNear(view.imageFromWidget(p), under);  // the point under the cursor stays
  const QPointF atQ = under + (q - p) / (kFit * z);
  expectNear(view.imageFromWidget(q), atQ);
  expectNear(view.widgetFromImage(atQ), q);

  // A click picks the image pixel under it (what servo-to-click sends).
  view.setPicking(true);
  QSignalSpy clicks(&view, &CameraWidget::clicked);
  QTest::mouseClick(&view, Qt::LeftButton, Qt::NoModifier, q.toPoint());
  ASSERT_EQ(clicks.size(), 1);
  EXPECT_NEAR(clicks[0][0].toDouble(), atQ.x(), 1e-6);
  EXPECT_NEAR(clicks[0][1].toDouble(), atQ.y(), 1e-6);
  // The cursor's readout says the same pixel.
  send(view, QEvent::MouseMove, q, Qt::NoButton, Qt::NoButton);
  EXPECT_TRUE(view.cursorText().startsWith(
      QStringLiteral("%1, %2 px").arg(atQ.x(), 0, 'f', 1).arg(atQ.y(), 0, 'f', 1)))
      << view.cursorText().toStdString();

  // A middle-button drag by d moves the image by d: the pixel under q is then d / scale back.
  const QPointF d(40, -30);
  send(view, QEvent::MouseButtonPress, q, Qt::MiddleButton, Qt::MiddleButton);
  send(view, QEvent::MouseMove, q + d, Qt::NoButton, Qt::MiddleButton);
  send(view, QEvent::MouseButtonRelease, q + d, Qt::MiddleButton, Qt::NoButton);
  const QPointF panned = atQ - d / (kFit * z);
  expectNear(view.imageFromWidget(q), panned);
  clicks.clear();
  QTest::mouseClick(&view, Qt::LeftButton, Qt::NoModifier, q.toPoint());
  ASSERT_EQ(clicks.size(), 1);
  EXPECT_NEAR(clicks[0][0].toDouble(), panned.x(), 1e-6);
  EXPECT_NEAR(clicks[0][1].toDouble(), panned.y(), 1e-6);

  // A click outside the image is no target, even zoomed (the image is larger than the widget, so
  // every widget point is inside it here); back to fit, the corner maps to the image's corner.
  view.setPicking(false);
  QTest::mouseDClick(&view, Qt::LeftButton, Qt::NoModifier, q.toPoint());
  EXPECT_DOUBLE_EQ(view.zoom(), 1.0);
  expectNear(view.imageFromWidget(p), under);
  expectNear(view.imageFromWidget(QPointF(0, 0)), QPointF(0, 0));
}

TEST_F(ViewZoomTest, ZoomStaysInItsRangeAndPanNeverLosesTheImage) {
  const QPointF c(kWidgetW / 2.0, kWidgetH / 2.0);
  wheel(view, c, -3);  // out from the fit: stays fitted
  EXPECT_DOUBLE_EQ(view.zoom(), 1.0);
  view.panBy(QPointF(100, 100));  // no pan at zoom 1
  expectNear(view.imageFromWidget(QPointF(0, 0)), QPointF(0, 0));
  wheel(view, c, 40);
  EXPECT_DOUBLE_EQ(view.zoom(), CameraWidget::kMaxZoom);
  // However far it is dragged, the widget's centre still shows a pixel of the image.
  view.panBy(QPointF(1e6, -1e6));
  const QPointF at = view.imageFromWidget(c);
  EXPECT_GE(at.x(), 0.0);
  EXPECT_LE(at.x(), kImageW);
  EXPECT_GE(at.y(), 0.0);
  EXPECT_LE(at.y(), kImageH);
  view.resetView();
  EXPECT_DOUBLE_EQ(view.zoom(), 1.0);
}

TEST_F(ViewZoomTest, TheScaleBarFitsTheVisiblePart) {
  view.setPixelSizeUm(2.0);
  // A fifth of the 1024 px image is 409.6 um: the longest round length below is 200 um.
  EXPECT_DOUBLE_EQ(view.scaleBarUm(), 200.0);
  view.zoomAt(QPointF(kWidgetW / 2.0, kWidgetH / 2.0), 4.0);
  // 256 px visible: a fifth is 102.4 um, so 100 um.
  EXPECT_DOUBLE_EQ(view.scaleBarUm(), 100.0);
}

}  // namespace
}  // namespace umanip
