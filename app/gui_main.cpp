// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip: the operator window on the configured workstation (simulated by default, or a lab's
// devices with a lab config).
//   micromanip [--config FILE] [--seed N] [--set key=value]... [--record DIR | --no-record]
//              [--screenshot FILE.png] [--quit-after MS]
// Without --config: /etc/micromanip/workstation.json, then ~/.config/micromanip/workstation.json,
// merged over the built-in simulated workstation.
// Composition: the one device factory builds the workstation the config names, a Session is opened
// on it (perception, engine, task factory, calibration store, session record), its engine runs
// its real-time thread, one EngineBridge connects it to the window. Shutdown is ordered: window,
// bridge, session (the engine thread joined, every stage stopped, the devices shut down).
#include <iostream>
#include <memory>
#include <string_view>

#include <QApplication>
#include <QCommandLineParser>
#include <QDockWidget>
#include <QDoubleSpinBox>
#include <QMessageBox>
#include <QTimer>

#include "app/Version.h"
#include "app/session/Config.h"
#include "app/session/ExitCodes.h"
#include "app/session/Params.h"
#include "app/session/Session.h"
#include "app/workstation/ConfigCheck.h"
#include "app/workstation/WorkstationFactory.h"
#include "ui/CompressionPanel.h"
#include "ui/EngineBridge.h"
#include "ui/MainWindow.h"

namespace {

std::vector<umanip::ParamSpec> guiParams() {
  using umanip::ParamType;
  return {
      {"zoom",
       ParamType::Number,
       0.0,
       0.0,
       11.25,
       {},
       "",
       "drive the zoom here at start (0: stay)"},
      {"law",
       ParamType::Text,
       "predictive",
       -INFINITY,
       INFINITY,
       {"predictive", "optimal", "proportional"},
       "",
       "servo law of the click-to-servo and trajectory commands"},
      {"trajectory",
       ParamType::Text,
       "none",
       -INFINITY,
       INFINITY,
       {"none", "circle", "square", "sine"},
       "",
       "once the probe tip is found, follow this path (demonstrations, screenshots)"},
      {"calibrate",
       ParamType::Bool,
       false,
       -INFINITY,
       INFINITY,
       {},
       "",
       "once the probe tip is found, run the virtual-pattern calibration (demonstrations)"},
      {"compress",
       ParamType::Bool,
       false,
       -INFINITY,
       INFINITY,
       {},
       "",
       "at start, run a compression from the compression panel (demonstrations: the embryo "
       "workstation, --config resources/configs/embryo.sim.json)"},
      {"compress_speed_um_s",
       ParamType::Number,
       5.0,
       0.1,
       100.0,
       {},
       "um/s",
       "the compression panel's speed at start"},
      {"compress_force_uN",
       ParamType::Number,
       1000.0,
       1.0,
       1e4,
       {},
       "uN",
       "the compression panel's force limit at start"},
  };
}

int fail(const std::string& msg, int code, bool dialog) {
  std::cerr << "micromanip: " << msg << '\n';
  if (dialog) {
    QMessageBox::critical(nullptr, QStringLiteral("MicroManip"), QString::fromStdString(msg));
  }
  return code;
}

bool hasDisplay() {
  return !qEnvironmentVariableIsEmpty("DISPLAY") ||
         !qEnvironmentVariableIsEmpty("WAYLAND_DISPLAY") ||
         !qEnvironmentVariableIsEmpty("QT_QPA_PLATFORM");
}

}  // namespace

