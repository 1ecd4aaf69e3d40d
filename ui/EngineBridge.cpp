// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/EngineBridge.h"

#include <algorithm>

#include "core/engine/AutofocusTask.h"
#include "core/engine/PushTask.h"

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

void EngineBridge::autofocus(const QString& camera, double half_range_um, double resolution_um) {
  const std::string cam = camera.toStdString();
  if (!m_last || !m_last->optics) {
    emit commandRefused(tr("autofocus: no focus drive"));
    return;
  }
  auto view = m_last->cameras.find(cam);
  if (view == m_last->cameras.end() || !view->second.frame) {
    emit commandRefused(tr("autofocus: no frame from camera %1 yet").arg(camera));
    return;
  }
  const cv::Size size = view->second.frame->image.size();
  cv::Point2d centre(size.width / 2.0, size.height / 2.0);
  auto tip = m_last->features.find("probe_tip");
  if (tip != m_last->features.end() && tip->second.valid && tip->second.camera == cam) {
    centre = {tip->second.position.u_px, tip->second.position.v_px};
  }
  constexpr int kHalf = 50;
  const cv::Rect frame(0, 0, size.width, size.height);
  AutofocusConfig c;
  c.camera = cam;
  c.roi = cv::Rect(static_cast<int>(centre.x) - kHalf, static_cast<int>(centre.y) - kHalf,
                   2 * kHalf, 2 * kHalf) &
          frame;
  c.measure = vision::FocusMeasure::NormalizedVariance;
  const OpticsView& o = *m_last->optics;
  c.min_um = std::max(o.focus_min_um, o.focus_um - half_range_um);
  c.max_um = std::min(o.focus_max_um, o.focus_um + half_range_um);
  c.resolution_um = resolution_um;
  if (Status s = checkAutofocusConfig(c); !s) {
    emit commandRefused(QString::fromStdString(s.message()));
    return;
  }
  m_engine.pushCommand(StartTaskCommand{std::make_shared<AutofocusTask>(c)});
}

void EngineBridge::calibrate() {
  if (!m_calibration) {
    emit commandRefused(tr("calibrate: this workstation has no calibration task"));
    return;
  }
  auto task = m_calibration();
  if (!task) {
    emit commandRefused(QString::fromStdString(task.error().message()));
    return;
  }
  m_engine.pushCommand(StartTaskCommand{*task});
}

void EngineBridge::pushSphere(const QString& camera, double sphere_u, double sphere_v,
                              double target_u, double target_v) {
  PushTaskConfig c;
  c.camera = camera.toStdString();
  c.sphere_px = {sphere_u, sphere_v};
  c.target_px = {target_u, target_v};
  auto task = PushTask::create(c);
  if (!task) {
    emit commandRefused(QString::fromStdString(task.error().message()));
    return;
  }
  m_engine.pushCommand(StartTaskCommand{*task});
}

void EngineBridge::setZoom(double zoom) {
  m_engine.pushCommand(SetZoomCommand{zoom});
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
