// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip: the operator GUI on the configured workstation (simulated by default).
//   micromanip [--config FILE] [--set key=value]... [--screenshot FILE.png --quit-after MS]
#include <iostream>
#include <string_view>

#include <QApplication>
#include <QCommandLineParser>
#include <QTimer>

#include "app/Version.h"
#include "app/cli/Config.h"
#include "ui/MainWindow.h"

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
  parser.addVersionOption();
  QCommandLineOption configOpt(QStringLiteral("config"), QStringLiteral("Workstation config JSON."),
                               QStringLiteral("FILE"));
  QCommandLineOption screenshotOpt(QStringLiteral("screenshot"),
                                   QStringLiteral("Save the window to FILE.png and exit."),
                                   QStringLiteral("FILE"));
  QCommandLineOption quitOpt(QStringLiteral("quit-after"),
                             QStringLiteral("Exit after MS milliseconds (screenshot first)."),
                             QStringLiteral("MS"));
  parser.addOption(configOpt);
  parser.addOption(screenshotOpt);
  parser.addOption(quitOpt);
  parser.process(app);

  nlohmann::json config = umanip::defaultWorkstationConfig();
  if (parser.isSet(configOpt)) {
    auto loaded = umanip::loadWorkstationConfig(parser.value(configOpt).toStdString());
    if (!loaded) {
      std::cerr << "micromanip: " << loaded.error().message() << '\n';
      return 2;
    }
    config = *loaded;
  }
  std::string name = config.value("/workstation/name"_json_pointer, std::string("workstation"));

  umanip::MainWindow window(QString::fromStdString(name));
  window.show();

  if (parser.isSet(quitOpt) || parser.isSet(screenshotOpt)) {
    bool ok = true;
    int ms = parser.isSet(quitOpt) ? parser.value(quitOpt).toInt(&ok) : 1000;
    if (!ok || ms < 0) {
      std::cerr << "micromanip: --quit-after " << parser.value(quitOpt).toStdString()
                << ": expected a non-negative number of milliseconds\n";
      return 2;
    }
    QString shot = parser.value(screenshotOpt);
    QTimer::singleShot(ms, &app, [&window, &app, shot] {
      if (!shot.isEmpty() && !window.grab().save(shot)) {
        std::cerr << "micromanip: cannot write screenshot " << shot.toStdString() << '\n';
        app.exit(2);
        return;
      }
      app.quit();
    });
  }
  return app.exec();
}
