// SPDX-License-Identifier: GPL-3.0-or-later
// The operator window against the simulated workstation, the engine driven in lockstep by the
// test (so the test is deterministic): a click on the fine view servoes the probe tip there; a
// jog moves the stage; the emergency stop halts a move and latches until reset. Truth is the
// simulator's, not the tracker's.
#include <algorithm>
#include <cmath>
#include <optional>

#include <Eigen/SVD>
#include <gtest/gtest.h>

#include <QAction>
#include <QApplication>
#include <QDoubleSpinBox>
#include <QLabel>
#include <QProgressBar>
#include <QPushButton>
#include <QSignalSpy>
#include <QTest>
#include <QWizard>
#include <qcustomplot.h>

#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"
#include "app/session/Config.h"
#include "ui/CameraWidget.h"
#include "ui/EngineBridge.h"
#include "ui/MainWindow.h"
#include "ui/PlotPanel.h"

namespace umanip {
namespace {

class MainWindowTest : public ::testing::Test {
 protected:
  void SetUp() override { open(true); }
  /// The bench (zoom 1, the tip at the view's centre clear of spheres), its session's Jacobian
  /// measured first unless measure_jacobian is false, and the window on its session.
  /// patch: merged over the default workstation config.
  void open(bool measure_jacobian, const nlohmann::json& patch = nlohmann::json::object()) {
    window.reset();
    bridge.reset();
    rig.reset();
    SimBenchOptions o;
    o.zoom = 1.0;
    o.scene = probeAtViewCentre(1.0, 30.0, false);
    nlohmann::json config = defaultWorkstationConfig();
    config.merge_patch(patch);
    auto b = openSimBench(config, 7, o);
    ASSERT_TRUE(b) << b.status().toString();
    rig = std::make_unique<SimBench>(std::move(*b));
    if (measure_jacobian) {
      auto j = rig->session->ensureJacobian("fine", "probe");
      ASSERT_TRUE(j) << j.status().toString();
    }
    bridge = std::make_unique<EngineBridge>(rig->engine(), rig->session->tasks());
    bridge->setFindProbeTip([this] { rig->session->findProbeTip(); });
    window = std::make_unique<MainWindow>(
        MainWindow::SessionInfo{QStringLiteral("test"), true, QString()}, bridge.get());
    window->resize(1400, 820);
    window->show();
    ASSERT_TRUE(QTest::qWaitForWindowExposed(window.get()));
    step(2);
  }
  void TearDown() override {
    window.reset();
    bridge.reset();
    rig.reset();
  }
  /// n engine ticks, then one bridge poll and the resulting repaint.
  void step(int n) {
    ASSERT_TRUE(rig->engine().runTicks(static_cast<std::size_t>(n)).ok());
    bridge->poll();
    QApplication::processEvents();
  }
  /// Candidate target offsets from the tip on rings of 70 to 180 px.
  static std::vector<QPointF> ringOffsets() {
    std::vector<QPointF> offsets;
    for (double r : {70.0, 100.0, 140.0, 180.0}) {
      for (int k = 0; k < 12; ++k) {
        offsets.push_back({r * std::cos(k * M_PI / 6), r * std::sin(k * M_PI / 6)});
      }
    }
    return offsets;
  }
  /// The first of the candidate offsets from the tip whose target is clear of every sphere (the
  /// probe tip is not pushed into spheres here: pushing is its own task).
  std::optional<QPointF> clearTarget(const std::vector<QPointF>& offsets) const {
    auto tip = rig->truthTipPx();
    for (const QPointF& d : offsets) {
      QPointF t(tip->u_px + d.x(), tip->v_px + d.y());
      bool clear = true;
      for (const auto& sp : rig->world->spheres()) {
        auto c = rig->world->projectUnbounded("fine", {sp.x_um, sp.y_um, sp.z_um});
        const double r_px = 0.5 * sp.diameter_um / rig->world->cameraTruth("fine").um_per_px;
        clear = clear && c && std::hypot(c->u_px - t.x(), c->v_px - t.y()) > r_px + 40.0;
      }
      if (clear) {
        return t;
      }
    }
    return std::nullopt;
  }
  /// Steps until a task newer than `after` ended (or max_ticks); its state.
  TaskState runNewTaskToEnd(TaskId after, int max_ticks) {
    for (int i = 0; i < max_ticks; ++i) {
      step(1);
      const TaskState& t = bridge->snapshot()->task;
      if (t.id > after && t.phase != TaskPhase::Running) {
        return t;
      }
    }
    return bridge->snapshot()->task;
  }
  TaskId lastTaskId() const { return bridge->snapshot()->task.id; }
  /// The autofocus button on the bench as opened (its test body, on either plant).
  void autofocusRefocusesOnTheProbeTip();
  double truthErrorPx(double u, double v) const {
    auto tip = rig->truthTipPx();
    return tip ? std::hypot(tip->u_px - u, tip->v_px - v) : 1e9;
  }
  void clickFine(double u, double v) {
    CameraWidget* fine = window->view(QStringLiteral("fine"));
    ASSERT_TRUE(fine->hasImage());
    QPointF w = fine->widgetFromImage(QPointF(u, v));
    QTest::mouseClick(fine, Qt::LeftButton, Qt::NoModifier, w.toPoint());
  }