int main(int argc, char** argv) {
  // Answer --version without a display; render screenshots and print the help on the offscreen
  // platform when there is no display to open (a window cannot open without one).
  bool headless_ok = false;
  for (int i = 1; i < argc; ++i) {
    std::string_view a(argv[i]);
    if (a == "--version" || a == "-v") {
      std::cout << "micromanip " << umanip::kVersion << '\n';
      return 0;
    }
    headless_ok = headless_ok || a == "--help" || a == "-h" || a == "--help-all" ||
                  a == "--screenshot" || a.starts_with("--screenshot=");
  }
  if (headless_ok && !hasDisplay()) {
    qputenv("QT_QPA_PLATFORM", "offscreen");
  }
  if (!hasDisplay()) {
    std::cerr
        << "micromanip: no display (DISPLAY and WAYLAND_DISPLAY are unset): the window "
           "cannot open; use micromanip-cli, or --screenshot FILE.png to render it offscreen\n";
    return umanip::kExitUsage;
  }
  QApplication app(argc, argv);
  QApplication::setApplicationName(QStringLiteral("micromanip"));
  QApplication::setApplicationVersion(QString::fromLatin1(umanip::kVersion));

  QCommandLineParser parser;
  parser.setApplicationDescription(
      QStringLiteral("MicroManip operator window: the workstation the config names (the simulated "
                     "one by default)"));
  parser.addHelpOption();
  QCommandLineOption configOpt(QStringLiteral("config"), QStringLiteral("Workstation config JSON."),
                               QStringLiteral("FILE"));
  QCommandLineOption seedOpt(QStringLiteral("seed"), QStringLiteral("Simulator seed."),
                             QStringLiteral("N"), QStringLiteral("1"));
  QCommandLineOption setOpt(
      QStringLiteral("set"),
      QStringLiteral("key=value (zoom, law, trajectory, calibrate, compress, compress_speed_um_s, "
                     "compress_force_uN); repeatable."),
      QStringLiteral("KEY=VALUE"));
  QCommandLineOption recordOpt(
      QStringLiteral("record"),
      QStringLiteral("Record the session in DIR (default: a new folder under "
                     "$XDG_DATA_HOME/micromanip/runs)."),
      QStringLiteral("DIR"));
  QCommandLineOption noRecordOpt(QStringLiteral("no-record"),
                                 QStringLiteral("Do not record the session."));
  QCommandLineOption screenshotOpt(QStringLiteral("screenshot"),
                                   QStringLiteral("Save the window to FILE.png and exit."),
                                   QStringLiteral("FILE"));
  QCommandLineOption dockOpt(
      QStringLiteral("screenshot-dock"),
      QStringLiteral("With --screenshot: save only the dock NAME (stage_dock, device_dock, "
                     "camera_dock, contrast_dock, log_dock, status_dock), raised first."),
      QStringLiteral("NAME"));
  QCommandLineOption quitOpt(QStringLiteral("quit-after"),
                             QStringLiteral("Exit after MS milliseconds (screenshot first)."),
                             QStringLiteral("MS"));
  for (const auto* o : {&configOpt, &seedOpt, &setOpt, &recordOpt, &noRecordOpt, &screenshotOpt,
                        &dockOpt, &quitOpt}) {
    parser.addOption(*o);
  }
  parser.process(app);
  const bool dialog = !parser.isSet(screenshotOpt) && !parser.isSet(quitOpt) &&
                      qEnvironmentVariable("QT_QPA_PLATFORM") != QStringLiteral("offscreen");

  // --config FILE, else /etc/micromanip then ~/.config/micromanip; checked as a whole on load.
  std::optional<std::filesystem::path> config_file;
  if (parser.isSet(configOpt)) {
    config_file = parser.value(configOpt).toStdString();
  }
  auto loaded = umanip::loadCheckedConfig(config_file, umanip::installedConfigSearch());
  if (!loaded) {
    return fail(loaded.error().message(), umanip::kExitUsage, dialog);
  }
  const nlohmann::json config = *loaded;
  auto seed = umanip::parseSeed(parser.value(seedOpt).toStdString());
  if (!seed) {
    return fail(seed.error().message(), umanip::kExitUsage, dialog);
  }
  std::vector<std::string> sets;
  for (const QString& s : parser.values(setOpt)) {
    sets.push_back(s.toStdString());
  }
  auto params = umanip::parseParams(guiParams(), sets);
  if (!params) {
    return fail(params.error().message(), umanip::kExitUsage, dialog);
  }
  if (params->number("zoom") != 0.0 && params->number("zoom") < 0.75) {
    return fail("--set zoom=" + std::to_string(params->number("zoom")) +
                    ": a zoom is 0.75 to 11.25 (0: leave it where it is)",
                umanip::kExitUsage, dialog);
  }
  int quitMs = -1;
  if (parser.isSet(quitOpt) || parser.isSet(screenshotOpt)) {
    bool ok = true;
    quitMs = parser.isSet(quitOpt) ? parser.value(quitOpt).toInt(&ok) : 1000;
    if (!ok || quitMs < 0) {
      return fail("--quit-after " + parser.value(quitOpt).toStdString() +
                      ": expected a non-negative number of milliseconds",
                  umanip::kExitUsage, dialog);
    }
  }

  // The workstation the config names, by the one factory; then the session on its devices.
  auto built = umanip::buildWorkstation(config, *seed, umanip::clockFor(config));
  if (!built) {
    return fail("cannot start the workstation: " + built.error().toString(),
                umanip::exitCodeFor(built.error()), dialog);
  }
  umanip::SessionOptions so;
  so.pacing = umanip::SessionOptions::Pacing::RealTime;
  so.program = "micromanip";
  if (parser.isSet(noRecordOpt)) {
    so.record = umanip::SessionOptions::Record::None;
  } else if (parser.isSet(recordOpt)) {
    so.record = umanip::SessionOptions::Record::Folder;
    so.record_dir = parser.value(recordOpt).toStdString();
  }
  so.record_extra = {{"seed", *seed}, {"params", params->toJson()}};
  auto opened = umanip::Session::open(config, std::move(built->devices), so);
  if (!opened) {
    return fail("cannot open the session: " + opened.error().toString(),
                umanip::exitCodeFor(opened.error()), dialog);
  }
  umanip::Session& session = **opened;
  if (umanip::Status s = session.start(); !s) {
    return fail("cannot start the engine: " + s.toString(), umanip::exitCodeFor(s), dialog);
  }
  if (params->number("zoom") > 0.0) {
    session.engine().pushCommand(umanip::SetZoomCommand{params->number("zoom")});
  }

  int rc = 0;
  {
    umanip::EngineBridge bridge(session.engine(), session.tasks());
    bridge.setServoLaw(QString::fromStdString(params->text("law")));
    bridge.setFindProbeTip([&session] { session.findProbeTip(); });
    umanip::MainWindow::SessionInfo info{QString::fromStdString(session.name()),
                                         session.simulated(),
                                         QString::fromStdString(session.recordDir().string()),
                                         umanip::describeStages(session.devices()),
                                         QString(),
                                         parser.value(configOpt)};
    umanip::MainWindow window(info, &bridge);
    if (quitMs >= 0) {
      // A timed run (--quit-after, --screenshot) ends by itself: no question about a running task.
      window.setCloseConfirmation([](const QString&) { return true; });
    }
    window.show();
    if (auto* panel = window.findChild<umanip::CompressionPanel*>()) {
      panel->findChild<QDoubleSpinBox*>(QStringLiteral("compress_speed"))
          ->setValue(params->number("compress_speed_um_s"));
      panel->findChild<QDoubleSpinBox*>(QStringLiteral("compress_force_limit"))
          ->setValue(params->number("compress_force_uN"));
      if (params->flag("compress")) {
        // Started once the engine has read every stage (a fixed delay lost that race on a loaded
        // machine: "stage 'probe' has no position yet").
        panel->raise();
        auto pending = std::make_shared<QMetaObject::Connection>();
        *pending = QObject::connect(&bridge, &umanip::EngineBridge::snapshotUpdated, panel,
                                    [panel, pending](umanip::SnapshotPtr s) {
                                      if (!s || s->stages.empty()) {
                                        return;
                                      }
                                      for (const auto& [name, stage] : s->stages) {
                                        if (stage.position_um.empty()) {
                                          return;
                                        }
                                      }
                                      QObject::disconnect(*pending);
                                      panel->start();
                                    });
      }
    }
    // Demonstrations start once the probe tip is found (its image search takes a few frames).
    const bool calibrate = params->flag("calibrate");
    const QString trajectory = QString::fromStdString(params->text("trajectory"));
    bool started = !calibrate && trajectory == QStringLiteral("none");
    QObject::connect(&bridge, &umanip::EngineBridge::snapshotUpdated, &window,
                     [&](umanip::SnapshotPtr s) {
                       if (started || !s) {
                         return;
                       }
                       auto tip = s->features.find("probe_tip");
                       const bool zooming = s->optics && s->optics->zoom_moving;
                       if (tip == s->features.end() || !tip->second.valid || zooming) {
                         return;
                       }
                       started = true;
                       if (calibrate) {
                         bridge.calibrate();
                       } else {
                         bridge.startTrajectory(trajectory, 40.0, 8.0, 60.0);
                       }
                     });
    if (quitMs >= 0) {
      QString shot = parser.value(screenshotOpt);
      const QString dockName = parser.value(dockOpt);
      QDockWidget* dock = dockName.isEmpty() ? nullptr : window.findChild<QDockWidget*>(dockName);
      if (dock) {
        dock->raise();  // the tab shown when the screenshot is taken
      }
      QTimer::singleShot(quitMs, &app, [&window, &app, &bridge, shot, dock, dockName] {
        if (!dockName.isEmpty() && !dock) {
          std::cerr << "micromanip: no dock '" << dockName.toStdString() << "'\n";
          app.exit(umanip::kExitUsage);
          return;
        }
        bridge.poll();  // paint the newest state, not the one of the last timer tick
        QApplication::processEvents();
        const QPixmap picture = dock ? dock->grab() : window.grab();
        if (!shot.isEmpty() && !picture.save(shot)) {
          std::cerr << "micromanip: cannot write screenshot " << shot.toStdString() << '\n';
          app.exit(2);
          return;
        }
        app.quit();
      });
    }
    rc = app.exec();
  }
  if (umanip::Status s = session.close(); !s) {
    std::cerr << "micromanip: closing the workstation: " << s.toString() << '\n';
  }
  return rc;
}
