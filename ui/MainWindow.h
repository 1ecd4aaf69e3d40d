// SPDX-License-Identifier: GPL-3.0-or-later
// The operator window: three camera views (coarse, fine, side) and a status bar.
#pragma once

#include <QMainWindow>

namespace umanip {

class CameraView;

/// GUI thread only.
class MainWindow : public QMainWindow {
  Q_OBJECT
 public:
  explicit MainWindow(const QString& workstationName, QWidget* parent = nullptr);

  CameraView* view(const QString& camera) const;

 private:
  CameraView* m_coarse = nullptr;
  CameraView* m_fine = nullptr;
  CameraView* m_side = nullptr;
};

}  // namespace umanip
