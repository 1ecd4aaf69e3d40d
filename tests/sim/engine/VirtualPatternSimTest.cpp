// SPDX-License-Identifier: GPL-3.0-or-later
// The virtual-pattern calibration task (thesis 4.2.2) on the simulated workstation: it recovers the
// fine camera's magnification and the stage-to-image Jacobian from nothing but the tip detector and
// the encoders, installs the Jacobian in the engine, refuses targets outside the soft limits with
// the supervisor's reason, and fails with the reason when it cannot see the tip.
#include <cmath>

#include <gtest/gtest.h>

#include "app/DefaultConfig.h"
#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"
#include "core/tasks/VirtualPatternTask.h"

namespace umanip {
namespace {

nlohmann::json config() {
  return nlohmann::json::parse(kDefaultWorkstationConfigJson);
}

/// A clear scene (no spheres, no dust) at a zoom, the probe tip at the view's centre; the session
/// found it by its search.
std::unique_ptr<SimBench> bench(double zoom, std::optional<SafetyConfig> safety = std::nullopt,
                                bool find_tip = true) {
  SimBenchOptions o;
  o.zoom = zoom;
  o.safety = safety;
  o.find_probe_tip = find_tip;
  o.scene = probeAtViewCentre(zoom, 0.0, true);
  auto b = openSimBench(config(), 5, o);
  EXPECT_TRUE(b) << b.status().toString();
  return b ? std::make_unique<SimBench>(std::move(*b)) : nullptr;
}

/// The session's calibration task with these parameters, run to its end.
std::shared_ptr<VirtualPatternTask> run(SimBench& r, const nlohmann::json& params = {}) {
  auto made =
      r.session->tasks().make("calibrate", params.is_null() ? nlohmann::json::object() : params);
  EXPECT_TRUE(made) << made.status().toString();
  if (!made) {
    return nullptr;
  }
  auto task = std::dynamic_pointer_cast<VirtualPatternTask>(*made);
  auto st = r.session->run(task);
  EXPECT_TRUE(st) << st.status().toString();
  return task;
}

TEST(VirtualPatternSim, RecoversTheMagnificationAndTheJacobian) {
  auto r = bench(2.0);
  ASSERT_TRUE(r);
  const auto home = r->world->stageTruthUm("probe");
  const ImageJacobian j_true = trueProbeJacobian(*r->world);
  auto task = run(*r);
  ASSERT_TRUE(task);
  auto s = r->engine().latestSnapshot();
  ASSERT_EQ(s->task.phase, TaskPhase::Succeeded) << s->task.message;
  ASSERT_TRUE(task->calibration());
  const auto& cal = *task->calibration();
  const auto truth = r->world->cameraTruth("fine");
  // Tolerances: the top-view tip detector's error is about 0.05 px per frame at 2x (`detect`
  // experiment), 0.035 px with two frames averaged. 25 points spread over 0.6 of a 1024 px image
  // fix the scale to about 0.035 / (614 * sqrt(25 / 2)) = 2e-5; the detector's bias changes across
  // the field (vignetting, the probe's apex), so we allow 50 times that.
  EXPECT_NEAR(cal.model.M, truth.M, 1e-3 * truth.M);
  EXPECT_NEAR(cal.model.anglesDeg()(0), truth.alpha_deg, 0.05);
  EXPECT_LT(cal.reprojection.mean_px, 0.1);
  EXPECT_EQ(task->result().value("points", 0), 25);
  // The Jacobian's x-y columns against the simulator's finite differences; the z column is not
  // observed by one layer and is zero.
  const nlohmann::json res = task->result();
  const auto& jr = res.at("jacobian_px_per_um");
  for (int row = 0; row < 2; ++row) {
    for (int col = 0; col < 2; ++col) {
      EXPECT_NEAR(jr[row][col].get<double>(), j_true(row, col), 2e-3 * j_true.norm())
          << row << "," << col;
    }
    EXPECT_EQ(jr[row][2].get<double>(), 0.0);
  }
  // The engine installed it, and the stage is back where it started.
  bool installed = false;
  for (const auto& e : s->recent_events) {
    installed =
        installed || (e.type == "jacobian_set" && e.message == "fine/probe (virtual-pattern)");
  }
  EXPECT_TRUE(installed);
  const auto end = r->world->stageTruthUm("probe");
  for (std::size_t i = 0; i < home.size(); ++i) {
    EXPECT_NEAR(end[i], home[i], 0.5) << "axis " << i;
  }
}

TEST(VirtualPatternSim, TwoLayersObserveTheTilt) {
  auto r = bench(2.0);
  ASSERT_TRUE(r);
  const ImageJacobian j_true = trueProbeJacobian(*r->world);
  // Two layers 50 um apart: well within the depth of field at 2x (about 0.25 mm).
  auto task = run(*r, {{"grid", 4}, {"frames_per_point", 1}, {"layers", 2}, {"layer_step_um", 50}});
  ASSERT_TRUE(task);
  auto s = r->engine().latestSnapshot();
  ASSERT_EQ(s->task.phase, TaskPhase::Succeeded) << s->task.message;
  ASSERT_TRUE(task->calibration());
  EXPECT_FALSE(task->calibration()->coplanar);
  EXPECT_EQ(task->result().value("points", 0), 32);
  // The z column is observed now: a tilt of about 1 degree moves the image by about
  // sin(1 deg) * M / pixel = 0.008 px per um (0.4 px over the 50 um between the layers, against
  // the detector's 0.05 px); its sign and size follow the true camera.
  const nlohmann::json res = task->result();
  const auto& jr = res.at("jacobian_px_per_um");
  for (int row = 0; row < 2; ++row) {
    EXPECT_NEAR(jr[row][2].get<double>(), j_true(row, 2), 0.3 * std::abs(j_true(row, 2)) + 2e-4)
        << "row " << row;
  }
}

TEST(VirtualPatternSim, RefusesATargetOutsideTheSoftLimits) {
  double home_x = 0.0;
  {
    auto probe = bench(2.0);
    ASSERT_TRUE(probe);
    home_x = probe->world->stageTruthUm("probe")[0];
  }
  SafetyConfig safety;
  safety.soft_limits["probe"] = {{home_x - 2000, home_x + 50}, {0, 15000}, {0, 15000}};
  auto r = bench(2.0, safety);
  ASSERT_TRUE(r);
  run(*r);
  auto s = r->engine().latestSnapshot();
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
  EXPECT_NE(s->task.message.find("outside the soft limits"), std::string::npos) << s->task.message;
  EXPECT_LE(r->world->stageTruthUm("probe")[0], home_x + 50 + 1e-6);  // never beyond
}

TEST(VirtualPatternSim, FailsWithTheReasonWhenTheTipIsNotSeen) {
  auto r = bench(2.0);
  ASSERT_TRUE(r);
  r->world->setToolsVisible(false);
  ASSERT_TRUE(r->session->tick(3));  // frames without the probe reach the engine
  run(*r);
  auto s = r->engine().latestSnapshot();
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
  EXPECT_NE(s->task.message.find("not found"), std::string::npos) << s->task.message;
}

TEST(VirtualPatternSim, RefusesABadConfig) {
  VirtualPatternConfig c;
  EXPECT_FALSE(checkVirtualPatternConfig(c));  // no locator, no pixel size
  c.locate = [](const cv::Mat&, const cv::Rect&) -> Expected<Eigen::Vector2d> {
    return Eigen::Vector2d(0, 0);
  };
  c.pixel_um = 4.65;
  EXPECT_TRUE(checkVirtualPatternConfig(c));
  c.grid_u = 1;
  auto s = checkVirtualPatternConfig(c);
  ASSERT_FALSE(s);
  EXPECT_NE(s.message().find("too small"), std::string::npos) << s.message();
  c.grid_u = 5;
  c.span_fraction = 0.95;
  EXPECT_FALSE(checkVirtualPatternConfig(c));
  c.span_fraction = 0.6;
  c.layer_offsets_um = {0.0, 20.0};
  c.normal_axis = -1;
  EXPECT_FALSE(checkVirtualPatternConfig(c));
}

}  // namespace
}  // namespace umanip
