// SPDX-License-Identifier: GPL-3.0-or-later
// The calibration wizard (issue 14): the operator's guided calibration of a camera, in steps.
//   1. Camera: fine, coarse or side (the workstation's cameras).
//   2. Method: a virtual pattern traced by the probe, the gripper or the sample stage (4.2.2), or
//      a glass grid of circles or squares (4.2.1).
//   3. Pattern: grid size, pitch and layers (glass: its pitch and feature size). The session's task
//      factory checks the choice before anything moves: a combination that cannot work (a glass
//      under the side camera, layers on the sample stage) is refused there with the reason.
//   4. Run: the session's "calibrate" or "calibrate-glass" task with save=false, its progress and
//      each collected point plotted live (and drawn on the window's view by the task's overlays).
//   5. Review: the parameters with their standard deviations, the reprojection and held-out
//      errors, the points used, dropped by the outlier rule and held out, and the residual vectors
//      over the image (QCustomPlot).
//   6. Accept (Finish): the session's "accept-calibration" task saves it to the store and installs
//      it at once; Redo goes back to the pattern.
// It reaches the engine only through the EngineBridge (tasks by name, snapshots). GUI thread only.
#pragma once

#include <nlohmann/json.hpp>

#include <QString>
#include <QWizard>

#include "core/engine/Snapshot.h"

class QComboBox;
class QDoubleSpinBox;
class QLabel;
class QProgressBar;
class QSpinBox;
class QTableWidget;
class QCustomPlot;

namespace umanip {

class EngineBridge;

class CalibrationWizard : public QWizard {
  Q_OBJECT
 public:
  enum PageId { CameraPage, MethodPage, PatternPage, RunPage, ReviewPage };
  /// bridge must outlive the wizard.
  explicit CalibrationWizard(EngineBridge* bridge, QWidget* parent = nullptr);

  /// The task and parameters the choices make: {"task": name, "params": {...}} (save=false).
  nlohmann::json taskRequest() const;
  /// The run's result once it succeeded (the task's result JSON), else null.
  const nlohmann::json& result() const { return m_result; }
  /// Why the last check or run failed (empty when it did not).
  const QString& problem() const { return m_problem; }
  /// The id of the accept task started by Finish (0 before).
  TaskId acceptTaskId() const { return m_accept_id; }

 signals:
  /// The calibration run succeeded and its result is shown for review.
  void resultReady();
  /// Finish started the accept task (the store's file is in its result and the log).
  void acceptStarted(umanip::TaskId id);

 protected:
  bool validateCurrentPage() override;
  void initializePage(int id) override;
  void cleanupPage(int id) override;
  void done(int result) override;

 private:
  void onSnapshot(umanip::SnapshotPtr s);
  void updateMethodChoices();
  void updatePatternFields();
  void startRun();
  void showReview();
  bool glass() const;

  EngineBridge* m_bridge;
  QComboBox* m_camera = nullptr;
  QComboBox* m_method = nullptr;
  QSpinBox* m_grid = nullptr;
  QDoubleSpinBox* m_pitch = nullptr;
  QDoubleSpinBox* m_feature = nullptr;
  QSpinBox* m_layers = nullptr;
  QDoubleSpinBox* m_layerStep = nullptr;
  QSpinBox* m_heldout = nullptr;
  QLabel* m_patternProblem = nullptr;
  QProgressBar* m_progress = nullptr;
  QLabel* m_runMessage = nullptr;
  QCustomPlot* m_livePlot = nullptr;
  QTableWidget* m_params = nullptr;
  QLabel* m_errors = nullptr;
  QCustomPlot* m_residualPlot = nullptr;
  TaskId m_run_id = 0;
  TaskId m_accept_id = 0;
  bool m_run_done = false;
  nlohmann::json m_result;
  QString m_problem;
};

}  // namespace umanip
