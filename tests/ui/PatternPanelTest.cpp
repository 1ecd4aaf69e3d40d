// SPDX-License-Identifier: GPL-3.0-or-later
// The Pattern dock on the simulated workstation, the engine in lockstep: the operator clicks three
// targets on the fine view, presses Start, and the spheres end at the targets (the simulator's
// truth); a right-click removes a target; clicks in pattern mode start no servo.
#include <cmath>

#include <gtest/gtest.h>

#include <QApplication>
#include <QContextMenuEvent>
#include <QPushButton>
#include <QTest>

#include "app/experiments/PatternExperiment.h"
#include "app/experiments/SimBench.h"
#include "app/session/Config.h"
#include "ui/CameraWidget.h"
#include "ui/EngineBridge.h"
#include "ui/MainWindow.h"
#include "ui/PatternPanel.h"

namespace umanip {
namespace {

class PatternPanelTest : public ::testing::Test {
 protected:
  void SetUp() override {
    PatternSceneOptions so;
    so.pattern = "line3";
    so.spares = 0;
    so.zoom = 2.0;
    so.seed = 5;
    so.start_lift_um = 60.0;  // where an operator leaves it: the z movement brings it down
    SimBenchOptions o;
    o.zoom = so.zoom;
    // The fine view is the one clicked, the side view brings the tip to the spheres' height; the
    // coarse one only costs time.
    o.only_tick_camera = true;
    o.also_streaming = {"side"};
    o.scene = [this, so](sim::SimWorld& w) { return setUpPatternScene(w, so, scene); };
    auto b = openSimBench(defaultWorkstationConfig(), 5, o);
    ASSERT_TRUE(b) << b.status().toString();
    rig = std::make_unique<SimBench>(std::move(*b));
    auto j = rig->session->ensureJacobian("fine", "probe");
    ASSERT_TRUE(j) << j.status().toString();
    bridge = std::make_unique<EngineBridge>(rig->engine(), rig->session->tasks());
    window = std::make_unique<MainWindow>(
        MainWindow::SessionInfo{QStringLiteral("test"), true, QString()}, bridge.get());
    window->resize(1400, 820);
    window->show();
    ASSERT_TRUE(QTest::qWaitForWindowExposed(window.get()));
    step(2);
    panel = window->findChild<PatternPanel*>();
    ASSERT_NE(panel, nullptr);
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
  QPoint widgetAt(const PointPx& p) const {
    return window->view(QStringLiteral("fine"))->widgetFromImage(QPointF(p.u_px, p.v_px)).toPoint();
  }

  PatternScene scene;
  std::unique_ptr<SimBench> rig;
  std::unique_ptr<EngineBridge> bridge;
  std::unique_ptr<MainWindow> window;
  PatternPanel* panel = nullptr;
};

TEST_F(PatternPanelTest, ClickedTargetsAreFilledWithSpheres) {
  CameraWidget* fine = window->view(QStringLiteral("fine"));
  ASSERT_TRUE(fine->hasImage());
  panel->setPicking(true);
  for (const PointPx& t : scene.targets_px) {
    QTest::mouseClick(fine, Qt::LeftButton, Qt::NoModifier, widgetAt(t));
  }
  ASSERT_EQ(panel->targets().size(), 3);
  // The click lands on a whole widget pixel: the target is where the click maps back.
  QTest::mouseClick(panel->startButton(), Qt::LeftButton);
  ASSERT_NE(panel->taskId(), 0u);
  TaskState end;
  for (int i = 0; i < 1500; ++i) {  // 3000 ticks: 100 s of simulated time
    step(2);
    const TaskState& t = bridge->snapshot()->task;
    if (t.id == panel->taskId() && t.phase != TaskPhase::Running) {
      end = t;
      break;
    }
  }
  ASSERT_EQ(end.phase, TaskPhase::Succeeded) << end.message;
  // Truth: a sphere at every clicked target. The target is the clicked widget pixel mapped back
  // to the image (the view's scale: at most half a widget pixel off the scene's point), and the
  // push stops within its 1 um tolerance as measured; the hold tolerance (2 um) covers the
  // measurement against the truth (PatternExperiment's test).
  for (const QPointF& t : panel->targets()) {
    auto w = rig->world->worldAtPixel("fine", t.x(), t.y(), scene.z_c_um);
    ASSERT_TRUE(w);
    double best = 1e9;
    for (const auto& s : rig->world->spheres()) {
      best = std::min(best, std::hypot(s.x_um - w->x(), s.y_um - w->y()));
    }
    EXPECT_LE(best, 2.0) << "target (" << t.x() << ", " << t.y() << ")";
  }
}

TEST_F(PatternPanelTest, RightClickRemovesATargetAndPickingStartsNoServo) {
  CameraWidget* fine = window->view(QStringLiteral("fine"));
  panel->setPicking(true);
  const TaskId before = bridge->snapshot()->task.id;
  QTest::mouseClick(fine, Qt::LeftButton, Qt::NoModifier, widgetAt(scene.targets_px[0]));
  QTest::mouseClick(fine, Qt::LeftButton, Qt::NoModifier, widgetAt(scene.targets_px[1]));
  ASSERT_EQ(panel->targets().size(), 2);
  step(2);
  EXPECT_EQ(bridge->snapshot()->task.id, before);  // no servo was started by the clicks
  const QPoint at = widgetAt(scene.targets_px[0]);
  QContextMenuEvent e(QContextMenuEvent::Mouse, at, fine->mapToGlobal(at), Qt::NoModifier);
  QApplication::sendEvent(fine, &e);
  ASSERT_EQ(panel->targets().size(), 1);
  // The one left is the second click's point (where that widget pixel maps in the image: the
  // click lands on a whole widget pixel, one of which spans more than an image pixel).
  const QPointF second = fine->imageFromWidget(QPointF(widgetAt(scene.targets_px[1])));
  EXPECT_NEAR(panel->targets()[0].x(), second.x(), 0.01);
  EXPECT_NEAR(panel->targets()[0].y(), second.y(), 0.01);
}

}  // namespace
}  // namespace umanip
