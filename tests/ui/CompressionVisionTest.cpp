// SPDX-License-Identifier: GPL-3.0-or-later
// Deformation from vision in the compression panel (issue 13): with the selector on vision, Start
// aligns the probe with the embryo's centre from the top and side views, compresses, and the rows
// carry the vision's deformation to the panel's vision curve. The shipped embryo workstation with
// every camera at full size: ~3 min on the shared 2-core machine, hence ctest label slow.
#include <cmath>
#include <numbers>
#include <string>

#include <gtest/gtest.h>

#include <QApplication>
#include <QCheckBox>
#include <QComboBox>
#include <QDoubleSpinBox>
#include <QLabel>
#include <QPushButton>
#include <qcustomplot.h>

#include "app/experiments/SimBench.h"
#include "app/session/Config.h"
#include "devices/sim/SimWorld.h"
#include "ui/CompressionPanel.h"
#include "ui/EngineBridge.h"

namespace umanip {
namespace {

TEST(CompressionPanel, DeformationFromVisionAlignsFirstAndPlotsTheVisionSamples) {
  // The shipped embryo workstation with every camera at its size (the alignment finds the chorion
  // in the fine and the side view), the probe started 30 um sideways and 20 um below the line
  // through the centre. The tips are found before the dish goes under the probe (the rig's scene
  // takes the embryo out, the test puts it back): the searches beside the chorion are not tested.
  const std::string file = std::string(UMANIP_SOURCE_DIR) + "/resources/configs/embryo.sim.json";
  auto config = loadWorkstationConfig(file);
  ASSERT_TRUE(config) << config.error().toString();
  auto scene = sim::sceneEmbryoFromConfig((*config)["sim"]);
  ASSERT_TRUE(scene);
  const sim::EmbryoSpec spec = scene->spec;
  const double R = 0.5 * spec.diameter_um;
  SimBenchOptions o;
  o.find_probe_tip = true;
  o.config_patch = {{"sim", {{"zoom_focus", {{"focus_um", R}}}}}};
  o.scene = [&](sim::SimWorld& w) -> Status {
    w.setEmbryo(std::nullopt);
    Eigen::Vector3d tip = w.probeTipUm();
    tip.z() -= 20.0;
    const double az =
        200.0 * std::numbers::pi / 180.0;  // the shipped probe's azimuth: sideways is its normal
    tip.x() += 30.0 * -std::sin(az);
    tip.y() += 30.0 * std::cos(az);
    return w.placeProbeTipUm(tip);
  };
  auto b = openSimBench(*config, 12, o);
  ASSERT_TRUE(b) << b.status().toString();
  SimBench rig = std::move(*b);
  ASSERT_TRUE(rig.session->waitForFeature("probe_tip_side", 5.0).ok());
  // The operator calibrates the fine view before (here its bootstrap): the compression's play
  // strokes need the Jacobian its encoder fusion learns the play with.
  auto j = rig.session->ensureJacobian("fine", "probe");
  ASSERT_TRUE(j) << j.status().toString();
  rig.world->setEmbryo(spec);
  EngineBridge bridge(rig.engine(), rig.session->tasks());
  CompressionPanel panel(&bridge, QString());
  panel.show();
  ASSERT_TRUE(rig.engine().runTicks(2).ok());
  bridge.poll();

  auto* deformation = panel.findChild<QComboBox*>(QStringLiteral("compress_deformation"));
  ASSERT_TRUE(deformation);
  deformation->setCurrentIndex(deformation->findData(QStringLiteral("vision")));
  auto* align = panel.findChild<QCheckBox*>(QStringLiteral("compress_align"));
  EXPECT_TRUE(align->isChecked());  // vision needs the alignment
  EXPECT_FALSE(align->isEnabled());
  panel.findChild<QDoubleSpinBox*>(QStringLiteral("compress_speed"))->setValue(20.0);
  panel.findChild<QDoubleSpinBox*>(QStringLiteral("compress_force_limit"))->setValue(200.0);
  panel.findChild<QPushButton*>(QStringLiteral("compress_start"))->click();
  ASSERT_NE(panel.taskId(), 0u)
      << panel.findChild<QLabel*>(QStringLiteral("compress_status"))->text().toStdString();
  TaskPhase phase = TaskPhase::Running;
  for (int i = 0; i < 1200 && phase == TaskPhase::Running; ++i) {
    ASSERT_TRUE(rig.engine().runTicks(1).ok());
    bridge.poll();
    QApplication::processEvents();
    const SnapshotPtr s = bridge.snapshot();
    if (s && s->task.id == panel.taskId()) {
      phase = s->task.phase;
    }
  }
  const SnapshotPtr last = bridge.snapshot();
  ASSERT_EQ(phase, TaskPhase::Succeeded) << last->task.message << "\n" << last->task.result.dump();
  EXPECT_EQ(last->task.result.value("deformation_used", ""), "vision") << last->task.result.dump();
  EXPECT_TRUE(last->task.result.contains("alignment"));
  // The play was learnt by the task's strokes, and the encoders' deformation taken through it.
  EXPECT_TRUE(last->task.result.value("play_learnt", false)) << last->task.result.dump();
  EXPECT_EQ(last->task.result.value("play_source", ""), "probe_tip");
  // Rows with the vision's deformation reached the panel and its vision curve.
  int with_vision = 0;
  for (const auto& r : panel.rows()) {
    with_vision += std::isfinite(r.x_vision_um) ? 1 : 0;
  }
  EXPECT_GT(with_vision, 50);
  auto* vision = qobject_cast<QCPCurve*>(panel.deformationPlot()->plottable(3));
  ASSERT_TRUE(vision);
  EXPECT_EQ(vision->dataCount(), with_vision);
  // The live vision deformation follows the encoders' on a firmly held embryo (within a pixel
  // and 2 % of the indentation: the live rows are interpolated between frames as they come).
  const double um_per_px = last->task.result.value("vision_um_per_px", 2.0);
  for (const auto& r : panel.rows()) {
    if (std::isfinite(r.x_vision_um) && r.x_um > 5.0) {
      EXPECT_NEAR(r.x_vision_um, r.x_um, um_per_px + 0.02 * r.x_um) << "t " << r.t_s;
    }
  }
}

}  // namespace
}  // namespace umanip
