// SPDX-License-Identifier: GPL-3.0-or-later
// The embryo compression panel (thesis 5.2.3 in the operator's hands): the settings of the
// "compress" task (speed, force limit, indentation limit, the fit's variant, force-safe control,
// the alignment with the embryo's centre from the top and side views before it, the deformation
// from the encoders or from vision, which needs the alignment), Start and Stop, and two live plots
// fed by the task's telemetry (core/tasks/CompressTask.h): force against time and force against
// deformation, each measured and as the live model reconstructs it, with the force limit drawn; m,
// b, k1, k2 with their standard errors and the fit error, updated every snapshot (the final batch
// fit's when the task ends). Pause freezes the plots (the samples still arrive and are kept); the
// plots pan and zoom with the mouse. Export writes the record (CSV) and both plots (PNG) into the
// session's run folder.
//
// Talks to the engine only through the EngineBridge (startTask, cancelTask, snapshots). GUI thread
// only.
#pragma once

#include <QDockWidget>
#include <QString>
#include <QVector>

#include "core/engine/Snapshot.h"
#include "ui/EngineBridge.h"  // Q_DECLARE_METATYPE(SnapshotPtr) before the slot uses it

class QCheckBox;
class QComboBox;
class QDoubleSpinBox;
class QLabel;
class QPushButton;
class QCustomPlot;

namespace umanip {

class CompressionPanel : public QDockWidget {
  Q_OBJECT
 public:
  /// record_dir: the session's run folder (exports go there; empty: exports are refused).
  CompressionPanel(EngineBridge* bridge, QString record_dir, QWidget* parent = nullptr);

  /// One recorded tick of the running compression, as the panel received it.
  struct Row {
    double t_s, force_uN, x_um, model_uN;
    double x_vision_um;  ///< the deformation from vision (NaN: none this tick)
  };
  const QVector<Row>& rows() const noexcept { return m_rows; }
  TaskId taskId() const noexcept { return m_task; }
  QCustomPlot* timePlot() const noexcept { return m_time_plot; }
  QCustomPlot* deformationPlot() const noexcept { return m_def_plot; }

 public slots:
  void start();
  void stop();
  void setPaused(bool paused);
  /// Writes compression-<id>.csv, compression-<id>-time.png and -deformation.png into the run
  /// folder; returns the CSV's path, or an empty string (the reason in the status label).
  QString exportRecord();
  void onSnapshot(umanip::SnapshotPtr snapshot);

 private:
  void showParameters(const TaskState& task);
  void replot();

  EngineBridge* m_bridge;
  QString m_record_dir;
  QDoubleSpinBox* m_speed = nullptr;
  QDoubleSpinBox* m_force = nullptr;
  QDoubleSpinBox* m_indent = nullptr;
  QComboBox* m_variant = nullptr;
  QCheckBox* m_safe = nullptr;
  QCheckBox* m_align = nullptr;
  QComboBox* m_deformation = nullptr;
  QPushButton* m_start = nullptr;
  QPushButton* m_stop = nullptr;
  QPushButton* m_pause = nullptr;
  QPushButton* m_export = nullptr;
  QLabel* m_params = nullptr;
  QLabel* m_status = nullptr;
  QCustomPlot* m_time_plot = nullptr;
  QCustomPlot* m_def_plot = nullptr;
  TaskId m_task = 0;
  bool m_paused = false;
  double m_limit_uN = 0.0;
  QVector<Row> m_rows;
};

}  // namespace umanip
