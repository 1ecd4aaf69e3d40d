// SPDX-License-Identifier: GPL-3.0-or-later
// The stage dock on the simulated workstation: a jog button and the arrow keys move the selected
// stage by the selected step (the snapshot's encoders and the simulator's true position agree to
// the encoder noise), go-to reaches a saved position, the saved positions are written to the run
// folder and read back by a new window.
#include <cmath>

#include <QCheckBox>
#include <QComboBox>
#include <QDoubleSpinBox>
#include <QFile>
#include <QLabel>
#include <QLineEdit>
#include <QListWidget>
#include <QPushButton>
#include <QSignalSpy>

#include "tests/ui/WindowBench.h"

namespace umanip {
namespace {

using StageDockTest = WindowBench;

// Where a simulated move lands, by the stage config's figures (workstation.sim.json): the target
// rounded to the 0.05 um minimum increment (0.025), the 0.1 um repeatability (3 sigma of its 0.025
// um error: 0.075), and the encoder's 0.005 um noise (3 sigma) and 0.0069 um resolution (half).
constexpr double kLandUm = 0.025 + 0.075 + 0.015 + 0.0035;
// A jog is measured between two landed positions.
constexpr double kTolUm = 2.0 * kLandUm;

TEST_F(StageDockTest, ShowsEveryAxisOfEveryStage) {
  ASSERT_NE(window->stagePanel(), nullptr);
  const QVector<StageInfo> stages = describeStages(rig->session->devices());
  ASSERT_EQ(stages.size(), 3);  // probe, gripper, sample
  for (const StageInfo& s : stages) {
    ASSERT_FALSE(s.axes.isEmpty()) << s.name.toStdString();
    const auto pos = encoders(s.name.toStdString());
    for (int k = 0; k < s.axes.size(); ++k) {
      auto* l = window->findChild<QLabel*>(QStringLiteral("pos_%1_%2").arg(s.name, s.axes[k].name));
      ASSERT_NE(l, nullptr) << s.name.toStdString() << " " << s.axes[k].name.toStdString();
      EXPECT_TRUE(l->text().contains(
          QString::number(pos[static_cast<std::size_t>(k)], 'f', s.axes[k].rotary ? 4 : 3)))
          << l->text().toStdString();
    }
  }
}

TEST_F(StageDockTest, JogButtonMovesTheStageByTheStep) {
  StagePanel* panel = window->stagePanel();
  ASSERT_NE(panel, nullptr);
  panel->setCurrentStage(QStringLiteral("probe"));
  auto* stepBox = window->findChild<QComboBox*>(QStringLiteral("jog_step"));
  ASSERT_NE(stepBox, nullptr);
  stepBox->setCurrentIndex(stepBox->findData(10.0));
  ASSERT_DOUBLE_EQ(panel->stepUm(), 10.0);
  const std::vector<double> before = encoders("probe");
  const std::vector<double> truth0 = rig->world->stageTruthUm("probe");
  auto* plus = window->findChild<QPushButton*>(QStringLiteral("jog_probe_x_plus"));
  ASSERT_NE(plus, nullptr);
  QTest::mouseClick(plus, Qt::LeftButton);
  settle("probe");
  const std::vector<double> after = encoders("probe");
  const std::vector<double> truth1 = rig->world->stageTruthUm("probe");
  EXPECT_NEAR(after[0] - before[0], 10.0, kTolUm);
  EXPECT_NEAR(after[1], before[1], kTolUm);
  EXPECT_NEAR(after[2], before[2], kTolUm);
  EXPECT_NEAR(truth1[0] - truth0[0], 10.0, kTolUm);
  EXPECT_NEAR(after[0], truth1[0], 0.02);  // the readout is the stage (to the encoder noise)
  auto* label = window->findChild<QLabel*>(QStringLiteral("pos_probe_x"));
  ASSERT_NE(label, nullptr);
  EXPECT_TRUE(label->text().contains(QString::number(after[0], 'f', 3)))
      << label->text().toStdString();

  // Two quick jogs before the stage arrives add up (the second starts from the first's target).
  auto* minus = window->findChild<QPushButton*>(QStringLiteral("jog_probe_y_minus"));
  ASSERT_NE(minus, nullptr);
  stepBox->setCurrentIndex(stepBox->findData(5.0));
  QTest::mouseClick(minus, Qt::LeftButton);
  step(1);
  QTest::mouseClick(minus, Qt::LeftButton);
  settle("probe");
  EXPECT_NEAR(encoders("probe")[1] - after[1], -10.0, kTolUm);
}

TEST_F(StageDockTest, ArrowKeysJogOnlyWhenTurnedOn) {
  StagePanel* panel = window->stagePanel();
  ASSERT_NE(panel, nullptr);
  panel->setCurrentStage(QStringLiteral("probe"));
  auto* stepBox = window->findChild<QComboBox*>(QStringLiteral("jog_step"));
  stepBox->setCurrentIndex(stepBox->findData(1.0));
  const std::vector<double> p0 = encoders("probe");
  QTest::keyClick(window.get(), Qt::Key_Right);
  settle("probe", 30);
  EXPECT_NEAR(encoders("probe")[0], p0[0], kTolUm);  // off: the keys move nothing
  auto* keys = window->findChild<QCheckBox*>(QStringLiteral("keys_jog"));
  ASSERT_NE(keys, nullptr);
  keys->setChecked(true);
  QTest::keyClick(window.get(), Qt::Key_Right);
  settle("probe");
  QTest::keyClick(window.get(), Qt::Key_PageUp);
  settle("probe");
  QTest::keyClick(window.get(), Qt::Key_Up, Qt::ShiftModifier);  // ten steps in -y
  settle("probe");
  const std::vector<double> p1 = encoders("probe");
  EXPECT_NEAR(p1[0] - p0[0], 1.0, kTolUm);
  EXPECT_NEAR(p1[1] - p0[1], -10.0, kTolUm);
  EXPECT_NEAR(p1[2] - p0[2], 1.0, kTolUm);
}

TEST_F(StageDockTest, GoToReachesASavedPositionAndTheListIsStoredInTheRunFolder) {
  StagePanel* panel = window->stagePanel();
  ASSERT_NE(panel, nullptr);
  panel->setCurrentStage(QStringLiteral("probe"));
  auto* stepBox = window->findChild<QComboBox*>(QStringLiteral("jog_step"));
  stepBox->setCurrentIndex(stepBox->findData(50.0));
  QTest::mouseClick(window->findChild<QPushButton*>(QStringLiteral("jog_probe_x_plus")),
                    Qt::LeftButton);
  settle("probe");
  const std::vector<double> a = encoders("probe");
  auto* name = window->findChild<QLineEdit*>(QStringLiteral("position_name"));
  ASSERT_NE(name, nullptr);
  name->setText(QStringLiteral("over sphere"));
  QTest::mouseClick(window->findChild<QPushButton*>(QStringLiteral("save_position")),
                    Qt::LeftButton);
  ASSERT_EQ(panel->savedPositions().size(), 1);
  EXPECT_EQ(panel->savedPositions()[0].name, QStringLiteral("over sphere"));

  // Go-to somewhere else by the boxes, then visit the saved position.
  auto* gx = window->findChild<QDoubleSpinBox*>(QStringLiteral("goto_probe_x"));
  auto* gy = window->findChild<QDoubleSpinBox*>(QStringLiteral("goto_probe_y"));
  ASSERT_TRUE(gx && gy);
  QTest::mouseClick(window->findChild<QPushButton*>(QStringLiteral("goto_here_probe")),
                    Qt::LeftButton);
  EXPECT_NEAR(gx->value(), a[0], 1e-3);
  gx->setValue(a[0] - 120.0);
  gy->setValue(a[1] + 80.0);
  QTest::mouseClick(window->findChild<QPushButton*>(QStringLiteral("goto_probe")), Qt::LeftButton);
  settle("probe");
  std::vector<double> b = encoders("probe");
  EXPECT_NEAR(b[0], a[0] - 120.0, kTolUm);
  EXPECT_NEAR(b[1], a[1] + 80.0, kTolUm);
  auto* list = window->findChild<QListWidget*>(QStringLiteral("saved_positions"));
  ASSERT_NE(list, nullptr);
  list->setCurrentRow(0);
  QTest::mouseClick(window->findChild<QPushButton*>(QStringLiteral("visit_position")),
                    Qt::LeftButton);
  settle("probe");
  b = encoders("probe");
  const std::vector<double> truth = rig->world->stageTruthUm("probe");
  for (std::size_t k = 0; k < a.size(); ++k) {
    EXPECT_NEAR(b[k], a[k], kTolUm) << k;
    EXPECT_NEAR(truth[k], a[k], kTolUm) << k;
  }
  EXPECT_GT(std::abs(b[0] - (a[0] - 120.0)), 100.0);  // it did move back

  // The list is in the run folder, and a new window reads it back.
  const QString file = dir.filePath(QStringLiteral("positions.json"));
  ASSERT_TRUE(QFile::exists(file));
  EXPECT_EQ(panel->positionsFile(), file);
  EXPECT_TRUE(panel->fileError().isEmpty()) << panel->fileError().toStdString();
  openWindow();
  ASSERT_NE(window->stagePanel(), nullptr);
  ASSERT_EQ(window->stagePanel()->savedPositions().size(), 1);
  const SavedPosition& p = window->stagePanel()->savedPositions()[0];
  EXPECT_EQ(p.name, QStringLiteral("over sphere"));
  EXPECT_EQ(p.stage, QStringLiteral("probe"));
  ASSERT_EQ(p.position_um.size(), a.size());
  for (std::size_t k = 0; k < a.size(); ++k) {
    EXPECT_DOUBLE_EQ(p.position_um[k], a[k]);
  }
}

}  // namespace
}  // namespace umanip

