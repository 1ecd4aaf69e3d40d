// SPDX-License-Identifier: GPL-3.0-or-later
// The calibration wizard on the simulated workstation (offscreen, the engine in lockstep driven by
// the test): the window's Calibrate button opens it; camera, method and pattern are chosen; the
// run collects its points live; the review shows the parameters with their uncertainties, the
// errors and the residual plot; Accept saves it to the store and installs it; a new session on the
// same store loads it. A combination that cannot work is refused before anything moves, and a
// grid that leaves the view fails with the store untouched. Truth is the simulator's.
#include <cmath>
#include <filesystem>
#include <unistd.h>

#include <gtest/gtest.h>

#include <QAbstractButton>
#include <QAction>
#include <QApplication>
#include <QComboBox>
#include <QDoubleSpinBox>
#include <QLabel>
#include <QProgressBar>
#include <QSpinBox>
#include <QTableWidget>
#include <QTest>
#include <qcustomplot.h>

#include "app/experiments/SimBench.h"
#include "app/session/Config.h"
#include "core/calibration/CalibrationStore.h"
#include "ui/CalibrationWizard.h"
#include "ui/EngineBridge.h"
#include "ui/MainWindow.h"

namespace umanip {
namespace {

class CalibrationWizardTest : public ::testing::Test {
 protected:
  void SetUp() override {
    store = std::filesystem::temp_directory_path() /
            ("umanip-wizard-" + std::to_string(::getpid()) + "-" +
             ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(store);
    rig = openBench();
    ASSERT_TRUE(rig);
    bridge = std::make_unique<EngineBridge>(rig->engine(), rig->session->tasks());
    window = std::make_unique<MainWindow>(
        MainWindow::SessionInfo{QStringLiteral("test"), true, QString()}, bridge.get());
    window->resize(1200, 760);
    window->show();
    ASSERT_TRUE(QTest::qWaitForWindowExposed(window.get()));
    step(2);
  }
  void TearDown() override {
    window.reset();
    bridge.reset();
    rig.reset();
    std::filesystem::remove_all(store);
  }
  std::unique_ptr<SimBench> openBench() {
    SimBenchOptions o;
    o.zoom = 2.0;
    o.scene = probeAtViewCentre(2.0, 0.0, true);
    o.store_dir = store;
    auto b = openSimBench(defaultWorkstationConfig(), 11, o);
    EXPECT_TRUE(b) << b.status().toString();
    return b ? std::make_unique<SimBench>(std::move(*b)) : nullptr;
  }
  void step(int n) {
    ASSERT_TRUE(rig->engine().runTicks(static_cast<std::size_t>(n)).ok());
    bridge->poll();
    QApplication::processEvents();
  }
  /// The window's Calibrate button opens the wizard.
  CalibrationWizard* openWizard() {
    auto* action = window->findChild<QAction*>(QStringLiteral("calibrate"));
    EXPECT_NE(action, nullptr);
    action->trigger();
    QApplication::processEvents();
    auto* w = window->findChild<CalibrationWizard*>();
    EXPECT_NE(w, nullptr);
    EXPECT_TRUE(w && w->isVisible());
    return w;
  }
  template <typename T>
  T* child(QWidget* w, const char* name) {
    auto* c = w->findChild<T*>(QLatin1String(name));
    EXPECT_NE(c, nullptr) << name;
    return c;
  }
  /// Ticks until the wizard's run ended (at most max_ticks).
  void runToEnd(CalibrationWizard* w, int max_ticks) {
    for (int i = 0; i < max_ticks / 10; ++i) {
      step(10);
      auto s = bridge->snapshot();
      if (s->task.phase != TaskPhase::Running && s->task.phase != TaskPhase::Idle &&
          (s->task.name == "virtual-pattern" || s->task.name == "glass-pattern")) {
        step(1);
        return;
      }
    }
    (void)w;
  }
  std::size_t storedFiles() const {
    if (!std::filesystem::exists(store)) {
      return 0;
    }
    std::size_t n = 0;
    for (const auto& e : std::filesystem::directory_iterator(store)) {
      n += e.path().extension() == ".json";
    }
    return n;
  }

  std::filesystem::path store;
  std::unique_ptr<SimBench> rig;
  std::unique_ptr<EngineBridge> bridge;
  std::unique_ptr<MainWindow> window;
};

TEST_F(CalibrationWizardTest, RunsThroughToASavedCalibrationThatTheNextSessionLoads) {
  CalibrationWizard* w = openWizard();
  ASSERT_NE(w, nullptr);
  child<QComboBox>(w, "wizard_camera")->setCurrentText(QStringLiteral("fine"));
  w->next();
  auto* method = child<QComboBox>(w, "wizard_method");
  method->setCurrentIndex(method->findData(QStringLiteral("probe")));
  w->next();
  child<QSpinBox>(w, "wizard_grid")->setValue(5);
  child<QSpinBox>(w, "wizard_heldout")->setValue(4);
  w->next();  // the choice is checked, then the run starts
  ASSERT_EQ(w->currentId(), CalibrationWizard::RunPage) << w->problem().toStdString();
  auto* progress = child<QProgressBar>(w, "wizard_progress");
  auto* live = child<QCustomPlot>(w, "wizard_live_plot");
  // Half-way through, some points are plotted live and the bar has moved.
  for (int i = 0; i < 40; ++i) {
    step(10);
  }
  EXPECT_GT(progress->value(), 0);
  EXPECT_GT(live->graph(0)->dataCount(), 0);
  EXPECT_FALSE(w->button(QWizard::NextButton)->isEnabled());
  runToEnd(w, 6000);
  ASSERT_FALSE(w->result().is_null()) << w->problem().toStdString();
  EXPECT_EQ(progress->value(), 1000);
  // Nothing is used or stored before the operator accepts.
  EXPECT_EQ(storedFiles(), 0u);
  ASSERT_TRUE(w->button(QWizard::NextButton)->isEnabled());
  w->next();
  ASSERT_EQ(w->currentId(), CalibrationWizard::ReviewPage);

  // The review: M and its uncertainty, the errors, the residual vectors.
  const double m_true = rig->world->cameraTruth("fine").M;
  auto* table = child<QTableWidget>(w, "wizard_parameters");
  ASSERT_EQ(table->rowCount(), 7);
  const double m_shown = table->item(0, 0)->text().toDouble();
  const double m_sigma = table->item(0, 1)->text().toDouble();
  EXPECT_NEAR(m_shown, m_true, 1e-3 * m_true);
  EXPECT_GT(m_sigma, 0.0);
  // The error is explained by the reported uncertainty (within 5 sigma, or the 1e-5 the shown
  // decimals resolve).
  EXPECT_LT(std::abs(m_shown - m_true), std::max(5.0 * m_sigma, 2e-5));
  const QString errors = child<QLabel>(w, "wizard_errors")->text();
  EXPECT_TRUE(errors.contains(QStringLiteral("Held out (never in the fit)")))
      << errors.toStdString();
  const double held = w->result()["heldout_rms_px"].get<double>();
  EXPECT_LT(held, 0.2);
  auto* residuals = child<QCustomPlot>(w, "wizard_residual_plot");
  EXPECT_EQ(residuals->itemCount(), static_cast<int>(w->result()["correspondences"].size()));
  EXPECT_EQ(w->result()["heldout_points"].get<int>(), 4);
  EXPECT_TRUE(w->button(QWizard::CustomButton1)->isVisible());  // Redo

  // Accept: saved to the store and installed at once (the wizard closes and deletes itself).
  const nlohmann::json result = w->result();
  TaskId accept_id = 0;
  QObject::connect(w, &CalibrationWizard::acceptStarted, [&](TaskId id) { accept_id = id; });
  w->button(QWizard::FinishButton)->click();
  QApplication::processEvents();
  ASSERT_NE(accept_id, 0u);
  step(3);
  auto s = bridge->snapshot();
  ASSERT_EQ(s->task.name, "accept-calibration");
  ASSERT_EQ(s->task.phase, TaskPhase::Succeeded) << s->task.message;
  const std::string file = s->task.result["saved_to"].get<std::string>();
  EXPECT_TRUE(std::filesystem::exists(file));
  auto j = s->jacobians.find({"fine", "probe"});
  ASSERT_NE(j, s->jacobians.end());
  const nlohmann::json& jr = result["jacobian_px_per_um"];
  EXPECT_NEAR(j->second(0, 0), jr[0][0].get<double>(), 1e-12);

  // Reloaded: the store on disk holds it, and a new session on the store loads it at start.
  auto reread = calib::CalibrationStore::open(store);
  ASSERT_TRUE(reread) << reread.status().toString();
  ASSERT_EQ(reread->list().size(), 1u);
  const calib::CalibrationRecord& rec = reread->list().front().record;
  EXPECT_EQ(rec.stage, "probe");
  EXPECT_EQ(rec.method, "virtual-pattern");
  EXPECT_NEAR(rec.zoom, 2.0, 1e-9);
  EXPECT_NEAR(rec.model.M, result["calibration"]["model"]["M"].get<double>(), 1e-12);
  ASSERT_TRUE(rec.residuals.heldout_rms_px);
  EXPECT_NEAR(*rec.residuals.heldout_rms_px, held, 1e-12);
  EXPECT_TRUE(rec.notes.value("reviewed", false));
  window.reset();
  bridge.reset();
  rig.reset();
  rig = openBench();
  ASSERT_TRUE(rig);
  ASSERT_TRUE(rig->engine().runTicks(3).ok());
  auto s2 = rig->engine().latestSnapshot();
  auto j2 = s2->jacobians.find({"fine", "probe"});
  ASSERT_NE(j2, s2->jacobians.end());
  EXPECT_NEAR(j2->second(0, 0), jr[0][0].get<double>(), 1e-9);
}

TEST_F(CalibrationWizardTest, ACombinationThatCannotWorkIsRefusedBeforeAnythingMoves) {
  CalibrationWizard* w = openWizard();
  ASSERT_NE(w, nullptr);
  child<QComboBox>(w, "wizard_camera")->setCurrentText(QStringLiteral("side"));
  w->next();
  auto* method = child<QComboBox>(w, "wizard_method");
  method->setCurrentIndex(method->findData(QStringLiteral("circles")));
  w->next();
  w->next();
  EXPECT_EQ(w->currentId(), CalibrationWizard::PatternPage);
  const QString why = child<QLabel>(w, "wizard_pattern_problem")->text();
  EXPECT_TRUE(why.contains(QStringLiteral("edge-on"))) << why.toStdString();
  // The sample stage has no z axis: layers are refused with that reason.
  w->back();
  w->back();
  child<QComboBox>(w, "wizard_camera")->setCurrentText(QStringLiteral("fine"));
  w->next();
  method->setCurrentIndex(method->findData(QStringLiteral("sample")));
  w->next();
  child<QSpinBox>(w, "wizard_layers")->setValue(2);
  w->next();
  EXPECT_EQ(w->currentId(), CalibrationWizard::PatternPage);
  EXPECT_TRUE(w->problem().contains(QStringLiteral("no z axis"))) << w->problem().toStdString();
  EXPECT_EQ(bridge->snapshot()->task.id, 0u);  // no task ran
  EXPECT_EQ(storedFiles(), 0u);
}

TEST_F(CalibrationWizardTest, AGridThatLeavesTheViewFailsAndLeavesTheStoreUntouched) {
  CalibrationWizard* w = openWizard();
  ASSERT_NE(w, nullptr);
  w->next();
  w->next();
  child<QSpinBox>(w, "wizard_grid")->setValue(9);
  child<QDoubleSpinBox>(w, "wizard_pitch")->setValue(400.0);  // 3.2 mm: the view is 2 mm wide
  w->next();
  ASSERT_EQ(w->currentId(), CalibrationWizard::RunPage) << w->problem().toStdString();
  runToEnd(w, 1500);
  EXPECT_TRUE(w->result().is_null());
  EXPECT_TRUE(w->problem().contains(QStringLiteral("leaves the field of view")))
      << w->problem().toStdString();
  EXPECT_TRUE(w->problem().contains(QStringLiteral("a pitch of at most")))
      << w->problem().toStdString();
  EXPECT_FALSE(w->button(QWizard::NextButton)->isEnabled());
  EXPECT_EQ(storedFiles(), 0u);
  EXPECT_EQ(bridge->snapshot()->jacobians.count({"fine", "probe"}), 0u);
}

}  // namespace
}  // namespace umanip