  std::unique_ptr<SimBench> rig;
  std::unique_ptr<EngineBridge> bridge;
  std::unique_ptr<MainWindow> window;
};

TEST_F(MainWindowTest, ShowsAllThreeCameras) {
  for (const char* cam : {"fine", "coarse", "side"}) {
    EXPECT_TRUE(window->view(QString::fromLatin1(cam))->hasImage()) << cam;
  }
}

TEST_F(MainWindowTest, StatusShowsTheZoomAndFocusDrives) {
  auto* numbers = window->findChild<QLabel*>(QStringLiteral("status_numbers"));
  ASSERT_NE(numbers, nullptr);
  const QString want = QStringLiteral("zoom %1x  focus %2 um")
                           .arg(rig->world->zoomNow(), 0, 'f', 2)
                           .arg(rig->world->focusNowUm(), 0, 'f', 1);
  EXPECT_TRUE(numbers->text().contains(want)) << numbers->text().toStdString();
}

TEST_F(MainWindowTest, AutofocusButtonRefocusesOnTheProbeTip) {
  autofocusRefocusesOnTheProbeTip();
}

void MainWindowTest::autofocusRefocusesOnTheProbeTip() {
  const double start = rig->world->focusNowUm();
  ASSERT_TRUE(rig->session->devices().zoomFocus->setFocusUm(start + 250.0));
  for (int i = 0; i < 40 && rig->world->focusNowUm() != start + 250.0; ++i) {
    step(1);
  }
  auto* action = window->findChild<QAction*>(QStringLiteral("autofocus"));
  ASSERT_NE(action, nullptr);
  action->trigger();
  for (int i = 0; i < 60; ++i) {
    step(10);
    if (bridge->snapshot()->task.name == "autofocus" &&
        bridge->snapshot()->task.phase != TaskPhase::Running) {
      break;
    }
  }
  auto s = bridge->snapshot();
  ASSERT_EQ(s->task.name, "autofocus");
  ASSERT_EQ(s->task.phase, TaskPhase::Succeeded) << s->task.message;
  // The tip (its lower edge) is in focus when the focal plane is at its height, give or take the
  // camera's small tilt; the window also holds the probe rising behind the tip at 20 degrees.
  const sim::CameraTruth ct = rig->world->cameraTruth("fine");
  EXPECT_NEAR(rig->world->focusNowUm(), rig->world->probeTipUm().z(), 0.25 * ct.dof_um);
  // Found inside the button's search range (300 um either side of where the drive stood): the
  // tip's focus, near `start`, lies 250 um below that, so a bound of 250 failed on a search that
  // lands a few um below `start`.
  EXPECT_LE(std::abs(rig->world->focusNowUm() - (start + 250.0)), 300.0);
  // The focus plot draws the task's curve: every (focus, measure) it evaluated, by focus.
  bridge->poll();
  QApplication::processEvents();
  const PlotPanel* plots = window->plotPanel();
  ASSERT_NE(plots, nullptr);
  const auto& curve = plots->focusCurve();
  const nlohmann::json& history = s->task.result.at("history");
  ASSERT_EQ(curve.size(), history.size());
  ASSERT_GE(curve.size(), 5u);
  EXPECT_TRUE(plots->focusPlot()->isVisible());
  EXPECT_EQ(plots->focusPlot()->graph(0)->dataCount(), static_cast<int>(curve.size()));
  for (const auto& h : history) {
    const std::pair<double, double> p{h[0].get<double>(), h[1].get<double>()};
    EXPECT_TRUE(std::binary_search(curve.begin(), curve.end(), p)) << p.first;
  }
  // The best focus marked lies among the points drawn: the sweep's centre falls between frames
  // (the Fibonacci search's would be one of its probes).
  const double best = s->task.result.at("best_focus_um").get<double>();
  EXPECT_GE(best, curve.front().first);
  EXPECT_LE(best, curve.back().first);
}

TEST_F(MainWindowTest, CalibrateButtonCalibratesAndInstallsTheJacobian) {
  QSignalSpy events(bridge.get(), &EngineBridge::engineEvent);
  auto* action = window->findChild<QAction*>(QStringLiteral("calibrate"));
  ASSERT_NE(action, nullptr);
  // The button opens the calibration wizard (tests/ui/CalibrationWizardTest.cpp runs it through);
  // the quick calibration (the probe's 5 x 5 grid, saved at once) is the bridge's calibrate().
  action->trigger();
  auto* wizard = window->findChild<QWizard*>(QStringLiteral("calibration_wizard"));
  ASSERT_NE(wizard, nullptr);
  EXPECT_TRUE(wizard->isVisible());
  wizard->reject();
  bridge->calibrate();
  for (int i = 0; i < 240; ++i) {
    step(10);
    if (bridge->snapshot()->task.name == "virtual-pattern" &&
        bridge->snapshot()->task.phase != TaskPhase::Running) {
      break;
    }
  }
  auto s = bridge->snapshot();
  ASSERT_EQ(s->task.name, "virtual-pattern");
  ASSERT_EQ(s->task.phase, TaskPhase::Succeeded) << s->task.message;
  bool installed = false;
  for (const auto& args : events) {
    installed = installed || (args.at(0).toString() == QStringLiteral("jacobian_set"));
  }
  EXPECT_TRUE(installed);
  // The panel shows the calibrated magnification, which is the simulator's to 0.1 % (the tip
  // detector's 0.05 px over a 600 px grid).
  const double m_true = rig->world->cameraTruth("fine").M;
  const double m_cal = s->task.result["calibration"]["model"]["M"].get<double>();
  EXPECT_NEAR(m_cal, m_true, 1e-3 * m_true);
  auto* numbers = window->findChild<QLabel*>(QStringLiteral("status_numbers"));
  ASSERT_NE(numbers, nullptr);
  EXPECT_TRUE(numbers->text().contains(QStringLiteral("calibrated: M %1").arg(m_cal, 0, 'f', 4)))
      << numbers->text().toStdString();
}

TEST_F(MainWindowTest, ZoomBoxDrivesTheZoomAndABadZoomIsRefused) {
  auto* zoom = window->findChild<QDoubleSpinBox*>(QStringLiteral("zoom"));
  ASSERT_NE(zoom, nullptr);
  EXPECT_DOUBLE_EQ(zoom->value(), 1.0);
  zoom->setValue(2.0);
  // The simulated drive turns at 1.5 zoom per second: 1 -> 2 takes about 20 ticks at 30 Hz.
  for (int i = 0; i < 10 && std::abs(rig->world->zoomNow() - 2.0) > 1e-9; ++i) {
    step(5);
  }
  EXPECT_NEAR(rig->world->zoomNow(), 2.0, 1e-9);
  QSignalSpy events(bridge.get(), &EngineBridge::engineEvent);
  bridge->setZoom(20.0);  // outside the drive's 0.75-11.25
  step(2);
  bool refused = false;
  for (const auto& args : events) {
    refused = refused || args.at(0).toString() == QStringLiteral("zoom_refused");
  }
  EXPECT_TRUE(refused);
  EXPECT_NEAR(rig->world->zoomNow(), 2.0, 1e-9);
  EXPECT_DOUBLE_EQ(zoom->value(), 2.0);
}

// The status panel shows the engine's online estimate of M (app/session/OnlineRecalibration.h)
// and its state through a zoom change: converging while the zoom turns, converged (its Jacobian
// installed) a few frames after it stopped, with no recalibration. The estimate is the ratio of the
// magnifications times the bootstrap's M: the ratio is checked against the simulator's within
// three of the standard deviations the panel shows.
TEST_F(MainWindowTest, StatusShowsTheOnlineMagnificationThroughAZoomChange) {
  auto* numbers = window->findChild<QLabel*>(QStringLiteral("status_numbers"));
  ASSERT_NE(numbers, nullptr);
  // The tip 300 um (77 px) right of the image centre: the zoom moves its image by (k - 1) times
  // that lever, which is what tells k while nothing moves.
  std::vector<double> target = rig->world->stageTruthUm("probe");
  target[0] += 300.0;
  bridge->moveStage(QStringLiteral("probe"), target);
  for (int i = 0; i < 60 && std::abs(rig->world->stageTruthUm("probe")[0] - target[0]) > 0.2; ++i) {
    step(2);
  }
  step(15);
  auto online = [this](const char* k) {
    auto it = bridge->snapshot()->estimators.find(std::string("online.") + k);
    return it == bridge->snapshot()->estimators.end() ? std::nan("") : it->second;
  };
  EXPECT_EQ(online("state"), 2.0);
  EXPECT_TRUE(numbers->text().contains(QStringLiteral("(online: converged)")))
      << numbers->text().toStdString();
  const double m0 = online("M");
  const double m0_true = rig->world->cameraTruth("fine").M;
  bridge->setZoom(1.5);
  step(3);
  EXPECT_EQ(online("state"), 1.0);
  EXPECT_TRUE(numbers->text().contains(QStringLiteral("(online: converging)")))
      << numbers->text().toStdString();
  for (int i = 0; i < 90 && online("state") != 2.0; ++i) {
    step(1);
  }
  ASSERT_EQ(online("state"), 2.0) << numbers->text().toStdString();
  ASSERT_TRUE(bridge->snapshot()->optics);
  EXPECT_FALSE(bridge->snapshot()->optics->zoom_moving);
  const double m = online("M");
  const double sd = online("M_sd");
  const double m_true = rig->world->cameraTruth("fine").M;
  EXPECT_NEAR(m_true, 1.8, 1e-9);
  EXPECT_NEAR(m / m0, m_true / m0_true, 3.0 * sd / m + 1e-4);
  EXPECT_TRUE(numbers->text().contains(
      QStringLiteral("M %1 +- %2 (online: converged)").arg(m, 0, 'f', 4).arg(sd, 0, 'f', 4)))
      << numbers->text().toStdString();
  // Installed: the engine's Jacobian is the online estimate's.
  auto j = bridge->snapshot()->jacobians.find({"fine", "probe"});
  ASSERT_NE(j, bridge->snapshot()->jacobians.end());
  const double m_j = Eigen::JacobiSVD<Eigen::Matrix2d>(Eigen::Matrix2d(j->second.leftCols<2>()))
                         .singularValues()(0) *
                     rig->world->cameraTruth("fine").pixel_um;
  EXPECT_NEAR(m_j, m, 1e-9 * m);
}

TEST_F(MainWindowTest, PushModeTakesASphereThenItsTargetAndStartsThePush) {
  // The sphere nearest the tip, and a target 80 px beyond it (the push itself is test_push_sim's).
  auto tip = rig->truthTipPx();
  std::optional<QPointF> sphere;
  double best = 1e300;
  for (const auto& sp : rig->world->spheres()) {
    auto c = rig->world->projectUnbounded("fine", {sp.x_um, sp.y_um, sp.z_um});
    const double d = c ? std::hypot(c->u_px - tip->u_px, c->v_px - tip->v_px) : 1e300;
    if (d < best && c->u_px > 100 && c->u_px < 900 && c->v_px > 100 && c->v_px < 660) {
      best = d;
      sphere = QPointF(c->u_px, c->v_px);
    }
  }
  ASSERT_TRUE(sphere);
  auto* push = window->findChild<QAction*>(QStringLiteral("push_click"));
  ASSERT_NE(push, nullptr);
  window->servoClickAction()->setChecked(true);
  push->setChecked(true);
  EXPECT_FALSE(window->servoClickAction()->isChecked());  // one picking mode at a time
  clickFine(sphere->x(), sphere->y());
  step(2);
  EXPECT_NE(bridge->snapshot()->task.name, "push");  // one click picks the sphere only
  clickFine(sphere->x() + 80.0, sphere->y());
  step(3);
  auto s = bridge->snapshot();
  ASSERT_EQ(s->task.name, "push");
  EXPECT_EQ(s->task.phase, TaskPhase::Running) << s->task.message;
  bridge->cancelTask();
  step(2);
  EXPECT_EQ(bridge->snapshot()->task.phase, TaskPhase::Cancelled);
}

TEST_F(MainWindowTest, AnUnknownTaskOrABadParameterIsRefusedNamingIt) {
  QSignalSpy refused(bridge.get(), &EngineBridge::commandRefused);
  EXPECT_EQ(bridge->startTask("no-such-task", nlohmann::json::object()), 0u);
  ASSERT_EQ(refused.size(), 1);
  EXPECT_TRUE(
      refused.at(0).at(0).toString().contains(QStringLiteral("unknown task 'no-such-task'")));
  EXPECT_EQ(bridge->startTask("servo", {{"u_px", 10}, {"v_px", 10}, {"tolerance", 1}}), 0u);
  ASSERT_EQ(refused.size(), 2);
  EXPECT_TRUE(refused.at(1).at(0).toString().contains(QStringLiteral("'tolerance'")))
      << refused.at(1).at(0).toString().toStdString();
  const TaskId before = lastTaskId();
  step(2);
  EXPECT_EQ(lastTaskId(), before);  // nothing started
}

TEST_F(MainWindowTest, TheWindowSaysSimulated) {
  EXPECT_TRUE(window->windowTitle().contains(QStringLiteral("SIMULATED")));
  auto* label = window->findChild<QLabel*>(QStringLiteral("simulated_label"));
  ASSERT_NE(label, nullptr);
  EXPECT_EQ(label->text(), QStringLiteral("SIMULATED"));
}

TEST_F(MainWindowTest, AFirstClickWithoutAJacobianMeasuresOneThenServoes) {
  open(false);
  ASSERT_TRUE(bridge->snapshot()->jacobians.empty());
  auto target = clearTarget(ringOffsets());
  ASSERT_TRUE(target);
  window->servoClickAction()->setChecked(true);
  QSignalSpy events(bridge.get(), &EngineBridge::engineEvent);
  clickFine(target->x(), target->y());
  const TaskState t = runNewTaskToEnd(0, 400);
  ASSERT_EQ(t.phase, TaskPhase::Succeeded) << t.message;
  bool bootstrapped = false;
  for (const auto& args : events) {
    bootstrapped = bootstrapped || args.at(0).toString() == QStringLiteral("jacobian_bootstrapped");
  }
  EXPECT_TRUE(bootstrapped);
  EXPECT_EQ(bridge->snapshot()->jacobians.count({"fine", "probe"}), 1u);
  EXPECT_LT(truthErrorPx(target->x(), target->y()), 2.0);
}

TEST_F(MainWindowTest, ClickOnFineViewServoesTheTipThere) {
  auto tip0 = rig->truthTipPx();
  ASSERT_TRUE(tip0);
  // The click lands on a widget pixel: the target is where that pixel maps back to.
  auto target = clearTarget(ringOffsets());
  ASSERT_TRUE(target) << "no target clear of spheres near the tip";
  const double want_u = target->x(), want_v = target->y();
  window->servoClickAction()->setChecked(true);
  CameraWidget* fine = window->view(QStringLiteral("fine"));
  QSignalSpy spy(fine, &CameraWidget::clicked);
  const TaskId before = lastTaskId();
  clickFine(want_u, want_v);
  ASSERT_EQ(spy.count(), 1);
  const double u = spy.at(0).at(0).toDouble(), v = spy.at(0).at(1).toDouble();
  // Widget pixels are coarser than image pixels (the view is scaled down).
  EXPECT_LT(std::hypot(u - want_u, v - want_v), 2.0);
  const TaskState t = runNewTaskToEnd(before, 150);
  ASSERT_EQ(t.phase, TaskPhase::Succeeded) << t.message;
  // Settled within 1 px by the tracker's measure; by truth within 1 px plus the tracker's error.
  EXPECT_LT(truthErrorPx(u, v), 1.5);
  EXPECT_EQ(window->progressBar()->value(), 1000);
}

TEST_F(MainWindowTest, ClicksAreIgnoredUnlessPickingIsOn) {
  CameraWidget* fine = window->view(QStringLiteral("fine"));
  QSignalSpy spy(fine, &CameraWidget::clicked);
  const TaskId before = lastTaskId();
  clickFine(100, 100);
  EXPECT_EQ(spy.count(), 0);
  step(5);
  EXPECT_EQ(lastTaskId(), before);
}

TEST_F(MainWindowTest, EmergencyStopHaltsAMoveAndLatchesUntilReset) {
  auto tip0 = rig->truthTipPx();
  ASSERT_TRUE(tip0);
  window->servoClickAction()->setChecked(true);
  clickFine(tip0->u_px + 200.0, tip0->v_px);
  step(4);  // moving now
  ASSERT_EQ(bridge->snapshot()->task.phase, TaskPhase::Running);
  QTest::mouseClick(window->emergencyButton(), Qt::LeftButton);
  step(1);
  auto s = bridge->snapshot();
  EXPECT_TRUE(s->safety.emergency_stop);
  EXPECT_NE(s->task.phase, TaskPhase::Running);
  EXPECT_EQ(window->emergencyButton()->text(), QStringLiteral("RESET EMERGENCY STOP"));
  // The stage stops: after it has decelerated the tip no longer moves, and clicks move nothing.
  step(10);
  auto stopped = rig->truthTipPx();
  clickFine(tip0->u_px, tip0->v_px + 100.0);
  step(20);
  auto later = rig->truthTipPx();
  ASSERT_TRUE(stopped && later);
  EXPECT_LT(std::hypot(later->u_px - stopped->u_px, later->v_px - stopped->v_px), 0.2);
  EXPECT_TRUE(bridge->snapshot()->safety.emergency_stop);
  // Reset: the button clears the latch and motion is possible again.
  QTest::mouseClick(window->emergencyButton(), Qt::LeftButton);
  step(2);
  EXPECT_FALSE(bridge->snapshot()->safety.emergency_stop);
  EXPECT_EQ(window->emergencyButton()->text(), QStringLiteral("EMERGENCY STOP (Esc)"));
  auto again = clearTarget(ringOffsets());
  ASSERT_TRUE(again);
  const TaskId before = lastTaskId();
  clickFine(again->x(), again->y());
  step(2);  // the command starts a new task at the next tick
  ASSERT_EQ(bridge->snapshot()->task.phase, TaskPhase::Running) << bridge->snapshot()->task.message;
  EXPECT_EQ(runNewTaskToEnd(before, 150).phase, TaskPhase::Succeeded)
      << bridge->snapshot()->task.message;
}

TEST_F(MainWindowTest, MoveStageMovesTheStageAndABadTargetIsRefused) {
  // The operator's jog: an absolute target for the probe stage, reached by truth.
  std::vector<double> target = rig->world->stageTruthUm("probe");
  target[0] += 40.0;
  target[1] -= 25.0;
  bridge->moveStage(QStringLiteral("probe"), target);
  for (int i = 0; i < 60 && std::abs(rig->world->stageTruthUm("probe")[0] - target[0]) > 0.2; ++i) {
    step(2);
  }
  step(10);
  const std::vector<double> at = rig->world->stageTruthUm("probe");
  EXPECT_NEAR(at[0], target[0], 0.2);
  EXPECT_NEAR(at[1], target[1], 0.2);
  // No stage or no target: refused before it reaches the engine.
  QSignalSpy refused(bridge.get(), &EngineBridge::commandRefused);
  bridge->moveStage(QStringLiteral("probe"), {});
  bridge->moveStage(QString(), target);
  EXPECT_EQ(refused.size(), 2);
}

TEST_F(MainWindowTest, EscapeKeyIsTheEmergencyStop) {
  QTest::keyClick(window.get(), Qt::Key_Escape);
  step(1);
  EXPECT_TRUE(bridge->snapshot()->safety.emergency_stop);
}

TEST_F(MainWindowTest, TareGoesThroughTheEngineAndSaysWhatHappened) {
  QAction* tare = window->findChild<QAction*>(QStringLiteral("tare_probe_force"));
  ASSERT_NE(tare, nullptr);
  auto hasEvent = [this](const std::string& type, const std::string& says) {
    for (const auto& e : bridge->snapshot()->recent_events) {
      if (e.type == type && e.message.find(says) != std::string::npos) {
        return true;
      }
    }
    return false;
  };
  tare->trigger();
  step(2);
  EXPECT_TRUE(hasEvent("force_tared", "probe"));
  // A sensor the workstation does not have is refused by the engine, with the reason.
  bridge->tare(QStringLiteral("nope"));
  step(2);
  EXPECT_TRUE(hasEvent("tare_refused", "no force sensor 'nope'"));
}

}  // namespace
}  // namespace umanip
