// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip: the operator GUI on the configured workstation (simulated by default).
//   micromanip [--config FILE] [--seed N] [--set key=value]... [--screenshot FILE.png]
//              [--quit-after MS]
// Composition: the workstation and the engine with the vision pipeline (the servo rig shared with
// the headless experiments), the engine's real-time thread, one EngineBridge, the window.
// Shutdown is ordered: window, bridge, engine thread (joined; it stops every stage), devices.
#include <iostream>
#include <string_view>

#include <QApplication>
#include <QCommandLineParser>
#include <QTimer>

#include "app/Version.h"
#include "app/cli/CalibrationExperiment.h"
#include "app/cli/Config.h"
#include "app/cli/Params.h"
#include "app/cli/ServoExperiments.h"
#include "ui/EngineBridge.h"
#include "ui/MainWindow.h"

namespace {

std::vector<umanip::ParamSpec> guiParams() {
  using umanip::ParamType;
  return {
      {"zoom", ParamType::Number, 1.0, 0.75, 11.25, {}, "", "zoom of the fine camera at start"},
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
       "start following this path at launch (demonstrations, screenshots)"},
      {"calibrate",
       ParamType::Bool,
       false,
       -INFINITY,
       INFINITY,
       {},
       "",
       "start the virtual-pattern calibration at launch (demonstrations, screenshots)"},
  };
}

int fail(const std::string& msg, int code = 2) {
  std::cerr << "micromanip: " << msg << '\n';
  return code;
}

}  // namespace

int main(int argc, char** argv) {
  // Answer --version without a display, and render screenshots on the offscreen platform when
  // there is no display to open.
  bool wantsScreenshot = false;
  for (int i = 1; i < argc; ++i) {
    std::string_view a(argv[i]);
    if (a == "--version" || a == "-v") {
      std::cout << "micromanip " << umanip::kVersion << '\n';
      return 0;
    }
    wantsScreenshot = wantsScreenshot || a == "--screenshot" || a.starts_with("--screenshot=");
  }
  if (wantsScreenshot && qEnvironmentVariableIsEmpty("DISPLAY") &&
      qEnvironmentVariableIsEmpty("WAYLAND_DISPLAY") &&
      qEnvironmentVariableIsEmpty("QT_QPA_PLATFORM")) {
    qputenv("QT_QPA_PLATFORM", "offscreen");
  }
  QApplication app(argc, argv);
  QApplication::setApplicationName(QStringLiteral("micromanip"));
  QApplication::setApplicationVersion(QString::fromLatin1(umanip::kVersion));

  QCommandLineParser parser;
  parser.setApplicationDescription(QStringLiteral("MicroManip operator window"));
  parser.addHelpOption();
  QCommandLineOption configOpt(QStringLiteral("config"), QStringLiteral("Workstation config JSON."),
                               QStringLiteral("FILE"));
  QCommandLineOption seedOpt(QStringLiteral("seed"), QStringLiteral("Simulator seed."),
                             QStringLiteral("N"), QStringLiteral("1"));
  QCommandLineOption setOpt(QStringLiteral("set"),
                            QStringLiteral("key=value (zoom, law, trajectory); repeatable."),
                            QStringLiteral("KEY=VALUE"));
  QCommandLineOption screenshotOpt(QStringLiteral("screenshot"),
                                   QStringLiteral("Save the window to FILE.png and exit."),
                                   QStringLiteral("FILE"));
  QCommandLineOption quitOpt(QStringLiteral("quit-after"),
                             QStringLiteral("Exit after MS milliseconds (screenshot first)."),
                             QStringLiteral("MS"));
  for (const auto* o : {&configOpt, &seedOpt, &setOpt, &screenshotOpt, &quitOpt}) {
    parser.addOption(*o);
  }
  parser.process(app);

  nlohmann::json config = umanip::defaultWorkstationConfig();
  if (parser.isSet(configOpt)) {
    auto loaded = umanip::loadWorkstationConfig(parser.value(configOpt).toStdString());
    if (!loaded) {
      return fail(loaded.error().message());
    }
    config = *loaded;
  }
  bool seedOk = false;
  qulonglong seed = parser.value(seedOpt).toULongLong(&seedOk);
  if (!seedOk) {
    return fail("--seed " + parser.value(seedOpt).toStdString() +
                ": expected a non-negative integer");
  }
  std::vector<std::string> sets;
  for (const QString& s : parser.values(setOpt)) {
    sets.push_back(s.toStdString());
  }
  auto params = umanip::parseParams(guiParams(), sets);
  if (!params) {
    return fail(params.error().message());
  }
  int quitMs = -1;
  if (parser.isSet(quitOpt) || parser.isSet(screenshotOpt)) {
    bool ok = true;
    quitMs = parser.isSet(quitOpt) ? parser.value(quitOpt).toInt(&ok) : 1000;
    if (!ok || quitMs < 0) {
      return fail("--quit-after " + parser.value(quitOpt).toStdString() +
                  ": expected a non-negative number of milliseconds");
    }
  }

  umanip::ServoRigOptions options;
  options.zoom = params->number("zoom");
  auto rig = umanip::makeServoRig(config, seed, options);
  if (!rig) {
    return fail("cannot start the workstation: " + rig.error().toString(),
                umanip::exitCodeFor(rig.error()));
  }
  umanip::Engine& engine = *(*rig)->engine;
  if (umanip::Status s = engine.start(); !s) {
    return fail("cannot start the engine: " + s.toString(), umanip::exitCodeFor(s));
  }

  std::string name = config.value("/workstation/name"_json_pointer, std::string("workstation"));
  int rc = 0;
  {
    umanip::EngineBridge bridge(engine);
    bridge.setServoLaw(*umanip::parseServoLaw(params->text("law")));
    umanip::ServoRig& r = **rig;
    bridge.setCalibrationTask([&r]() -> umanip::Expected<std::shared_ptr<umanip::Task>> {
      return std::shared_ptr<umanip::Task>(
          std::make_shared<umanip::VirtualPatternTask>(umanip::probeVirtualPattern(r)));
    });
    umanip::MainWindow window(QString::fromStdString(name), &bridge);
    window.show();
    if (params->flag("calibrate")) {
      bridge.calibrate();
    }
    if (params->text("trajectory") != "none") {
      bridge.startTrajectory(QString::fromStdString(params->text("trajectory")), 40.0, 8.0, 60.0);
    }
    if (quitMs >= 0) {
      QString shot = parser.value(screenshotOpt);
      QTimer::singleShot(quitMs, &app, [&window, &app, &bridge, shot] {
        bridge.poll();  // paint the newest state, not the one of the last timer tick
        QApplication::processEvents();
        if (!shot.isEmpty() && !window.grab().save(shot)) {
          std::cerr << "micromanip: cannot write screenshot " << shot.toStdString() << '\n';
          app.exit(2);
          return;
        }
        app.quit();
      });
    }
    rc = app.exec();
  }
  engine.stop();
  (void)(*rig)->sim.devices.shutdownAll();
  return rc;
}
