// SPDX-License-Identifier: GPL-3.0-or-later
// The one object through which the UI reaches the engine (DESIGN.md): commands in, snapshots out.
// A QTimer on the GUI thread polls Engine::latestSnapshot() at display rate and emits
// snapshotUpdated only when the engine ticked since the last poll, so signal traffic is bounded
// whatever the engine's rate, and the engine never waits on the GUI. Tasks start by name through
// the Session's task factory (core/tasks/TaskFactory.h): the bridge knows no task class, and a new
// task needs no change here.
#pragma once

#include <functional>
#include <memory>
#include <vector>

#include <nlohmann/json.hpp>

#include <QObject>
#include <QString>
#include <QTimer>

#include "core/engine/Engine.h"
#include "core/tasks/TaskFactory.h"

Q_DECLARE_METATYPE(umanip::SnapshotPtr)

namespace umanip {

/// GUI thread only. The engine and the task factory must outlive the bridge.
class EngineBridge : public QObject {
  Q_OBJECT
 public:
  EngineBridge(Engine& engine, const TaskFactory& tasks, QObject* parent = nullptr,
               int poll_hz = 30);

  /// The newest snapshot the bridge has seen (null before the first tick).
  SnapshotPtr snapshot() const { return m_last; }
  /// The law used by the servo commands (the operator's choice).
  void setServoLaw(const QString& law) { m_law = law; }
  QString servoLaw() const { return m_law; }
  const TaskFactory& tasks() const noexcept { return m_tasks; }
  /// Starts the named task with its parameters (TaskFactory); returns its id, or 0 when the
  /// factory refused it (signal commandRefused with the reason).
  TaskId startTask(const std::string& name, const nlohmann::json& params);
  /// How to make the session's perception search for the probe again (Session::findProbeTip).
  void setFindProbeTip(std::function<void()> f) { m_find_tip = std::move(f); }

 public slots:
  /// Servo the probe tip to (u_px, v_px) of camera.
  void servoTo(const QString& camera, double u_px, double v_px);
  /// Follow a trajectory ("circle", "square", "sine") of size_px from where the tip is.
  void startTrajectory(const QString& path, double size_px, double period_s, double duration_s);
  void cancelTask();
  /// Search the probe camera's image for the probe again (it was moved by hand).
  void findProbeTip();
  /// Autofocus (thesis 3.1.4) on camera: the session's "autofocus" task within +-half_range_um
  /// of the focus now, to resolution_um.
  void autofocus(const QString& camera, double half_range_um, double resolution_um);
  /// Calibrate the probe's camera by a virtual pattern (thesis 4.2.2): the session's "calibrate"
  /// task; on success the engine uses it at once and the session saves it.
  void calibrate();
  /// Push the sphere near (sphere_u, sphere_v) of camera to (target_u, target_v) with the probe
  /// (thesis 3.3): the session's "push" task.
  void pushSphere(const QString& camera, double sphere_u, double sphere_v, double target_u,
                  double target_v);
  /// Move a stage to an absolute position (um per axis, in the stage's axis order): the engine's
  /// MoveStageCommand, checked against the soft limits there (refused with an event, never
  /// clamped). The operator's jog; refused while a task runs (event "move_refused": a jog must not
  /// fight a servo).
  void moveStage(const QString& stage, const std::vector<double>& target_um);
  /// Reference move of a stage (the engine's ReferenceStageCommand: refused while a task runs or
  /// a trip is latched).
  void referenceStage(const QString& stage);
  /// Drive the fine camera's zoom; the engine reports "zoom_refused" with the reason when it is
  /// outside the drive's range. The session's calibration keeper then installs that zoom's
  /// Jacobian (or says it falls back).
  void setZoom(double zoom);
  /// Zero the force sensor `sensor` ("probe") at its current load: the engine's TareCommand (event
  /// "force_tared" or "tare_refused" with the reason).
  void tare(const QString& sensor);
  /// A camera's exposure, gain and frame rate (the engine's SetCameraCommand: events
  /// "camera_set" with the values read back, or "camera_refused" with the reason).
  void setCameraExposure(const QString& camera, double exposure_us);
  void setCameraGain(const QString& camera, double gain_db);
  void setCameraFrameRate(const QString& camera, double rate_hz);
  /// The backlight's intensity in [0, 1] (SetLightCommand).
  void setLight(double intensity);
  /// Reconnect a device that faulted (the engine's ReopenDeviceCommand: events "device_reopened"
  /// or "reopen_refused" with the reason).
  void reopenDevice(const QString& device);
  /// Latched: motion stays disabled until resetEmergencyStop().
  void emergencyStop();
  void resetEmergencyStop();
  /// Clears a latched safety trip (force stop, watchdog, device fault).
  void resetSafety();
  /// Polls the engine now (the timer calls it; tests may too).
  void poll();

 signals:
  void snapshotUpdated(umanip::SnapshotPtr snapshot);
  /// An engine event newer than the previous poll ("trip", "task_ended", ...).
  void engineEvent(const QString& type, const QString& message);
  /// The same event with its time on the session's clock (the log dock).
  void engineEventAt(double t_s, const QString& type, const QString& message);
  /// A command the bridge refused before sending (bad parameters, no frame yet, ...).
  void commandRefused(const QString& reason);

 private:
  Engine& m_engine;
  const TaskFactory& m_tasks;
  QTimer m_timer;
  SnapshotPtr m_last;
  double m_last_event_t_s = -1.0;
  QString m_law = QStringLiteral("predictive");
  std::function<void()> m_find_tip;
};

}  // namespace umanip
