// SPDX-License-Identifier: GPL-3.0-or-later
// The operator window: the three live camera views with the engine's overlays, a toolbar to start
// a servo step (click a target on the fine view) or a trajectory, the task's progress, the
// always-visible emergency stop (also Esc) that latches until reset, and live numbers (servo
// error, loop timing, dropped frames, safety state, probe force plot).
#pragma once

#include <functional>
#include <memory>
#include <optional>

#include <QMainWindow>
#include <QMap>
#include <QPointF>

#include "core/engine/Snapshot.h"
#include "ui/StagePanel.h"

class QAction;
class QComboBox;
class QDoubleSpinBox;
class QLabel;
class QProgressBar;
class QPushButton;

namespace umanip {

class CameraWidget;
class CameraPanel;
class WindowSettings;
class ContrastPanel;
class DevicePanel;
class LogPanel;
class PlotPanel;
class VideoRecorder;
class EngineBridge;

/// GUI thread only.
class MainWindow : public QMainWindow {
  Q_OBJECT
 public:
  /// What the window shows of its session: the workstation's name, whether it is simulated (the
  /// title and the status bar say SIMULATED), the session record's folder (File > Open run folder).
  struct SessionInfo {
    QString name;
    bool simulated = true;
    QString record_dir;
    /// The workstation's stages and their axes (describeStages): the stage dock's rows.
    QVector<StageInfo> stages = {};
    /// The QSettings file the layout and the recent configs are kept in (empty: the user's).
    QString settings_file = {};
    /// The config file the session runs (empty: the built-in simulated workstation).
    QString config_file = {};
  };
  /// bridge may be null (a window with no engine: views say so).
  MainWindow(const SessionInfo& session, EngineBridge* bridge, QWidget* parent = nullptr);
  ~MainWindow() override;

  CameraWidget* view(const QString& camera) const;
  QPushButton* emergencyButton() const { return m_estop; }
  QAction* servoClickAction() const { return m_servoClick; }
  QAction* pushClickAction() const { return m_pushClick; }
  QProgressBar* progressBar() const { return m_progress; }
  /// The stage dock's panel (null without stages or without an engine).
  StagePanel* stagePanel() const { return m_stagePanel; }
  /// The display-contrast dock's panel.
  ContrastPanel* contrastPanel() const { return m_contrast; }
  /// The camera and light dock's panel (null without an engine).
  CameraPanel* cameraPanel() const { return m_cameraPanel; }
  /// The log dock's and the device dock's panels (null without an engine).
  LogPanel* logPanel() const { return m_log; }
  DevicePanel* devicePanel() const { return m_devices; }
  WindowSettings& settings() { return *m_settings; }
  /// The status dock's force and focus plots.
  PlotPanel* plotPanel() const { return m_plots; }
  /// The views' video recordings (null without an engine) and the toolbar's Record action
  /// (checked while any view records; toggles every view with frames).
  VideoRecorder* recorder() const { return m_recorder; }
  QAction* recordAction() const { return m_record; }
  /// Starts or stops recording camera's view (its context menu does this).
  void toggleRecording(const QString& camera);
  /// <run folder>/videos, or the user's videos folder/micromanip when not recorded.
  QString videoDir() const;
  /// <run folder>/plots, or the user's documents folder/micromanip when not recorded.
  QString plotDir() const;
  /// Exports the plots (PNG, PDF, CSV) into plotDir(); the files written.
  QStringList exportPlots();
  /// Snaps the cameras' frames of the newest snapshot as TIFF files (16 bits kept, with metadata:
  /// ui/Snap.h) into snapDir(); the files written (the status bar says where, or what failed).
  QStringList snap(const QStringList& cameras);
  /// <run folder>/snaps, or the user's pictures folder/micromanip when the session is not
  /// recorded.
  QString snapDir() const;
  /// Asked before the window closes while a task runs (the question; true: cancel it and close).
  /// Default: a dialog.
  void setCloseConfirmation(std::function<bool(const QString&)> ask) {
    m_confirmClose = std::move(ask);
  }

 protected:
  void closeEvent(QCloseEvent* event) override;
  void showEvent(QShowEvent* event) override;

 public slots:
  void showSnapshot(umanip::SnapshotPtr snapshot);

 private:
  void buildToolbar();
  QWidget* buildStatusPanel();
  /// The docks beside the status panel (stages, ...), each a class of its own in ui/.
  void buildDocks(const SessionInfo& session);
  /// The menu bar (File, View, Tools, Help) and the remembered layout (MainWindowShell.cpp).
  void buildShell(const SessionInfo& session);
  /// Video recording and plot export: toolbar actions and the views' menus (MainWindowMedia.cpp).
  void buildMedia();
  void openConfig(const QString& path);
  void showReadme();
  void onEmergencyButton();
  void onEngineEvent(const QString& type, const QString& message);

  EngineBridge* m_bridge;
  QMap<QString, CameraWidget*> m_views;
  QAction* m_servoClick = nullptr;
  QAction* m_pushClick = nullptr;
  std::optional<QPointF> m_pushFrom;  ///< the sphere picked, waiting for its target
  QComboBox* m_law = nullptr;
  QComboBox* m_path = nullptr;
  QDoubleSpinBox* m_zoom = nullptr;
  bool m_zoomFromUser = true;  ///< false while the panel itself updates the zoom box
  QPushButton* m_estop = nullptr;
  QProgressBar* m_progress = nullptr;
  QLabel* m_task = nullptr;
  QLabel* m_numbers = nullptr;
  QString m_calibrationText;  ///< the last successful calibration, shown with the numbers
  QString m_jacobianText;     ///< where the servo's image Jacobian came from (the last such event)
  QString m_recordDir;
  QLabel* m_safety = nullptr;
  QLabel* m_clock = nullptr;
  PlotPanel* m_plots = nullptr;
  VideoRecorder* m_recorder = nullptr;
  QAction* m_record = nullptr;
  bool m_estopLatched = false;
  StagePanel* m_stagePanel = nullptr;
  ContrastPanel* m_contrast = nullptr;
  CameraPanel* m_cameraPanel = nullptr;
  LogPanel* m_log = nullptr;
  DevicePanel* m_devices = nullptr;
  std::unique_ptr<WindowSettings> m_settings;
  std::function<bool(const QString&)> m_confirmClose;
  bool m_layoutRestored = false;
};

}  // namespace umanip
