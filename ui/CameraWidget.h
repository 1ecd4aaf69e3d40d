// SPDX-License-Identifier: GPL-3.0-or-later
// One live camera view: paints the newest frame scaled to fit (aspect kept), the engine's overlays
// in image pixel coordinates on top, and reports clicks in image pixels (for picking targets).
// Under the mouse: a crosshair and the cursor's position in px and, with a pixel size, in um from
// the image's corner; with a pixel size a scale bar of a round length (1, 2 or 5 x 10^k um).
// Zoom and pan: the mouse wheel zooms about the cursor (1x, the whole image fitted, to 32x), a drag
// with the middle button (or the left one when not picking targets) pans, a double click or the
// context menu's Reset view fits the image again. Every mapping between the widget and the image
// (clicks, the cursor's readout, overlays, the scale bar) goes through the one view transform.
#pragma once

#include <optional>

#include <QColor>
#include <QImage>
#include <QPointF>
#include <QRectF>
#include <QString>
#include <QVector>
#include <QWidget>

namespace umanip {

/// One overlay item in image pixel coordinates, as the view draws it.
struct ViewOverlay {
  enum class Kind { Point, Circle, Rect, Polyline, Text };
  Kind kind = Kind::Point;
  QVector<QPointF> points;  ///< Point/Text: 1; Circle: centre; Rect: 2 corners; Polyline: n
  double radius_px = 0.0;   ///< Circle radius; Point marker half-size
  QColor color = Qt::green;
  QString text;
};

/// GUI thread only.
class CameraWidget : public QWidget {
  Q_OBJECT
 public:
  explicit CameraWidget(QString camera, QString title, QWidget* parent = nullptr);

  /// Shows img (which must own its pixels) with the given overlays.
  void setFrame(const QImage& img, QVector<ViewOverlay> overlays = {});
  /// Overlays of the window's own (a panel's markers, e.g. the pattern's targets), drawn over the
  /// engine's until replaced; they stay across frames.
  void setExtraOverlays(QVector<ViewOverlay> overlays);
  /// The text drawn while there is no image ("waiting for frames", a fault).
  void setMessage(const QString& message);
  /// When on, a left click emits clicked(u_px, v_px) and the cursor becomes a cross.
  void setPicking(bool on);
  /// The pixel size at the object (um per px) for the scale bar and the cursor's um; 0: unknown.
  void setPixelSizeUm(double um_per_px);
  double pixelSizeUm() const { return m_umPerPx; }
  /// The cursor's position as the view prints it (empty when the mouse is not over the image).
  QString cursorText() const;
  /// The scale bar's length (0 without a pixel size or an image).
  double scaleBarUm() const;

  const QString& camera() const { return m_camera; }
  const QString& title() const { return m_title; }
  bool hasImage() const { return !m_image.isNull(); }
  const QImage& image() const { return m_image; }
  /// Widget position of an image pixel coordinate (for tests that click a target).
  QPointF widgetFromImage(QPointF image_px) const;
  QPointF imageFromWidget(QPointF widget_pos) const;

  /// The view's zoom over the fitted image (1: the whole image fits the widget).
  double zoom() const { return m_zoom; }
  /// Zooms by factor about a widget position (the image point under it stays under it); the zoom
  /// is kept in [1, kMaxZoom].
  void zoomAt(QPointF widget_pos, double factor);
  /// Moves the image by delta widget pixels.
  void panBy(QPointF delta);
  /// Back to the whole image fitted.
  void resetView();
  static constexpr double kMaxZoom = 32.0;
  /// Marks the view as being recorded (REC in its title; the context menu offers to stop).
  void setRecording(bool on);
  bool isRecording() const { return m_recording; }

  QSize sizeHint() const override { return {512, 384}; }

 signals:
  void clicked(double u_px, double v_px);
  /// The view's context menu asked for a snap of this camera.
  void snapRequested();
  /// The view's context menu asked to start (or stop) recording this camera.
  void recordRequested();

 protected:
  void paintEvent(QPaintEvent* event) override;
  void mousePressEvent(QMouseEvent* event) override;
  void contextMenuEvent(QContextMenuEvent* event) override;
  void mouseMoveEvent(QMouseEvent* event) override;
  void leaveEvent(QEvent* event) override;
  void wheelEvent(QWheelEvent* event) override;
  void mouseReleaseEvent(QMouseEvent* event) override;
  void mouseDoubleClickEvent(QMouseEvent* event) override;

 private:
  /// Where the whole image lies in the widget under the view's zoom and pan.
  QRectF imageRect() const;
  /// The image fitted to the widget (zoom 1, no pan).
  QRectF fitRect() const;
  /// Keeps the image covering the widget's middle: a pan never loses the image.
  void clampPan();

  QString m_camera;
  QString m_title;
  QString m_message;
  QImage m_image;
  QVector<ViewOverlay> m_overlays;
  QVector<ViewOverlay> m_extraOverlays;
  bool m_picking = false;
  double m_umPerPx = 0.0;
  std::optional<QPointF> m_cursor;  ///< image px under the mouse
  double m_zoom = 1.0;
  bool m_recording = false;
  QPointF m_pan;                      ///< widget px the zoomed image is moved from centred
  std::optional<QPointF> m_dragFrom;  ///< widget position of the last drag event
};

}  // namespace umanip
