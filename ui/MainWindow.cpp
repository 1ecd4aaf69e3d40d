// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/MainWindow.h"

#include <QGridLayout>
#include <QStatusBar>
#include <QWidget>

#include "ui/CameraView.h"

namespace umanip {

MainWindow::MainWindow(const QString& workstationName, QWidget* parent) : QMainWindow(parent) {
  setWindowTitle(tr("MicroManip - %1").arg(workstationName));
  auto* central = new QWidget(this);
  auto* grid = new QGridLayout(central);
  m_fine = new CameraView(tr("fine (top, zoom)"), central);
  m_coarse = new CameraView(tr("coarse (top)"), central);
  m_side = new CameraView(tr("side"), central);
  grid->addWidget(m_fine, 0, 0, 2, 1);
  grid->addWidget(m_coarse, 0, 1);
  grid->addWidget(m_side, 1, 1);
  grid->setColumnStretch(0, 2);
  grid->setColumnStretch(1, 1);
  setCentralWidget(central);
  statusBar()->showMessage(workstationName);
  resize(1280, 800);
}

CameraView* MainWindow::view(const QString& camera) const {
  if (camera == QLatin1String("fine")) {
    return m_fine;
  }
  if (camera == QLatin1String("coarse")) {
    return m_coarse;
  }
  if (camera == QLatin1String("side")) {
    return m_side;
  }
  return nullptr;
}

}  // namespace umanip