namespace umanip {
namespace {

TEST_F(StageDockTest, ReferenceDrivesTheStageToItsSwitchesAndIsRefusedDuringATask) {
  StagePanel* panel = window->stagePanel();
  ASSERT_NE(panel, nullptr);
  QStringList asked;
  bool answer = false;
  panel->setReferenceConfirmation([&](const QString& stage) {
    asked << stage;
    return answer;
  });
  QSignalSpy events(bridge.get(), &EngineBridge::engineEvent);
  // Away from the reference first: the sample stage 300 um along x.
  panel->setCurrentStage(QStringLiteral("sample"));
  auto* stepBox = window->findChild<QComboBox*>(QStringLiteral("jog_step"));
  stepBox->setCurrentIndex(stepBox->findData(100.0));
  panel->jog(0, +1, 3);
  settle("sample");
  const std::vector<double> away = encoders("sample");
  auto* ref = window->findChild<QPushButton*>(QStringLiteral("reference_sample"));
  ASSERT_NE(ref, nullptr);
  QTest::mouseClick(ref, Qt::LeftButton);  // asked, and told no: nothing moves
  ASSERT_EQ(asked, QStringList{QStringLiteral("sample")});
  settle("sample", 30);
  EXPECT_NEAR(encoders("sample")[0], away[0], kTolUm);
  answer = true;
  QTest::mouseClick(ref, Qt::LeftButton);
  settle("sample");
  // The simulated controller's switches are at the middle of the linear travel and theta 0.
  const StageInfo* info = nullptr;
  const QVector<StageInfo> stages = describeStages(rig->session->devices());
  for (const StageInfo& s : stages) {
    info = s.name == QStringLiteral("sample") ? &s : info;
  }
  ASSERT_NE(info, nullptr);
  const std::vector<double> at = encoders("sample");
  for (int k = 0; k < info->axes.size(); ++k) {
    const StageAxisInfo& a = info->axes[k];
    EXPECT_NEAR(at[static_cast<std::size_t>(k)], a.rotary ? 0.0 : 0.5 * (a.min_um + a.max_um),
                kTolUm)
        << a.name.toStdString();
  }
  EXPECT_GT(std::abs(at[0] - away[0]), 250.0);
  EXPECT_TRUE(rig->session->devices().stages.at("sample")->isReferenced());
  bool referencing = false;
  for (const auto& e : events) {
    referencing = referencing || e.at(0).toString() == QStringLiteral("stage_referencing");
  }
  EXPECT_TRUE(referencing);
  // While a task runs the engine refuses it, saying why.
  bridge->startTrajectory(QStringLiteral("circle"), 20.0, 8.0, 8.0);
  step(2);
  ASSERT_EQ(bridge->snapshot()->task.phase, TaskPhase::Running);
  events.clear();
  panel->reference(QStringLiteral("sample"));
  step(2);
  bool refused = false;
  for (const auto& e : events) {
    refused = refused || (e.at(0).toString() == QStringLiteral("reference_refused") &&
                          e.at(1).toString().contains(QStringLiteral("task")));
  }
  EXPECT_TRUE(refused);
}

}  // namespace
}  // namespace umanip
