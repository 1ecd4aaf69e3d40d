// SPDX-License-Identifier: GPL-3.0-or-later
// One live camera view: paints the newest frame scaled to fit, keeping its aspect ratio, with a
// title. Overlays are added by the engine bridge as plain data (later issues).
#pragma once

#include <QImage>
#include <QString>
#include <QWidget>

namespace umanip {

/// GUI thread only.
class CameraView : public QWidget {
  Q_OBJECT
 public:
  explicit CameraView(QString title, QWidget* parent = nullptr);

  /// Shows img (a deep copy is not made: pass an image that owns its pixels).
  void setImage(const QImage& img);
  /// The text drawn while there is no image ("waiting for frames", a fault).
  void setMessage(const QString& message);
  const QString& title() const { return m_title; }
  bool hasImage() const { return !m_image.isNull(); }

  QSize sizeHint() const override { return {512, 384}; }

 protected:
  void paintEvent(QPaintEvent* event) override;

  /// The rectangle the image is drawn into (aspect-preserving fit).
  QRectF imageRect() const;

 private:
  QString m_title;
  QString m_message;
  QImage m_image;
};

}  // namespace umanip
