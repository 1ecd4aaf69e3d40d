// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/EngineBridge.h"

#include <algorithm>

namespace umanip {

EngineBridge::EngineBridge(Engine& engine, const TaskFactory& tasks, QObject* parent, int poll_hz)
    : QObject(parent), m_engine(engine), m_tasks(tasks) {
  qRegisterMetaType<umanip::SnapshotPtr>();
  m_timer.setInterval(1000 / std::max(1, poll_hz));
  connect(&m_timer, &QTimer::timeout, this, &EngineBridge::poll);
  m_timer.start();
}

TaskId EngineBridge::startTask(const std::string& name, const nlohmann::json& params) {
  auto task = m_tasks.make(name, params);
  if (!task) {
    emit commandRefused(QString::fromStdString(task.error().message()));
    return 0;
  }
  return m_engine.pushCommand(StartTaskCommand{*task});
}

void EngineBridge::servoTo(const QString& camera, double u_px, double v_px) {
  startTask("servo", {{"camera", camera.toStdString()},
                      {"u_px", u_px},
                      {"v_px", v_px},
                      {"law", m_law.toStdString()}});
}

void EngineBridge::startTrajectory(const QString& path, double size_px, double period_s,
                                   double duration_s) {
  startTask("trajectory", {{"path", path.toStdString()},
                           {"size_px", size_px},
                           {"period_s", period_s},
                           {"duration_s", duration_s},
                           {"law", m_law.toStdString()}});
}

void EngineBridge::autofocus(const QString& camera, double half_range_um, double resolution_um) {
  startTask("autofocus", {{"camera", camera.toStdString()},
                          {"half_range_um", half_range_um},
                          {"resolution_um", resolution_um}});
}

void EngineBridge::calibrate() {
  startTask("calibrate", nlohmann::json::object());
}

void EngineBridge::pushSphere(const QString& camera, double sphere_u, double sphere_v,
                              double target_u, double target_v) {
  startTask("push", {{"camera", camera.toStdString()},
                     {"sphere_u_px", sphere_u},
                     {"sphere_v_px", sphere_v},
                     {"target_u_px", target_u},
                     {"target_v_px", target_v}});
}

void EngineBridge::moveStage(const QString& stage, const std::vector<double>& target_um) {
  if (stage.isEmpty() || target_um.empty()) {
    emit commandRefused(tr("move: needs a stage and a target"));
    return;
  }
  m_engine.pushCommand(MoveStageCommand{stage.toStdString(), target_um});
}

void EngineBridge::setCameraExposure(const QString& camera, double exposure_us) {
  m_engine.pushCommand(SetCameraCommand{camera.toStdString(), exposure_us, {}, {}});
}

void EngineBridge::setCameraGain(const QString& camera, double gain_db) {
  m_engine.pushCommand(SetCameraCommand{camera.toStdString(), {}, gain_db, {}});
}

void EngineBridge::setCameraFrameRate(const QString& camera, double rate_hz) {
  m_engine.pushCommand(SetCameraCommand{camera.toStdString(), {}, {}, rate_hz});
}

void EngineBridge::setLight(double intensity) {
  m_engine.pushCommand(SetLightCommand{intensity});
}

void EngineBridge::reopenDevice(const QString& device) {
  m_engine.pushCommand(ReopenDeviceCommand{device.toStdString()});
}

void EngineBridge::referenceStage(const QString& stage) {
  if (stage.isEmpty()) {
    emit commandRefused(tr("reference: needs a stage"));
    return;
  }
  m_engine.pushCommand(ReferenceStageCommand{stage.toStdString()});
}

void EngineBridge::setZoom(double zoom) {
  m_engine.pushCommand(SetZoomCommand{zoom});
}

void EngineBridge::tare(const QString& sensor) {
  m_engine.pushCommand(TareCommand{sensor.toStdString()});
}

void EngineBridge::findProbeTip() {
  if (!m_find_tip) {
    emit commandRefused(tr("find tip: this workstation tracks no probe"));
    return;
  }
  m_find_tip();
}

void EngineBridge::cancelTask() {
  m_engine.pushCommand(CancelTaskCommand{});
}
void EngineBridge::emergencyStop() {
  m_engine.emergencyStop();
}
void EngineBridge::resetEmergencyStop() {
  m_engine.resetEmergencyStop();
}
void EngineBridge::resetSafety() {
  m_engine.pushCommand(ResetSafetyCommand{});
}

void EngineBridge::poll() {
  SnapshotPtr s = m_engine.latestSnapshot();
  if (!s || (m_last && s->tick == m_last->tick)) {
    return;
  }
  // recent_events is a sliding window, newest last: report those newer than the last seen (a
  // tick's events share its time, and every poll sees whole ticks).
  for (const EngineEvent& e : s->recent_events) {
    if (e.t_s > m_last_event_t_s) {
      const QString type = QString::fromStdString(e.type);
      const QString message = QString::fromStdString(e.message);
      emit engineEvent(type, message);
      emit engineEventAt(e.t_s, type, message);
    }
  }
  if (!s->recent_events.empty()) {
    m_last_event_t_s = std::max(m_last_event_t_s, s->recent_events.back().t_s);
  }
  m_last = s;
  emit snapshotUpdated(s);
}

}  // namespace umanip
