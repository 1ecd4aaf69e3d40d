// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/CameraWidget.h"

#include <algorithm>
#include <cmath>

#include <QContextMenuEvent>
#include <QMenu>
#include <QMouseEvent>
#include <QPaintEvent>
#include <QPainter>
#include <QPainterPath>
#include <QWheelEvent>

namespace umanip {

CameraWidget::CameraWidget(QString camera, QString title, QWidget* parent)
    : QWidget(parent),
      m_camera(std::move(camera)),
      m_title(std::move(title)),
      m_message(tr("waiting for frames")) {
  setMinimumSize(160, 120);
  setSizePolicy(QSizePolicy::Expanding, QSizePolicy::Expanding);
  setMouseTracking(true);  // the cursor's position without a button pressed
}

void CameraWidget::setPixelSizeUm(double um_per_px) {
  const double v = std::isfinite(um_per_px) && um_per_px > 0.0 ? um_per_px : 0.0;
  if (v != m_umPerPx) {
    m_umPerPx = v;
    update();
  }
}

QString CameraWidget::cursorText() const {
  if (!m_cursor || m_image.isNull()) {
    return {};
  }
  QString t =
      QStringLiteral("%1, %2 px").arg(m_cursor->x(), 0, 'f', 1).arg(m_cursor->y(), 0, 'f', 1);
  if (m_umPerPx > 0.0) {
    t += QStringLiteral("  |  %1, %2 um")
             .arg(m_cursor->x() * m_umPerPx, 0, 'f', 1)
             .arg(m_cursor->y() * m_umPerPx, 0, 'f', 1);
  }
  return t;
}

double CameraWidget::scaleBarUm() const {
  if (m_umPerPx <= 0.0 || m_image.isNull()) {
    return 0.0;
  }
  // The longest round length that fits in a fifth of the image's visible width.
  const double visible_px =
      std::min<double>(m_image.width(), width() * m_image.width() / imageRect().width());
  const double max_um = 0.2 * visible_px * m_umPerPx;
  double best = 0.0;
  for (double decade = 1e-3; decade <= 1e6; decade *= 10.0) {
    for (double m : {1.0, 2.0, 5.0}) {
      if (m * decade <= max_um) {
        best = m * decade;
      }
    }
  }
  return best;
}

void CameraWidget::mouseMoveEvent(QMouseEvent* event) {
  if (m_dragFrom && (event->buttons() & (Qt::LeftButton | Qt::MiddleButton))) {
    panBy(event->position() - *m_dragFrom);
    m_dragFrom = event->position();
  }
  const QPointF p = imageFromWidget(event->position());
  const bool inside = !m_image.isNull() && p.x() >= 0 && p.y() >= 0 && p.x() < m_image.width() &&
                      p.y() < m_image.height();
  m_cursor = inside ? std::optional<QPointF>(p) : std::nullopt;
  update();
  QWidget::mouseMoveEvent(event);
}

void CameraWidget::leaveEvent(QEvent* event) {
  m_cursor.reset();
  update();
  QWidget::leaveEvent(event);
}

void CameraWidget::setExtraOverlays(QVector<ViewOverlay> overlays) {
  m_extraOverlays = std::move(overlays);
  update();
}

void CameraWidget::setFrame(const QImage& img, QVector<ViewOverlay> overlays) {
  m_image = img;
  m_overlays = std::move(overlays);
  update();
}

void CameraWidget::setMessage(const QString& message) {
  m_message = message;
  if (!message.isEmpty()) {
    m_image = QImage();
  }
  update();
}

void CameraWidget::setPicking(bool on) {
  m_picking = on;
  setCursor(on ? Qt::CrossCursor : Qt::ArrowCursor);
}

QRectF CameraWidget::fitRect() const {
  if (m_image.isNull()) {
    return QRectF(rect());
  }
  QSizeF s = QSizeF(m_image.size()).scaled(QSizeF(size()), Qt::KeepAspectRatio);
  return {(width() - s.width()) / 2.0, (height() - s.height()) / 2.0, s.width(), s.height()};
}

QRectF CameraWidget::imageRect() const {
  const QRectF fit = fitRect();
  if (m_image.isNull()) {
    return fit;
  }
  const QSizeF s = fit.size() * m_zoom;
  return {fit.center().x() - s.width() / 2.0 + m_pan.x(),
          fit.center().y() - s.height() / 2.0 + m_pan.y(), s.width(), s.height()};
}

void CameraWidget::clampPan() {
  if (m_zoom <= 1.0) {
    m_pan = {};
    return;
  }
  // The image's centre may move at most half the zoomed size from the widget's centre: the image
  // always covers the widget's middle.
  const QSizeF half = fitRect().size() * m_zoom / 2.0;
  m_pan.setX(std::clamp(m_pan.x(), -half.width(), half.width()));
  m_pan.setY(std::clamp(m_pan.y(), -half.height(), half.height()));
}

void CameraWidget::zoomAt(QPointF widget_pos, double factor) {
  if (m_image.isNull() || !(factor > 0.0) || !std::isfinite(factor)) {
    return;
  }
  const QPointF under = imageFromWidget(widget_pos);
  const double z = std::clamp(m_zoom * factor, 1.0, kMaxZoom);
  if (z == m_zoom) {
    return;
  }
  m_zoom = z;
  m_pan = {};
  // Move the image so that the point that was under widget_pos is under it again.
  m_pan = widget_pos - widgetFromImage(under);
  clampPan();
  update();
}

void CameraWidget::panBy(QPointF delta) {
  m_pan += delta;
  clampPan();
  update();
}

void CameraWidget::resetView() {
  m_zoom = 1.0;
  m_pan = {};
  update();
}

void CameraWidget::wheelEvent(QWheelEvent* event) {
  const double steps = event->angleDelta().y() / 120.0;  // one notch: 15 degrees
  if (steps == 0.0 || m_image.isNull()) {
    QWidget::wheelEvent(event);
    return;
  }
  zoomAt(event->position(), std::pow(1.25, steps));
  event->accept();
}

void CameraWidget::mouseReleaseEvent(QMouseEvent* event) {
  m_dragFrom.reset();
  QWidget::mouseReleaseEvent(event);
}

void CameraWidget::mouseDoubleClickEvent(QMouseEvent* event) {
  if (event->button() == Qt::LeftButton && !m_picking) {
    resetView();
    return;
  }
  QWidget::mouseDoubleClickEvent(event);
}

QPointF CameraWidget::widgetFromImage(QPointF image_px) const {
  if (m_image.isNull()) {
    return image_px;
  }
  QRectF r = imageRect();
  double s = r.width() / m_image.width();
  return {r.left() + image_px.x() * s, r.top() + image_px.y() * s};
}

QPointF CameraWidget::imageFromWidget(QPointF widget_pos) const {
  if (m_image.isNull()) {
    return widget_pos;
  }
  QRectF r = imageRect();
  double s = m_image.width() / r.width();
  return {(widget_pos.x() - r.left()) * s, (widget_pos.y() - r.top()) * s};
}

void CameraWidget::mousePressEvent(QMouseEvent* event) {
  const bool pan =
      event->button() == Qt::MiddleButton || (event->button() == Qt::LeftButton && !m_picking);
  if (pan && !m_image.isNull()) {
    m_dragFrom = event->position();
    return;
  }
  if (!m_picking || m_image.isNull() || event->button() != Qt::LeftButton) {
    QWidget::mousePressEvent(event);
    return;
  }
  QPointF p = imageFromWidget(event->position());
  if (p.x() < 0 || p.y() < 0 || p.x() >= m_image.width() || p.y() >= m_image.height()) {
    return;  // outside the image: not a target
  }
  emit clicked(p.x(), p.y());
}

void CameraWidget::contextMenuEvent(QContextMenuEvent* event) {
  QMenu menu(this);
  QAction* snap = menu.addAction(tr("Snap this view (TIFF)"));
  snap->setEnabled(!m_image.isNull());
  connect(snap, &QAction::triggered, this, &CameraWidget::snapRequested);
  QAction* record =
      menu.addAction(m_recording ? tr("Stop recording this view") : tr("Record this view (video)"));
  record->setEnabled(m_recording || !m_image.isNull());
  connect(record, &QAction::triggered, this, &CameraWidget::recordRequested);
  QAction* reset = menu.addAction(tr("Reset view (fit the image)"));
  reset->setEnabled(m_zoom != 1.0);
  connect(reset, &QAction::triggered, this, &CameraWidget::resetView);
  menu.exec(event->globalPos());
}

void CameraWidget::paintEvent(QPaintEvent* /*event*/) {
  QPainter p(this);
  p.fillRect(rect(), QColor(24, 24, 28));
  if (!m_image.isNull()) {
    QRectF r = imageRect();
    // Only the image's visible part is drawn (a zoomed view scales a small source rectangle);
    // pixels are drawn as squares above 2 screen pixels per image pixel, so they can be counted.
    const QRectF visible = r.intersected(QRectF(rect()));
    if (!visible.isEmpty()) {
      const QRectF src(imageFromWidget(visible.topLeft()), imageFromWidget(visible.bottomRight()));
      p.setRenderHint(QPainter::SmoothPixmapTransform, r.width() / m_image.width() < 2.0);
      p.drawImage(visible, m_image, src);
    }
    p.setRenderHint(QPainter::Antialiasing, true);
    p.save();
    p.translate(r.topLeft());
    double s = r.width() / m_image.width();
    p.scale(s, s);
    QVector<ViewOverlay> all = m_overlays;
    all += m_extraOverlays;
    for (const ViewOverlay& o : all) {
      QPen pen(o.color);
      pen.setCosmetic(true);
      pen.setWidthF(1.5);
      p.setPen(pen);
      p.setBrush(Qt::NoBrush);
      switch (o.kind) {
        case ViewOverlay::Kind::Point:
          if (!o.points.isEmpty()) {
            double h = o.radius_px > 0 ? o.radius_px : 6.0 / s;
            QPointF c = o.points.front();
            p.drawLine(c - QPointF(h, 0), c + QPointF(h, 0));
            p.drawLine(c - QPointF(0, h), c + QPointF(0, h));
          }
          break;
        case ViewOverlay::Kind::Circle:
          if (!o.points.isEmpty()) {
            p.drawEllipse(o.points.front(), o.radius_px, o.radius_px);
          }
          break;
        case ViewOverlay::Kind::Rect:
          if (o.points.size() >= 2) {
            p.drawRect(QRectF(o.points[0], o.points[1]).normalized());
          }
          break;
        case ViewOverlay::Kind::Polyline:
          if (o.points.size() >= 2) {
            p.drawPolyline(o.points.constData(), static_cast<int>(o.points.size()));
          }
          break;
        case ViewOverlay::Kind::Text:
          if (!o.points.isEmpty()) {
            p.save();
            p.resetTransform();
            p.drawText(widgetFromImage(o.points.front()), o.text);
            p.restore();
          }
          break;
      }
    }
    p.restore();
    const QRectF r2 = imageRect().intersected(QRectF(rect()));
    if (m_cursor) {
      const QPointF c = widgetFromImage(*m_cursor);
      QPen cross(QColor(255, 255, 255, 110));
      cross.setWidthF(1.0);
      p.setPen(cross);
      p.drawLine(QPointF(r2.left(), c.y()), QPointF(r2.right(), c.y()));
      p.drawLine(QPointF(c.x(), r2.top()), QPointF(c.x(), r2.bottom()));
      p.setPen(QColor(255, 220, 90));
      p.drawText(QRectF(r2.left() + 8, r2.bottom() - 22, r2.width() - 16, 18),
                 Qt::AlignLeft | Qt::AlignVCenter, cursorText());
    }
    if (const double bar_um = scaleBarUm(); bar_um > 0.0) {
      const double len = bar_um / m_umPerPx * imageRect().width() / m_image.width();
      const QPointF end(r2.right() - 12, r2.bottom() - 14);
      p.setPen(QPen(Qt::white, 3));
      p.drawLine(end - QPointF(len, 0), end);
      p.setPen(Qt::white);
      p.drawText(QRectF(end.x() - len - 20, end.y() - 22, len + 40, 18), Qt::AlignCenter,
                 QStringLiteral("%1 um").arg(bar_um));
    }
  } else {
    p.setPen(QColor(170, 170, 170));
    p.drawText(rect(), Qt::AlignCenter, m_message);
  }
  p.setPen(QColor(255, 220, 90));
  QString title = m_title;
  if (m_zoom > 1.0) {
    title += QStringLiteral("  [%1x]").arg(m_zoom, 0, 'f', 1);
  }
  if (m_recording) {
    title += tr("  REC");
  }
  p.drawText(QRect(8, 4, width() - 16, 20), Qt::AlignLeft | Qt::AlignVCenter, title);
}

void CameraWidget::setRecording(bool on) {
  if (on != m_recording) {
    m_recording = on;
    update();
  }
}

}  // namespace umanip
