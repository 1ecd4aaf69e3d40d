// SPDX-License-Identifier: GPL-3.0-or-later
// The camera and light dock: per camera its exposure (us), gain (dB) and frame rate (Hz), and the
// backlight's intensity (%). The boxes show what the devices report in the engine's snapshot
// (CameraView's settings and ranges, LightView) and send what the operator enters through the
// EngineBridge (the engine's SetCameraCommand and SetLightCommand), which the device may refuse
// (an event says why; the box then shows the device's value again). The tick camera's frame rate
// retimes the engine and is refused while a task runs.
#pragma once

#include <map>

#include <QString>
#include <QStringList>
#include <QWidget>

#include "core/engine/Snapshot.h"
#include "ui/EngineBridge.h"  // Q_DECLARE_METATYPE(SnapshotPtr), before a slot takes one

class QDoubleSpinBox;

namespace umanip {

/// GUI thread only.
class CameraPanel : public QWidget {
  Q_OBJECT
 public:
  CameraPanel(const QStringList& cameras, EngineBridge* bridge, QWidget* parent = nullptr);

  QDoubleSpinBox* exposureBox(const QString& camera) const;
  QDoubleSpinBox* gainBox(const QString& camera) const;
  QDoubleSpinBox* frameRateBox(const QString& camera) const;
  QDoubleSpinBox* lightBox() const { return m_light; }

 public slots:
  void showSnapshot(umanip::SnapshotPtr snapshot);

 private:
  struct Row {
    QDoubleSpinBox* exposure = nullptr;
    QDoubleSpinBox* gain = nullptr;
    QDoubleSpinBox* rate = nullptr;
  };
  /// Shows a device's value in box without sending it back as a command.
  void show(QDoubleSpinBox* box, double value, double min, double max);

  EngineBridge* m_bridge;
  std::map<QString, Row> m_rows;
  QDoubleSpinBox* m_light = nullptr;
  bool m_fromCode = false;
};

}  // namespace umanip
