// SPDX-License-Identifier: GPL-3.0-or-later
// The Pattern dock (thesis 3.3 in the operator's hands): with *Pick targets* on, a left click on
// the fine view adds a target there, a target can be dragged, and right-click (or Delete in the
// list) removes one; *Place* lays a predefined pattern (line, square, circle, grid; count and
// spacing in um, converted with the view's pixel size from the engine's Jacobian) centred at the
// next click. The targets are drawn on the fine view as numbered markers and listed in px and um.
// *Start* runs the session's "pattern" task on them (core/tasks/PatternTask.h: explore the view,
// assign, push each sphere round the others, check and re-push, go home): the task draws the
// assignment and the planned path, the panel shows its progress (placed / requested) and message;
// *Cancel* stops the probe and leaves the placed spheres where they are.
// Talks to the engine only through the EngineBridge. GUI thread only.
#pragma once

#include <QDockWidget>
#include <QPointF>
#include <QVector>

#include "core/engine/Snapshot.h"
#include "ui/EngineBridge.h"

class QAction;
class QComboBox;
class QDoubleSpinBox;
class QLabel;
class QListWidget;
class QProgressBar;
class QPushButton;
class QSpinBox;

namespace umanip {

class CameraWidget;

class PatternPanel : public QDockWidget {
  Q_OBJECT
 public:
  /// view: the camera view targets are picked on (the fine view); exclusive: picking modes of the
  /// window that are switched off while this one picks.
  PatternPanel(EngineBridge* bridge, CameraWidget* view, QVector<QAction*> exclusive,
               QWidget* parent = nullptr);

  const QVector<QPointF>& targets() const noexcept { return m_targets; }
  bool picking() const noexcept;
  TaskId taskId() const noexcept { return m_task; }
  QPushButton* startButton() const noexcept { return m_start; }

 public slots:
  void setPicking(bool on);
  void addTarget(QPointF image_px);
  void removeTarget(int index);
  void clearTargets();
  /// Lays the selected predefined pattern centred at image_px.
  void placePattern(QPointF image_px);
  void start();
  void cancel();
  void onSnapshot(umanip::SnapshotPtr snapshot);

 protected:
  bool eventFilter(QObject* watched, QEvent* event) override;

 private:
  int targetNear(QPointF image_px) const;
  void refresh();

  EngineBridge* m_bridge;
  CameraWidget* m_view;
  QVector<QAction*> m_exclusive;
  QVector<QPointF> m_targets;
  int m_dragging = -1;
  bool m_placeNext = false;
  TaskId m_task = 0;
  QPushButton* m_pick = nullptr;
  QComboBox* m_shape = nullptr;
  QSpinBox* m_count = nullptr;
  QDoubleSpinBox* m_spacing = nullptr;
  QPushButton* m_place = nullptr;
  QComboBox* m_planner = nullptr;
  QListWidget* m_list = nullptr;
  QPushButton* m_start = nullptr;
  QPushButton* m_cancel = nullptr;
  QProgressBar* m_progress = nullptr;
  QLabel* m_status = nullptr;
};

}  // namespace umanip
