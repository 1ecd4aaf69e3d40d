// SPDX-License-Identifier: GPL-3.0-or-later
// The compression panel on the shipped embryo workstation (resources/configs/embryo.sim.json), the
// engine driven in lockstep by the test: Start runs a compression from the panel's settings, the
// plots receive every tick's samples (measured and the live model), the parameters appear with
// their uncertainty, the force stays below the limit (force-safe control), and Export writes the
// record and the plots into the run folder.
#include <cmath>
#include <filesystem>
#include <fstream>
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
#include "tests/sim/IdealOptics.h"
#include "ui/CompressionPanel.h"
#include "ui/EngineBridge.h"

namespace umanip {
namespace {

TEST(CompressionPanel, ACompressionFromThePanelPlotsItsSamplesAndShowsTheParameters) {
  const std::string file = std::string(UMANIP_SOURCE_DIR) + "/resources/configs/embryo.sim.json";
  auto config = loadWorkstationConfig(file);
  ASSERT_TRUE(config) << config.error().toString();
  SimBenchOptions o;
  o.only_tick_camera = true;
  o.find_probe_tip = false;  // the compression uses the force sensor and the encoders
  // The tick camera only paces the engine here: a small frame keeps the test fast.
  // The embryo is (4.40) itself and the sensor ideal here (the shipped embryo is not: issue 11
  // item 4), so the fit the panel shows has a known k1.
  o.config_patch = {
      {"sim",
       {{"cameras", {{"fine", {{"width", 160}, {"height", 120}}}}},
        {"scene",
         {{"embryo",
           {{"relax_k_uN_per_um", 0.0}, {"set_fraction", 0.0}, {"chorion_modulus_MPa", 0.0}}}}},
        {"force", {{"probe", {{"nonlinearity_fs", 0.0}, {"hysteresis_fs", 0.0}}}}}}}};
  // No probe tip is tracked in this rig, so no play model: the stages without their mechanics (the
  // window's compression through the learnt play is EmbryoSim's ...OnTheNextPlant).
  o.config_patch["sim"] = umanip::testing::withIdealMechanics(o.config_patch["sim"]);
  auto b = openSimBench(*config, 11, o);
  ASSERT_TRUE(b) << b.status().toString();
  SimBench rig = std::move(*b);
  EngineBridge bridge(rig.engine(), rig.session->tasks());
  const auto dir = std::filesystem::temp_directory_path() / "umanip-compression-panel-test";
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  CompressionPanel panel(&bridge, QString::fromStdString(dir.string()));
  panel.show();
  ASSERT_TRUE(rig.engine().runTicks(2).ok());
  bridge.poll();

  const double limit_uN = 300.0;
  // The probe starts aligned in this config, and this rig renders no side view: no alignment.
  panel.findChild<QCheckBox*>(QStringLiteral("compress_align"))->setChecked(false);
  panel.findChild<QDoubleSpinBox*>(QStringLiteral("compress_speed"))->setValue(20.0);
  panel.findChild<QDoubleSpinBox*>(QStringLiteral("compress_force_limit"))->setValue(limit_uN);
  panel.findChild<QPushButton*>(QStringLiteral("compress_start"))->click();
  ASSERT_NE(panel.taskId(), 0u)
      << panel.findChild<QLabel*>(QStringLiteral("compress_status"))->text().toStdString();
  TaskPhase phase = TaskPhase::Running;
  for (int i = 0; i < 900 && phase == TaskPhase::Running; ++i) {
    ASSERT_TRUE(rig.engine().runTicks(1).ok());
    bridge.poll();
    QApplication::processEvents();
    const SnapshotPtr s = bridge.snapshot();
    if (s && s->task.id == panel.taskId()) {
      phase = s->task.phase;
    }
  }
  ASSERT_EQ(phase, TaskPhase::Succeeded) << bridge.snapshot()->task.message;

  // Every recorded tick reached both plots: measured and the live model.
  const int n = static_cast<int>(panel.rows().size());
  EXPECT_GT(n, 100);
  EXPECT_EQ(panel.timePlot()->graph(0)->dataCount(), n);
  EXPECT_EQ(panel.timePlot()->graph(1)->dataCount(), n);
  auto* curve = qobject_cast<QCPCurve*>(panel.deformationPlot()->plottable(0));
  auto* model = qobject_cast<QCPCurve*>(panel.deformationPlot()->plottable(1));
  ASSERT_TRUE(curve && model);
  EXPECT_EQ(curve->dataCount(), n);
  EXPECT_EQ(model->dataCount(), n);
  // The live model follows the measured force (within 5 % of the peak once loaded).
  double peak = 0.0, worst = 0.0;
  for (const auto& r : panel.rows()) {
    peak = std::max(peak, r.force_uN);
  }
  for (const auto& r : panel.rows()) {
    if (r.force_uN > 0.3 * peak) {
      worst = std::max(worst, std::abs(r.force_uN - r.model_uN));
    }
  }
  EXPECT_LT(worst, 0.05 * peak);
  // Force-safe control: the tick means stay under the limit.
  EXPECT_LE(peak, limit_uN);
  EXPECT_GT(peak, 0.95 * limit_uN);

  // The final fit's parameters appear with their uncertainty; k1 near the config's truth (5.9).
  const std::string text =
      panel.findChild<QLabel*>(QStringLiteral("compress_params"))->text().toStdString();
  EXPECT_NE(text.find("fit error"), std::string::npos) << text;
  const auto k1_at = text.find("k1 = ");
  ASSERT_NE(k1_at, std::string::npos) << text;
  const double k1 = std::stod(text.substr(k1_at + 5));
  EXPECT_NEAR(k1, 5.9, 0.02 * 5.9) << text;
  EXPECT_NE(text.find("±"), std::string::npos) << text;

  // Export: the record (one line per row) and both plots, into the run folder.
  const QString csv = panel.exportRecord();
  ASSERT_FALSE(csv.isEmpty());
  std::ifstream in(csv.toStdString());
  int lines = 0;
  for (std::string line; std::getline(in, line);) {
    ++lines;
  }
  EXPECT_EQ(lines, n + 1);
  const std::string base = "compression-" + std::to_string(panel.taskId());
  EXPECT_GT(std::filesystem::file_size(dir / (base + "-time.png")), 1000u);
  EXPECT_GT(std::filesystem::file_size(dir / (base + "-deformation.png")), 1000u);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace umanip
