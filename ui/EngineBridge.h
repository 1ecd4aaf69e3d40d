// SPDX-License-Identifier: GPL-3.0-or-later
// The one object through which the UI reaches the engine (DESIGN.md): commands in, snapshots out.
// A QTimer on the GUI thread polls Engine::latestSnapshot() at display rate and emits
// snapshotUpdated only when the engine ticked since the last poll, so signal traffic is bounded
// whatever the engine's rate, and the engine never waits on the GUI.
#pragma once

#include <functional>
#include <memory>

#include <QObject>
#include <QString>
#include <QTimer>

#include "core/engine/Engine.h"

Q_DECLARE_METATYPE(umanip::SnapshotPtr)

namespace umanip {

/// GUI thread only. The engine must outlive the bridge.
class EngineBridge : public QObject {
  Q_OBJECT
 public:
  explicit EngineBridge(Engine& engine, QObject* parent = nullptr, int poll_hz = 30);

  /// The newest snapshot the bridge has seen (null before the first tick).
  SnapshotPtr snapshot() const { return m_last; }
  /// The law used by the servo commands (the operator's choice).
  void setServoLaw(ServoLawKind law) { m_law = law; }
  ServoLawKind servoLaw() const { return m_law; }
  /// Builds the workstation's calibration task (the composition root knows the detector and the
  /// camera; the UI does not). Without one, calibrate() is refused.
  using TaskFactory = std::function<Expected<std::shared_ptr<Task>>()>;
  void setCalibrationTask(TaskFactory factory) { m_calibration = std::move(factory); }

 public slots:
  /// Servo the probe tip to (u_px, v_px) of camera.
  void servoTo(const QString& camera, double u_px, double v_px);
  /// Follow a trajectory ("circle", "square", "sine") of size_px from where the tip is.
  void startTrajectory(const QString& path, double size_px, double period_s, double duration_s);
  void cancelTask();
  /// Autofocus (thesis 3.1.4) on camera: a Fibonacci search within +-half_range_um of the focus
  /// now (inside the drive's range) to resolution_um, normalized variance (the thesis's choice:
  /// unimodal far from focus, where Tenengrad is noise-dominated) on a 100 x 100 px window around
  /// the probe tip when it is tracked in that camera, else at the image centre. Refused (signal
  /// commandRefused) without a focus drive or a frame.
  void autofocus(const QString& camera, double half_range_um, double resolution_um);
  /// Calibrate the fine camera against the probe stage by a virtual pattern (thesis 4.2.2); on
  /// success the engine uses the calibrated Jacobian for servoing. Refused (commandRefused)
  /// without a calibration task for this workstation.
  void calibrate();
  /// Push the sphere near (sphere_u, sphere_v) of camera to (target_u, target_v) with the probe
  /// (thesis 3.3): planned around the other spheres, force-watched (core/engine/PushTask.h).
  /// Refused (commandRefused) for a bad point.
  void pushSphere(const QString& camera, double sphere_u, double sphere_v, double target_u,
                  double target_v);
  /// Drive the fine camera's zoom; the engine reports "zoom_refused" with the reason when it is
  /// outside the drive's range. Recalibrate afterwards: the Jacobian belongs to the old zoom.
  void setZoom(double zoom);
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
  /// A command the bridge refused before sending (bad path name, ...).
  void commandRefused(const QString& reason);

 private:
  Engine& m_engine;
  QTimer m_timer;
  SnapshotPtr m_last;
  double m_last_event_t_s = -1.0;
  ServoLawKind m_law = ServoLawKind::Predictive;
  TaskFactory m_calibration;
};

}  // namespace umanip
