// SPDX-License-Identifier: GPL-3.0-or-later
// The window's test bench: the simulated workstation (zoom 1, the probe tip at the fine view's
// centre clear of spheres) in lockstep, the bridge, and the window on its session with its stages
// and a run folder in a temporary directory. step(n) ticks the engine, polls the bridge and
// repaints. Truth (the SimWorld) is the test's alone.
#pragma once

#include <memory>

#include <gtest/gtest.h>

#include <QApplication>
#include <QTemporaryDir>
#include <QTest>

#include "app/experiments/SimBench.h"
#include "app/session/Config.h"
#include "ui/EngineBridge.h"
#include "ui/MainWindow.h"

namespace umanip {

class WindowBench : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(dir.isValid());
    SimBenchOptions o;
    o.zoom = 1.0;
    o.scene = probeAtViewCentre(1.0, 30.0, false);
    auto b = openSimBench(defaultWorkstationConfig(), 7, o);
    ASSERT_TRUE(b) << b.status().toString();
    rig = std::make_unique<SimBench>(std::move(*b));
    bridge = std::make_unique<EngineBridge>(rig->engine(), rig->session->tasks());
    openWindow();
  }
  /// (Re)opens the window on the same session (a restart of the window, not of the session).
  void openWindow() {
    window.reset();
    window = std::make_unique<MainWindow>(info(), bridge.get());
    window->resize(1400, 900);
    window->show();
    ASSERT_TRUE(QTest::qWaitForWindowExposed(window.get()));
    step(2);
  }
  MainWindow::SessionInfo info() const {
    return {QStringLiteral("test"),
            true,
            dir.path(),
            describeStages(rig->session->devices()),
            dir.filePath(QStringLiteral("settings.ini")),
            config_file};
  }
  void TearDown() override {
    window.reset();
    bridge.reset();
    rig.reset();
  }
  void step(int n) {
    ASSERT_TRUE(rig->engine().runTicks(static_cast<std::size_t>(n)).ok());
    bridge->poll();
    QApplication::processEvents();
  }
  /// Ticks until the stage's true position stops changing (at most max_ticks).
  void settle(const std::string& stage, int max_ticks = 300) {
    std::vector<double> prev = rig->world->stageTruthUm(stage);
    int still = 0;
    for (int i = 0; i < max_ticks && still < 5; ++i) {
      step(1);
      std::vector<double> now = rig->world->stageTruthUm(stage);
      double d = 0.0;
      for (std::size_t k = 0; k < now.size(); ++k) {
        d = std::max(d, std::abs(now[k] - prev[k]));
      }
      still = d < 1e-4 ? still + 1 : 0;
      prev = now;
    }
  }
  std::vector<double> encoders(const std::string& stage) const {
    return bridge->snapshot()->stages.at(stage).position_um;
  }

  QTemporaryDir dir;
  QString config_file;  ///< the SessionInfo's config (none: the built-in one)
  std::unique_ptr<SimBench> rig;
  std::unique_ptr<EngineBridge> bridge;
  std::unique_ptr<MainWindow> window;
};

}  // namespace umanip
