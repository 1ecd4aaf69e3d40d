// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/CameraView.h"

#include <QPaintEvent>
#include <QPainter>

namespace umanip {

CameraView::CameraView(QString title, QWidget* parent)
    : QWidget(parent), m_title(std::move(title)), m_message(tr("waiting for frames")) {
  setMinimumSize(160, 120);
  setSizePolicy(QSizePolicy::Expanding, QSizePolicy::Expanding);
}

void CameraView::setImage(const QImage& img) {
  m_image = img;
  update();
}

void CameraView::setMessage(const QString& message) {
  m_message = message;
  update();
}

QRectF CameraView::imageRect() const {
  if (m_image.isNull()) {
    return QRectF(rect());
  }
  QSizeF s = QSizeF(m_image.size()).scaled(QSizeF(size()), Qt::KeepAspectRatio);
  return {(width() - s.width()) / 2.0, (height() - s.height()) / 2.0, s.width(), s.height()};
}

void CameraView::paintEvent(QPaintEvent* /*event*/) {
  QPainter p(this);
  p.fillRect(rect(), QColor(24, 24, 28));
  if (!m_image.isNull()) {
    p.setRenderHint(QPainter::SmoothPixmapTransform, true);
    p.drawImage(imageRect(), m_image);
  } else {
    p.setPen(QColor(170, 170, 170));
    p.drawText(rect(), Qt::AlignCenter, m_message);
  }
  p.setPen(QColor(255, 220, 90));
  p.drawText(QRect(8, 4, width() - 16, 20), Qt::AlignLeft | Qt::AlignVCenter, m_title);
}

}  // namespace umanip
