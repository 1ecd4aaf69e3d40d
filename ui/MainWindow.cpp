// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/MainWindow.h"

#include <cmath>
#include <optional>

#include <QAction>
#include <QComboBox>
#include <QDesktopServices>
#include <QDockWidget>
#include <QDoubleSpinBox>
#include <QGridLayout>
#include <QIcon>
#include <QKeySequence>
#include <QLabel>
#include <QProgressBar>
#include <QPushButton>
#include <QShortcut>
#include <QStandardPaths>
#include <QStatusBar>
#include <QToolBar>
#include <QUrl>
#include <QVBoxLayout>
#include <QWidget>

#include "ui/CalibrationWizard.h"
#include "ui/CameraPanel.h"
#include "ui/CameraWidget.h"
#include "ui/CompressionPanel.h"
#include "ui/ContrastPanel.h"
#include "ui/DevicePanel.h"
#include "ui/EngineBridge.h"
#include "ui/ImageConvert.h"
#include "ui/LogPanel.h"
#include "ui/PatternPanel.h"
#include "ui/PlotPanel.h"
#include "ui/Snap.h"
#include "ui/WindowSettings.h"

namespace umanip {

namespace {

QVector<ViewOverlay> overlaysFor(const Snapshot& s, const std::string& camera) {
  QVector<ViewOverlay> out;
  for (const Overlay& o : s.overlays) {
    if (o.camera != camera) {
      continue;
    }
    ViewOverlay v;
    switch (o.shape) {
      case Overlay::Shape::Point:
        v.kind = ViewOverlay::Kind::Point;
        break;
      case Overlay::Shape::Circle:
        v.kind = ViewOverlay::Kind::Circle;
        break;
      case Overlay::Shape::Rectangle:
        v.kind = ViewOverlay::Kind::Rect;
        break;
      case Overlay::Shape::Polyline:
        v.kind = ViewOverlay::Kind::Polyline;
        break;
    }
    for (const PointPx& p : o.points) {
      v.points.push_back(QPointF(p.u_px, p.v_px));
    }
    v.radius_px = o.radius_px;
    v.color = QColor(o.colour.r, o.colour.g, o.colour.b, o.colour.a);
    out.push_back(std::move(v));
  }
  return out;
}

QString phaseText(const TaskState& t) {
  if (t.name.empty()) {
    return QObject::tr("no task");
  }
  return QStringLiteral("%1: %2").arg(QString::fromStdString(t.name),
                                      QString::fromLatin1(taskPhaseName(t.phase).data()));
}

/// The online recalibration's live magnification (app/session/OnlineRecalibration.h, "online.*" in
/// the snapshot's estimator telemetry) and its state: converging while the zoom turns and until its
/// rule holds, converged once its Jacobian is installed. Empty without the estimator.
QString onlineCalibrationText(const Snapshot& s) {
  auto get = [&s](const char* k) -> std::optional<double> {
    auto it = s.estimators.find(std::string("online.") + k);
    return it == s.estimators.end() ? std::nullopt : std::optional<double>(it->second);
  };
  const auto state = get("state");
  if (!state || *state < 0.0) {
    return {};
  }
  if (*state < 0.5) {
    return QObject::tr("M online: anchoring on the probe tip\n");
  }
  const auto M = get("M");
  const auto sd = get("M_sd");
  if (!M) {
    return {};
  }
  return QObject::tr("M %1 +- %2 (online: %3)\n")
      .arg(*M, 0, 'f', 4)
      .arg(sd ? QString::number(*sd, 'f', 4) : QObject::tr("?"))
      .arg(*state > 1.5 ? QObject::tr("converged") : QObject::tr("converging"));
}

}  // namespace

MainWindow::MainWindow(const SessionInfo& session, EngineBridge* bridge, QWidget* parent)
    : QMainWindow(parent), m_bridge(bridge), m_recordDir(session.record_dir) {
  // The desktop entry's icon, from the Qt resource (ui/CMakeLists.txt; SVG: libqt6svg6).
  setWindowIcon(QIcon(QStringLiteral(":/icons/org.micromanip.MicroManip.svg")));
  setWindowTitle(session.simulated ? tr("MicroManip - %1 - SIMULATED").arg(session.name)
                                   : tr("MicroManip - %1").arg(session.name));
  auto* central = new QWidget(this);
  auto* grid = new QGridLayout(central);
  grid->setContentsMargins(4, 4, 4, 4);
  auto* fine = new CameraWidget(QStringLiteral("fine"), tr("fine (top, zoom)"), central);
  auto* coarse = new CameraWidget(QStringLiteral("coarse"), tr("coarse (top)"), central);
  auto* side = new CameraWidget(QStringLiteral("side"), tr("side"), central);
  m_views = {{QStringLiteral("fine"), fine},
             {QStringLiteral("coarse"), coarse},
             {QStringLiteral("side"), side}};
  grid->addWidget(fine, 0, 0, 2, 1);
  grid->addWidget(coarse, 0, 1);
  grid->addWidget(side, 1, 1);
  grid->setColumnStretch(0, 2);
  grid->setColumnStretch(1, 1);
  setCentralWidget(central);

  buildToolbar();
  auto* dock = new QDockWidget(tr("Status"), this);
  dock->setObjectName(QStringLiteral("status_dock"));
  dock->setFeatures(QDockWidget::DockWidgetMovable);
  dock->setWidget(buildStatusPanel());
  addDockWidget(Qt::RightDockWidgetArea, dock);
  auto* compression = new CompressionPanel(m_bridge, m_recordDir, this);
  addDockWidget(Qt::RightDockWidgetArea, compression);
  tabifyDockWidget(dock, compression);
  auto* pattern = new PatternPanel(m_bridge, fine, {m_servoClick, m_pushClick}, this);
  addDockWidget(Qt::RightDockWidgetArea, pattern);
  tabifyDockWidget(dock, pattern);
  dock->raise();

  m_clock = new QLabel(this);
  if (session.simulated) {
    auto* sim = new QLabel(tr("SIMULATED"), this);
    sim->setObjectName(QStringLiteral("simulated_label"));
    sim->setStyleSheet(QStringLiteral("color:#1565c0;font-weight:bold;"));
    sim->setToolTip(tr("A simulated workstation: no real device moves"));
    statusBar()->addPermanentWidget(sim);  // permanent: a status message never hides it
  }
  statusBar()->addPermanentWidget(new QLabel(session.name, this));
  statusBar()->addPermanentWidget(m_clock);
  buildDocks(session);
  buildMedia();
  resize(1400, 820);
  buildShell(session);

  if (!m_bridge) {
    for (CameraWidget* v : m_views) {
      v->setMessage(tr("no engine: workstation not started"));
    }
    return;
  }
  connect(m_bridge, &EngineBridge::snapshotUpdated, this, &MainWindow::showSnapshot);
  connect(m_bridge, &EngineBridge::snapshotUpdated, m_plots, &PlotPanel::showSnapshot);
  connect(m_bridge, &EngineBridge::engineEvent, this, &MainWindow::onEngineEvent);
  connect(m_bridge, &EngineBridge::commandRefused, this,
          [this](const QString& r) { statusBar()->showMessage(r, 5000); });
  for (CameraWidget* v : m_views) {
    connect(v, &CameraWidget::snapRequested, this, [this, v] { snap({v->camera()}); });
  }
  connect(fine, &CameraWidget::clicked, this, [this](double u, double v) {
    if (m_pushClick->isChecked()) {
      if (!m_pushFrom) {
        m_pushFrom = QPointF(u, v);
        statusBar()->showMessage(
            tr("sphere at (%1, %2) px: now click its target").arg(u, 0, 'f', 1).arg(v, 0, 'f', 1));
        return;
      }
      m_bridge->pushSphere(QStringLiteral("fine"), m_pushFrom->x(), m_pushFrom->y(), u, v);
      statusBar()->showMessage(tr("push the sphere at (%1, %2) px to (%3, %4) px")
                                   .arg(m_pushFrom->x(), 0, 'f', 1)
                                   .arg(m_pushFrom->y(), 0, 'f', 1)
                                   .arg(u, 0, 'f', 1)
                                   .arg(v, 0, 'f', 1),
                               5000);
      m_pushFrom.reset();
      return;
    }
    m_bridge->servoTo(QStringLiteral("fine"), u, v);
    statusBar()->showMessage(tr("servo to (%1, %2) px").arg(u, 0, 'f', 1).arg(v, 0, 'f', 1), 3000);
  });
}

void MainWindow::buildToolbar() {
  QToolBar* tb = addToolBar(tr("Tasks"));
  tb->setObjectName(QStringLiteral("tasks_toolbar"));
  tb->setMovable(false);
  m_servoClick = tb->addAction(tr("Servo to click"));
  m_servoClick->setObjectName(QStringLiteral("servo_click"));
  m_servoClick->setCheckable(true);
  m_servoClick->setToolTip(tr("Click a target on the fine view: the probe tip servoes to it"));
  m_pushClick = tb->addAction(tr("Push sphere"));
  m_pushClick->setObjectName(QStringLiteral("push_click"));
  m_pushClick->setCheckable(true);
  m_pushClick->setToolTip(
      tr("Click a sphere on the fine view, then its target: the probe pushes it there around the "
         "other spheres, watching the force"));
  // One picking mode at a time; the view picks while either is on.
  connect(m_servoClick, &QAction::toggled, this, [this](bool on) {
    if (on) {
      m_pushClick->setChecked(false);
    }
    m_views.value(QStringLiteral("fine"))->setPicking(on || m_pushClick->isChecked());
  });
  connect(m_pushClick, &QAction::toggled, this, [this](bool on) {
    m_pushFrom.reset();
    if (on) {
      m_servoClick->setChecked(false);
      statusBar()->showMessage(tr("click the sphere to push"));
    }
    m_views.value(QStringLiteral("fine"))->setPicking(on || m_servoClick->isChecked());
  });
  tb->addSeparator();
  tb->addWidget(new QLabel(tr(" Law "), tb));
  m_law = new QComboBox(tb);
  m_law->addItems(
      {QStringLiteral("predictive"), QStringLiteral("optimal"), QStringLiteral("proportional")});
  m_law->setToolTip(
      tr("predictive: latency-compensated with feed-forward; optimal (3.7) and "
         "proportional (3.4): the thesis laws"));
  tb->addWidget(m_law);
  connect(m_law, &QComboBox::currentTextChanged, this, [this](const QString& name) {
    if (m_bridge) {
      m_bridge->setServoLaw(name);
    }
  });
  tb->addSeparator();
  m_path = new QComboBox(tb);
  m_path->setToolTip(tr("The path Run trajectory follows"));
  m_path->addItems({QStringLiteral("circle"), QStringLiteral("square"), QStringLiteral("sine")});
  tb->addWidget(m_path);
  QAction* traj = tb->addAction(tr("Run trajectory"));
  traj->setObjectName(QStringLiteral("run_trajectory"));
  traj->setToolTip(tr("Follow the chosen path (40 px, 8 s period) from where the tip is"));
  connect(traj, &QAction::triggered, this, [this] {
    if (m_bridge) {
      m_bridge->startTrajectory(m_path->currentText(), 40.0, 8.0, 8.0);
    }
  });
  QAction* focus = tb->addAction(tr("Autofocus"));
  focus->setObjectName(QStringLiteral("autofocus"));
  focus->setToolTip(
      tr("Focus the fine view on the probe tip (or the image centre): Fibonacci search over "
         "+-300 um of the focus drive, normalized variance, 5 um resolution"));
  connect(focus, &QAction::triggered, this, [this] {
    if (m_bridge) {
      m_bridge->autofocus(QStringLiteral("fine"), 300.0, 5.0);
    }
  });
  m_zoom = new QDoubleSpinBox(tb);
  m_zoom->setObjectName(QStringLiteral("zoom"));
  m_zoom->setPrefix(tr("zoom "));
  m_zoom->setSuffix(QStringLiteral("x"));
  m_zoom->setDecimals(2);
  m_zoom->setRange(0.75, 11.25);
  m_zoom->setSingleStep(0.25);
  m_zoom->setKeyboardTracking(false);  // one command when the value is entered, not per digit
  m_zoom->setToolTip(
      tr("Total zoom of the fine camera; the calibration of the new zoom is loaded from the store "
         "(or the nearest zoom's, scaled), and the online estimate measures M from the probe tip "
         "and installs it a few frames after the zoom stops"));
  tb->addWidget(m_zoom);
  connect(m_zoom, &QDoubleSpinBox::valueChanged, this, [this](double z) {
    if (m_bridge && m_zoomFromUser) {
      m_bridge->setZoom(z);
    }
  });
  QAction* calibrate = tb->addAction(tr("Calibrate..."));
  calibrate->setObjectName(QStringLiteral("calibrate"));
  calibrate->setToolTip(
      tr("The calibration wizard: choose a camera and a method (a virtual pattern traced by the "
         "probe, gripper or sample stage, or a glass grid), run it, review the result and accept "
         "it (saved to the store, used at once)"));
  connect(calibrate, &QAction::triggered, this, [this] {
    if (m_bridge) {
      auto* wizard = new CalibrationWizard(m_bridge, this);
      wizard->setAttribute(Qt::WA_DeleteOnClose);
      wizard->open();
    }
  });
  QAction* cancel = tb->addAction(tr("Cancel"));
  cancel->setObjectName(QStringLiteral("cancel_task"));
  cancel->setToolTip(tr("Stop the running task (it winds down: a compression returns first)"));
  connect(cancel, &QAction::triggered, this, [this] {
    if (m_bridge) {
      m_bridge->cancelTask();
    }
  });
  QAction* findTip = tb->addAction(tr("Find tip"));
  findTip->setObjectName(QStringLiteral("find_tip"));
  findTip->setToolTip(tr("Search the fine view for the probe again (after moving it by hand)"));
  connect(findTip, &QAction::triggered, this, [this] {
    if (m_bridge) {
      m_bridge->findProbeTip();
    }
  });
  QAction* snapAll = tb->addAction(tr("Snap"));
  snapAll->setObjectName(QStringLiteral("snap"));
  snapAll->setShortcut(QKeySequence::Save);
  snapAll->setToolTip(
      tr("Save every view's newest frame as a TIFF (16 bits kept, with pixel size, stage "
         "positions, zoom, exposure and time for Fiji or napari) into the run folder's snaps/ "
         "(Ctrl+S; right-click a view to snap it alone)"));
  connect(snapAll, &QAction::triggered, this, [this] { snap(m_views.keys()); });
  if (!m_recordDir.isEmpty()) {
    QAction* folder = tb->addAction(tr("Run folder"));
    folder->setObjectName(QStringLiteral("open_run_folder"));
    folder->setToolTip(tr("Open this session's record: %1").arg(m_recordDir));
    connect(folder, &QAction::triggered, this,
            [this] { QDesktopServices::openUrl(QUrl::fromLocalFile(m_recordDir)); });
  }
  QAction* tare = tb->addAction(tr("Tare"));
  tare->setObjectName(QStringLiteral("tare_probe_force"));
  tare->setToolTip(
      tr("Zero the probe's force sensor at its current load (probe clear of contact)"));
  connect(tare, &QAction::triggered, this, [this] {
    if (m_bridge) {
      m_bridge->tare(QStringLiteral("probe"));
    }
  });
  QAction* reset = tb->addAction(tr("Reset safety"));
  reset->setObjectName(QStringLiteral("reset_safety"));
  reset->setToolTip(tr("Clear a latched safety trip (force stop, watchdog, device fault)"));
  connect(reset, &QAction::triggered, this, [this] {
    if (m_bridge) {
      m_bridge->resetSafety();
    }
  });

  auto* spacer = new QWidget(tb);
  spacer->setSizePolicy(QSizePolicy::Expanding, QSizePolicy::Preferred);
  tb->addWidget(spacer);
  m_estop = new QPushButton(tr("EMERGENCY STOP (Esc)"), tb);
  m_estop->setObjectName(QStringLiteral("emergency_stop"));
  m_estop->setMinimumHeight(40);
  m_estop->setToolTip(
      tr("Stop every stage at once (also Esc); motion stays disabled until this button is pressed "
         "again"));
  m_estop->setStyleSheet(QStringLiteral(
      "QPushButton{background:#c62828;color:white;font-weight:bold;padding:4px 16px;}"));
  tb->addWidget(m_estop);
  connect(m_estop, &QPushButton::clicked, this, &MainWindow::onEmergencyButton);
  auto* esc = new QShortcut(QKeySequence(Qt::Key_Escape), this);
  esc->setContext(Qt::ApplicationShortcut);
  connect(esc, &QShortcut::activated, this, [this] {
    if (m_bridge && !m_estopLatched) {
      m_bridge->emergencyStop();
    }
  });
}

QWidget* MainWindow::buildStatusPanel() {
  auto* panel = new QWidget(this);
  auto* lay = new QVBoxLayout(panel);
  m_task = new QLabel(tr("no task"), panel);
  m_task->setWordWrap(true);
  m_progress = new QProgressBar(panel);
  m_progress->setRange(0, 1000);
  m_progress->setTextVisible(false);
  m_safety = new QLabel(panel);
  m_safety->setWordWrap(true);
  m_numbers = new QLabel(panel);
  m_numbers->setObjectName(QStringLiteral("status_numbers"));
  m_numbers->setTextFormat(Qt::PlainText);
  m_numbers->setWordWrap(true);
  m_numbers->setFont(QFont(QStringLiteral("monospace"), 9));
  m_plots = new PlotPanel(panel);
  lay->addWidget(m_task);
  lay->addWidget(m_progress);
  lay->addWidget(m_safety);
  lay->addWidget(m_numbers);
  lay->addWidget(m_plots, 1);
  panel->setMinimumWidth(320);
  return panel;
}

void MainWindow::buildDocks(const SessionInfo& session) {
  // The left column: stages and display contrast as tabs, so the views keep their width.
  m_contrast = new ContrastPanel(
      {QStringLiteral("fine"), QStringLiteral("coarse"), QStringLiteral("side")}, this);
  auto* display = new QDockWidget(tr("Display"), this);
  display->setObjectName(QStringLiteral("contrast_dock"));
  display->setWidget(m_contrast);
  addDockWidget(Qt::LeftDockWidgetArea, display);
  if (m_bridge && !session.stages.isEmpty()) {
    const QString file = session.record_dir.isEmpty()
                             ? QString()
                             : session.record_dir + QStringLiteral("/positions.json");
    m_stagePanel = new StagePanel(session.stages, m_bridge, file, this);
    auto* dock = new QDockWidget(tr("Stages"), this);
    dock->setObjectName(QStringLiteral("stage_dock"));
    dock->setWidget(m_stagePanel);
    addDockWidget(Qt::LeftDockWidgetArea, dock);
    tabifyDockWidget(dock, display);
    dock->raise();
    connect(m_bridge, &EngineBridge::snapshotUpdated, m_stagePanel, &StagePanel::showSnapshot);
    connect(m_stagePanel, &StagePanel::message, this,
            [this](const QString& m) { statusBar()->showMessage(m, 5000); });
  }
  if (m_bridge) {
    // Camera settings and the backlight: a third tab of the left column.
    m_cameraPanel = new CameraPanel(
        {QStringLiteral("fine"), QStringLiteral("coarse"), QStringLiteral("side")}, m_bridge, this);
    auto* cameras = new QDockWidget(tr("Camera"), this);
    cameras->setObjectName(QStringLiteral("camera_dock"));
    cameras->setWidget(m_cameraPanel);
    addDockWidget(Qt::LeftDockWidgetArea, cameras);
    tabifyDockWidget(display, cameras);
    if (auto* stages = findChild<QDockWidget*>(QStringLiteral("stage_dock"))) {
      stages->raise();
    }
    connect(m_bridge, &EngineBridge::snapshotUpdated, m_cameraPanel, &CameraPanel::showSnapshot);
  }
  if (m_bridge) {
    // The bottom: the session's log and the devices, as tabs.
    m_log = new LogPanel(this);
    auto* log = new QDockWidget(tr("Log"), this);
    log->setObjectName(QStringLiteral("log_dock"));
    log->setWidget(m_log);
    addDockWidget(Qt::BottomDockWidgetArea, log);
    connect(m_bridge, &EngineBridge::engineEventAt, m_log, &LogPanel::addEvent);
    m_devices = new DevicePanel(this);
    m_devices->setBridge(m_bridge);
    auto* devices = new QDockWidget(tr("Devices"), this);
    devices->setObjectName(QStringLiteral("device_dock"));
    devices->setWidget(m_devices);
    addDockWidget(Qt::BottomDockWidgetArea, devices);
    tabifyDockWidget(log, devices);
    log->raise();
    // The side columns reach the bottom: the log sits under the views only.
    setCorner(Qt::BottomLeftCorner, Qt::LeftDockWidgetArea);
    setCorner(Qt::BottomRightCorner, Qt::RightDockWidgetArea);
    resizeDocks({log}, {150}, Qt::Vertical);
    connect(m_bridge, &EngineBridge::snapshotUpdated, m_devices, &DevicePanel::showSnapshot);
  }
}

void MainWindow::onEmergencyButton() {
  if (!m_bridge) {
    return;
  }
  if (m_estopLatched) {
    m_bridge->resetEmergencyStop();
  } else {
    m_bridge->emergencyStop();
  }
}

void MainWindow::onEngineEvent(const QString& type, const QString& message) {
  statusBar()->showMessage(message.isEmpty() ? type : type + QStringLiteral(": ") + message, 8000);
  // Where the servo's Jacobian came from: the store, a fallback, a bootstrap, a calibration.
  static const QStringList kJacobianEvents = {QStringLiteral("calibration_loaded"),
                                              QStringLiteral("calibration_fallback"),
                                              QStringLiteral("jacobian_scaled"),
                                              QStringLiteral("jacobian_bootstrapped"),
                                              QStringLiteral("calibration_saved"),
                                              QStringLiteral("calibration_not_saved"),
                                              QStringLiteral("jacobian_cleared"),
                                              QStringLiteral("online_calibration_converging"),
                                              QStringLiteral("online_calibration_converged")};
  if (kJacobianEvents.contains(type)) {
    m_jacobianText = type + QStringLiteral(": ") + message;
  }
}

void MainWindow::showSnapshot(umanip::SnapshotPtr snapshot) {
  if (!snapshot) {
    return;
  }
  const Snapshot& s = *snapshot;
  for (auto it = m_views.begin(); it != m_views.end(); ++it) {
    auto cam = s.cameras.find(it.key().toStdString());
    if (cam == s.cameras.end() || !cam->second.frame) {
      it.value()->setMessage(tr("no frames from camera '%1'").arg(it.key()));
      continue;
    }
    it.value()->setFrame(m_contrast->render(it.key(), cam->second.frame),
                         overlaysFor(s, cam->first));
    it.value()->setPixelSizeUm(pixelSizeUm(s, cam->first).value_or(0.0));
  }

  m_task->setText(phaseText(s.task) +
                  (s.task.message.empty()
                       ? QString()
                       : QStringLiteral("\n") + QString::fromStdString(s.task.message)));
  m_progress->setValue(static_cast<int>(s.task.progress * 1000.0));

  bool latched = s.safety.emergency_stop;
  if (latched != m_estopLatched) {
    m_estopLatched = latched;
    m_estop->setText(latched ? tr("RESET EMERGENCY STOP") : tr("EMERGENCY STOP (Esc)"));
    m_estop->setStyleSheet(
        latched ? QStringLiteral("QPushButton{background:#f9a825;color:black;font-weight:bold;"
                                 "padding:4px 16px;}")
                : QStringLiteral("QPushButton{background:#c62828;color:white;font-weight:bold;"
                                 "padding:4px 16px;}"));
  }
  QString safety;
  if (s.safety.emergency_stop) {
    safety = tr("EMERGENCY STOP latched: all motion disabled");
  } else if (s.safety.latched) {
    safety = tr("Safety trip (%1): %2")
                 .arg(QString::fromLatin1(tripKindName(s.safety.latch_kind).data()),
                      QString::fromStdString(s.safety.latch_reason));
  } else {
    safety = s.safety.force_warning ? tr("force warning: velocity reduced") : tr("safety: ok");
  }
  m_safety->setText(safety);
  m_safety->setStyleSheet(s.safety.emergency_stop || s.safety.latched
                              ? QStringLiteral("color:#c62828;font-weight:bold;")
                              : QString());

  QString n;
  auto err = s.task.telemetry.find("error_px");
  if (s.task.phase == TaskPhase::Running && err != s.task.telemetry.end()) {
    auto settled = s.task.telemetry.find("settled");
    n += QStringLiteral("servo error %1 px%2\n")
             .arg(err->second, 0, 'f', 2)
             .arg(settled != s.task.telemetry.end() && settled->second > 0.5 ? tr(" (settled)")
                                                                             : QString());
  }
  n += QStringLiteral("tick %1  period %2 ms\njitter rms %3 ms  max %4 ms\noverruns %5\n")
           .arg(s.timing.ticks)
           .arg(s.timing.last_period_s * 1e3, 0, 'f', 1)
           .arg(s.timing.jitter_rms_s * 1e3, 0, 'f', 2)
           .arg(s.timing.jitter_max_s * 1e3, 0, 'f', 2)
           .arg(s.timing.overruns);
  for (const auto& [name, cam] : s.cameras) {
    n += QStringLiteral("%1: %2 frames, %3 dropped\n")
             .arg(QString::fromStdString(name))
             .arg(cam.frames_received)
             .arg(cam.frames_dropped);
  }
  if (s.optics) {
    n += QStringLiteral("zoom %1x%2  focus %3 um%4\n")
             .arg(s.optics->zoom, 0, 'f', 2)
             .arg(s.optics->zoom_moving ? tr(" (moving)") : QString())
             .arg(s.optics->focus_um, 0, 'f', 1)
             .arg(s.optics->focus_moving ? tr(" (moving)") : QString());
  }
  for (const auto& [name, f] : s.forces) {
    n += QStringLiteral("force %1: %2 uN%3\n")
             .arg(QString::fromStdString(name))
             .arg(f.latest_uN, 0, 'f', 1)
             .arg(f.stale ? tr(" (stale)") : QString());
  }
  if (s.optics && !m_zoom->hasFocus() && std::abs(m_zoom->value() - s.optics->target_zoom) > 1e-6) {
    m_zoomFromUser = false;  // show the drive's target without commanding it again
    m_zoom->setValue(s.optics->target_zoom);
    m_zoomFromUser = true;
  }
  // A calibration in use: a task that saved it (or had no store to), or the wizard's acceptance.
  const bool decided = s.task.result.contains("saved_to") || s.task.result.contains("not_saved");
  if ((s.task.name == "virtual-pattern" || s.task.name == "glass-pattern" ||
       s.task.name == "accept-calibration") &&
      s.task.phase == TaskPhase::Succeeded && s.task.result.contains("calibration") && decided) {
    const nlohmann::json& c = s.task.result["calibration"];
    m_calibrationText =
        tr("calibrated: M %1, reprojection %2 px mean (%3 points)")
            .arg(c.value("/model/M"_json_pointer, 0.0), 0, 'f', 4)
            .arg(c.value("/reprojection/mean_px"_json_pointer, 0.0), 0, 'f', 3)
            .arg(s.task.result.value("points", 0) - s.task.result.value("dropped", 0));
  }
  if (!m_calibrationText.isEmpty()) {
    n += m_calibrationText + QStringLiteral("\n");
  }
  auto j = s.jacobians.find({"fine", "probe"});
  n += j == s.jacobians.end() ? tr("image Jacobian: none yet (the first servo measures one)\n")
                              : QString();
  if (!m_jacobianText.isEmpty()) {
    n += m_jacobianText + QStringLiteral("\n");
  }
  n += onlineCalibrationText(s);
  m_numbers->setText(n);

  m_clock->setText(tr("t = %1 s").arg(s.t_s, 0, 'f', 2));
}

QString MainWindow::snapDir() const {
  if (!m_recordDir.isEmpty()) {
    return m_recordDir + QStringLiteral("/snaps");
  }
  return QStandardPaths::writableLocation(QStandardPaths::PicturesLocation) +
         QStringLiteral("/micromanip");
}

QStringList MainWindow::snap(const QStringList& cameras) {
  SnapshotPtr s = m_bridge ? m_bridge->snapshot() : nullptr;
  if (!s) {
    statusBar()->showMessage(tr("snap: no frame yet"), 5000);
    return {};
  }
  QStringList errors;
  const QStringList written = snapCameras(*s, cameras, snapDir(), &errors);
  statusBar()->showMessage(errors.isEmpty()
                               ? tr("snapped %1 view(s) to %2").arg(written.size()).arg(snapDir())
                               : tr("snap: %1").arg(errors.join(QStringLiteral("; "))),
                           8000);
  return written;
}

CameraWidget* MainWindow::view(const QString& camera) const {
  return m_views.value(camera);
}

}  // namespace umanip
