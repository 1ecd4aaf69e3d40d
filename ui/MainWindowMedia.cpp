// SPDX-License-Identifier: GPL-3.0-or-later
// The window's media: video recording of the views (toolbar Record, Ctrl+R, or a view's context
// menu) and the plots' export (Tools > Export plots), into the session's run folder. Kept apart
// from MainWindow.cpp (the views, the toolbar and the panels' wiring).
#include <QAction>
#include <QStandardPaths>
#include <QStatusBar>
#include <QToolBar>

#include "ui/CameraWidget.h"
#include "ui/ContrastPanel.h"
#include "ui/EngineBridge.h"
#include "ui/MainWindow.h"
#include "ui/PlotPanel.h"
#include "ui/VideoRecorder.h"

namespace umanip {

QString MainWindow::videoDir() const {
  if (!m_recordDir.isEmpty()) {
    return m_recordDir + QStringLiteral("/videos");
  }
  return QStandardPaths::writableLocation(QStandardPaths::MoviesLocation) +
         QStringLiteral("/micromanip");
}

QString MainWindow::plotDir() const {
  if (!m_recordDir.isEmpty()) {
    return m_recordDir + QStringLiteral("/plots");
  }
  return QStandardPaths::writableLocation(QStandardPaths::DocumentsLocation) +
         QStringLiteral("/micromanip");
}

QStringList MainWindow::exportPlots() {
  QStringList errors;
  const QStringList written = m_plots->exportTo(plotDir(), &errors);
  statusBar()->showMessage(
      errors.isEmpty() ? tr("exported %1 plot file(s) to %2").arg(written.size()).arg(plotDir())
                       : tr("plot export: %1").arg(errors.join(QStringLiteral("; "))),
      8000);
  return written;
}

void MainWindow::toggleRecording(const QString& camera) {
  if (!m_recorder) {
    return;
  }
  if (m_recorder->isRecording(camera)) {
    m_recorder->stop(camera);
  } else {
    m_recorder->start(camera, m_bridge ? m_bridge->snapshot() : nullptr);
  }
}

void MainWindow::buildMedia() {
  QToolBar* tb = findChild<QToolBar*>(QStringLiteral("tasks_toolbar"));
  QAction* before = findChild<QAction*>(QStringLiteral("tare_probe_force"));
  if (m_bridge) {
    m_recorder = new VideoRecorder(
        videoDir(), [this](const QString& camera) { return m_contrast->levels(camera); }, this);
    connect(m_bridge, &EngineBridge::snapshotUpdated, m_recorder, &VideoRecorder::showSnapshot);
    connect(m_recorder, &VideoRecorder::message, this,
            [this](const QString& m) { statusBar()->showMessage(m, 8000); });
    m_record = new QAction(tr("Record"), this);
    m_record->setObjectName(QStringLiteral("record"));
    m_record->setCheckable(true);
    m_record->setToolTip(
        tr("Record every view as a video (Motion-JPEG AVI at the camera's frame rate, through "
           "OpenCV) into the run folder's videos/ until pressed again (Ctrl+R; right-click a view "
           "to record it alone)"));
    connect(m_record, &QAction::triggered, this, [this](bool on) {
      for (CameraWidget* v : m_views) {
        if (on && !m_recorder->isRecording(v->camera()) && v->hasImage()) {
          m_recorder->start(v->camera(), m_bridge->snapshot());
        } else if (!on && m_recorder->isRecording(v->camera())) {
          m_recorder->stop(v->camera());
        }
      }
      m_record->setChecked(!m_recorder->recording().isEmpty());
    });
    connect(m_recorder, &VideoRecorder::recordingChanged, this,
            [this](const QString& camera, bool on) {
              if (CameraWidget* v = m_views.value(camera)) {
                v->setRecording(on);
              }
              m_record->setChecked(!m_recorder->recording().isEmpty());
            });
    for (CameraWidget* v : m_views) {
      connect(v, &CameraWidget::recordRequested, this, [this, v] { toggleRecording(v->camera()); });
    }
    if (tb) {
      tb->insertAction(before, m_record);
    }
  }
  QAction* exportPlot = new QAction(tr("Export plots"), this);
  exportPlot->setObjectName(QStringLiteral("export_plots"));
  exportPlot->setToolTip(
      tr("Save the force plot (and the last autofocus curve) as PNG and PDF, with their data as "
         "CSV, into the run folder's plots/"));
  connect(exportPlot, &QAction::triggered, this, [this] { exportPlots(); });
  addAction(exportPlot);  // Tools menu only: the toolbar keeps room for the emergency stop
}

}  // namespace umanip
