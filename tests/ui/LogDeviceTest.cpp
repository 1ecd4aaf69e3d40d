// SPDX-License-Identifier: GPL-3.0-or-later
// The log dock holds every event of the session the bridge reported, filterable by text and
// severity; the device panel shows each camera's frame rate and a fault injected through the
// simulated workstation (a camera unplugged, a stage controller's error), and Reconnect reopens the
// device.
#include <QPushButton>
#include <QSignalSpy>

#include "tests/ui/WindowBench.h"
#include "ui/DevicePanel.h"
#include "ui/LogPanel.h"

namespace umanip {
namespace {

using LogDeviceTest = WindowBench;

TEST_F(LogDeviceTest, TheLogHoldsTheSessionsEventsAndFilters) {
  LogPanel* log = window->logPanel();
  ASSERT_NE(log, nullptr);
  // The window saw the session's first snapshot: its events (the probe tip found) are there.
  const int at_open = log->eventCount();
  EXPECT_GT(at_open, 0);
  QSignalSpy spy(bridge.get(), &EngineBridge::engineEventAt);
  bridge->setZoom(20.0);  // outside the drive: refused
  step(2);
  bridge->setZoom(1.5);
  step(2);
  std::vector<double> far = rig->world->stageTruthUm("probe");
  far[0] = 1e7;  // beyond every limit: refused by the supervisor
  bridge->moveStage(QStringLiteral("probe"), far);
  step(2);
  bridge->cancelTask();
  step(2);
  ASSERT_GE(spy.count(), 3);
  ASSERT_EQ(log->eventCount(), at_open + spy.count());
  for (int i = 0; i < spy.count(); ++i) {
    EXPECT_EQ(log->eventText(at_open + i),
              spy.at(i).at(1).toString() + QStringLiteral(": ") + spy.at(i).at(2).toString());
  }
  int zoom = 0, warnings = 0;
  bool refused_zoom = false, set_zoom = false, refused_move = false;
  for (int i = 0; i < log->eventCount(); ++i) {
    const QString type = log->eventText(i).section(QLatin1Char(':'), 0, 0);
    zoom += type.contains(QStringLiteral("zoom")) ? 1 : 0;
    warnings += eventSeverity(type) >= Severity::Warning ? 1 : 0;
    refused_zoom = refused_zoom || type == QStringLiteral("zoom_refused");
    set_zoom = set_zoom || type == QStringLiteral("zoom_set");
    refused_move = refused_move || (eventSeverity(type) >= Severity::Warning &&
                                    log->eventText(i).contains(QStringLiteral("probe")));
  }
  EXPECT_TRUE(refused_zoom);
  EXPECT_TRUE(set_zoom);
  EXPECT_TRUE(refused_move);
  EXPECT_EQ(log->shownCount(), log->eventCount());
  log->setFilterText(QStringLiteral("ZOOM"));  // case-insensitive
  EXPECT_EQ(log->shownCount(), zoom);
  log->setFilterText(QString());
  log->setMinimumSeverity(Severity::Warning);
  EXPECT_EQ(log->shownCount(), warnings);
  EXPECT_LT(log->shownCount(), log->eventCount());
  EXPECT_EQ(eventSeverity(QStringLiteral("zoom_refused")), Severity::Warning);
  EXPECT_EQ(eventSeverity(QStringLiteral("trip")), Severity::Error);
  EXPECT_EQ(eventSeverity(QStringLiteral("task_started")), Severity::Info);
}

TEST_F(LogDeviceTest, ACameraUnpluggedAndAStageFaultShowInTheDevicePanel) {
  DevicePanel* devices = window->devicePanel();
  ASSERT_NE(devices, nullptr);
  step(40);  // over a second of the session's clock: a frame rate
  for (const char* cam : {"fine", "coarse", "side"}) {
    EXPECT_FALSE(devices->isFaulty(QString::fromLatin1(cam))) << cam;
    EXPECT_TRUE(
        devices->rowText(QString::fromLatin1(cam)).startsWith(QStringLiteral("camera active")))
        << devices->rowText(QString::fromLatin1(cam)).toStdString();
  }
  // The simulated cameras run at the tick camera's rate (the engine takes every frame).
  const double period = bridge->snapshot()->timing.nominal_period_s;
  EXPECT_NEAR(devices->frameRateHz(QStringLiteral("fine")), 1.0 / period, 0.1 / period);
  EXPECT_FALSE(devices->isFaulty(QStringLiteral("sample")));

  const Timestamp now = rig->clock->now();
  ASSERT_TRUE(rig->world->disconnectCameraAt("side", now + fromSeconds(0.1)).ok());
  ASSERT_TRUE(rig->world->failStageAt("sample", now + fromSeconds(0.1)).ok());
  step(10);
  EXPECT_TRUE(devices->isFaulty(QStringLiteral("side")));
  EXPECT_FALSE(devices->isFaulty(QStringLiteral("fine")));
  const QString side = devices->rowText(QStringLiteral("side"));
  EXPECT_FALSE(side.contains(QStringLiteral("active"))) << side.toStdString();
  EXPECT_TRUE(devices->isFaulty(QStringLiteral("sample")))
      << devices->rowText(QStringLiteral("sample")).toStdString();
  // The panel's fault text is the device's own.
  bool found = false;
  for (const DeviceHealth& d : bridge->snapshot()->devices) {
    if (d.label == "side") {
      found = true;
      ASSERT_FALSE(d.last_error.empty());
      EXPECT_TRUE(side.contains(QString::fromStdString(d.last_error))) << side.toStdString();
    }
  }
  EXPECT_TRUE(found);
  // And the log says so, as an error.
  LogPanel* log = window->logPanel();
  log->setMinimumSeverity(Severity::Error);
  EXPECT_GT(log->shownCount(), 0);
}

TEST_F(LogDeviceTest, ReconnectReopensAFaultedStageAndAReconnectedCamera) {
  DevicePanel* devices = window->devicePanel();
  ASSERT_NE(devices, nullptr);
  QPushButton* reconnect = devices->reconnectButton();
  ASSERT_NE(reconnect, nullptr);
  const Timestamp now = rig->clock->now();
  ASSERT_TRUE(rig->world->failStageAt("sample", now + fromSeconds(0.05)).ok());
  ASSERT_TRUE(rig->world->disconnectCameraAt("side", now + fromSeconds(0.05)).ok());
  step(6);
  ASSERT_TRUE(devices->isFaulty(QStringLiteral("sample")));
  ASSERT_TRUE(devices->isFaulty(QStringLiteral("side")));
  ASSERT_TRUE(bridge->snapshot()->safety.latched);

  // A healthy device cannot be reconnected: the button says so by being disabled.
  devices->select(QStringLiteral("fine"));
  EXPECT_FALSE(reconnect->isEnabled());
  devices->select(QStringLiteral("sample"));
  ASSERT_TRUE(reconnect->isEnabled());
  QSignalSpy events(bridge.get(), &EngineBridge::engineEvent);
  QTest::mouseClick(reconnect, Qt::LeftButton);
  step(2);
  EXPECT_FALSE(devices->isFaulty(QStringLiteral("sample")))
      << devices->rowText(QStringLiteral("sample")).toStdString();
  EXPECT_TRUE(
      devices->rowText(QStringLiteral("sample")).startsWith(QStringLiteral("stage active")));

  // The camera is still unplugged: its reopen is refused with the device's reason.
  devices->select(QStringLiteral("side"));
  QTest::mouseClick(reconnect, Qt::LeftButton);
  step(2);
  EXPECT_TRUE(devices->isFaulty(QStringLiteral("side")));
  bool refused = false;
  for (const auto& e : events) {
    refused = refused || (e.at(0).toString() == QStringLiteral("reopen_refused") &&
                          e.at(1).toString().contains(QStringLiteral("disconnected")));
  }
  EXPECT_TRUE(refused);
  // Plugged in again, it reconnects and streams: new frames arrive.
  ASSERT_TRUE(rig->world->reconnectCamera("side").ok());
  QTest::mouseClick(reconnect, Qt::LeftButton);
  step(2);
  const std::uint64_t frames0 = bridge->snapshot()->cameras.at("side").frames_received;
  step(10);
  EXPECT_FALSE(devices->isFaulty(QStringLiteral("side")))
      << devices->rowText(QStringLiteral("side")).toStdString();
  EXPECT_GE(bridge->snapshot()->cameras.at("side").frames_received, frames0 + 8);

  // After Reset safety the reopened stage moves again, really (the simulator's truth).
  bridge->resetSafety();
  step(2);
  ASSERT_FALSE(bridge->snapshot()->safety.latched);
  const std::vector<double> p0 = rig->world->stageTruthUm("sample");
  std::vector<double> target = bridge->snapshot()->stages.at("sample").position_um;
  target[0] += 50.0;
  bridge->moveStage(QStringLiteral("sample"), target);
  step(90);
  EXPECT_NEAR(rig->world->stageTruthUm("sample")[0] - p0[0], 50.0, 0.5);
}

}  // namespace
}  // namespace umanip
