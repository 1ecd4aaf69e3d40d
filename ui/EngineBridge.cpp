// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/EngineBridge.h"

namespace umanip {

EngineBridge::EngineBridge(Engine& engine, QObject* parent, int poll_hz)
    : QObject(parent), m_engine(engine) {
  qRegisterMetaType<umanip::SnapshotPtr>();
  m_timer.setInterval(1000 / std::max(1, poll_hz));
  connect(&m_timer, &QTimer::timeout, this, &EngineBridge::poll);
  m_timer.start();
}

void EngineBridge::servoTo(const QString& camera, double u_px, double v_px) {
  ServoToPointCommand c;
  c.camera = camera.toStdString();
  c.target = {u_px, v_px};
  c.law = m_law;
  m_engine.pushCommand(c);
}

void EngineBridge::startTrajectory(const QString& path, double size_px, double period_s,
                                   double duration_s) {
  auto kind = parsePathKind(path.toStdString());
  if (!kind) {
    emit commandRefused(QString::fromStdString(kind.error().message()));
    return;
  }
  TrajectoryCommand c;
  c.path.kind = *kind;
  c.path.size_px = size_px;
  c.path.period_s = period_s;
  c.path.length_px = *kind == PathKind::Sine ? 2.0 * size_px : 0.0;
  c.law = m_law;
  c.duration_s = duration_s;
  m_engine.pushCommand(c);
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
  // recent_events is a sliding window, newest last: report those newer than the last seen.
  for (const EngineEvent& e : s->recent_events) {
    if (e.t_s > m_last_event_t_s) {
      emit engineEvent(QString::fromStdString(e.type), QString::fromStdString(e.message));
    }
  }
  if (!s->recent_events.empty()) {
    m_last_event_t_s = std::max(m_last_event_t_s, s->recent_events.back().t_s);
  }
  m_last = s;
  emit snapshotUpdated(s);
}

}  // namespace umanip
