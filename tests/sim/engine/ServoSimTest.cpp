// SPDX-License-Identifier: GPL-3.0-or-later
// The closed loop on the simulated workstation (issue 5): converges, respects the safety limits, is
// deterministic for a seed, and every safety trip fires. Errors against the simulator's truth.
#include <cmath>
#include <cstdio>
#include <set>

#include <gtest/gtest.h>

#include "app/DefaultConfig.h"
#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"
#include "core/engine/TaskRunner.h"
#include "core/tasks/AutofocusTask.h"

namespace umanip {
namespace {

nlohmann::json config() {
  return nlohmann::json::parse(kDefaultWorkstationConfigJson);
}

/// A bench at zoom 1 with the probe tip at the image centre, clear of spheres (and its bootstrap
/// moves too), the session's Jacobian measured by its bootstrap. With a safety config of its own
/// (the trip tests' low thresholds would trip on the bootstrap's moves), the Jacobian is the
/// simulator's instead: those tests are about the trips, not the Jacobian.
std::unique_ptr<SimBench> servoBench(std::uint64_t seed = 7,
                                     std::optional<SafetyConfig> safety = std::nullopt,
                                     double zoom = 1.0) {
  SimBenchOptions o;
  o.zoom = zoom;
  o.safety = safety;
  o.scene = [zoom](sim::SimWorld& w) -> Status {
    const sim::CameraTruth cam = w.cameraTruth("fine");
    std::vector<PointPx> around;
    for (double du : {-25.0, 0.0, 25.0}) {
      for (double dv : {-25.0, 0.0, 25.0}) {
        around.push_back({du, dv});
      }
    }
    auto placed =
        placeProbeTipClear(w, {0.5 * (cam.width - 1), 0.5 * (cam.height - 1)}, 30.0, around, zoom);
    return placed ? Status() : placed.error();
  };
  auto b = openSimBench(config(), seed, o);
  EXPECT_TRUE(b) << b.status().toString();
  if (!b) {
    return nullptr;
  }
  auto out = std::make_unique<SimBench>(std::move(*b));
  if (safety) {
    out->engine().pushCommand(SetJacobianCommand{"fine", "probe", trueProbeJacobian(*out->world),
                                                 "test: the simulator's"});
    EXPECT_TRUE(out->session->tick(1));
  } else {
    auto j = out->session->ensureJacobian("fine", "probe");
    EXPECT_TRUE(j) << j.status().toString();
  }
  return out;
}

StartTaskCommand stepBy(SimBench& r, double du, double dv) {
  auto t = r.truthTipPx();
  auto task = r.session->tasks().make("servo", {{"u_px", t->u_px + du}, {"v_px", t->v_px + dv}});
  EXPECT_TRUE(task) << task.status().toString();
  return StartTaskCommand{*task};
}

bool ended(const Snapshot& s) {
  return s.task.phase != TaskPhase::Running && s.tick > 4;
}

TEST(ServoSim, ConvergesToTheTargetInTruth) {
  auto r = servoBench();
  ASSERT_TRUE(r);
  const PointPx t0 = *r->truthTipPx();
  auto st = r->session->run("servo", {{"u_px", t0.u_px + 50}, {"v_px", t0.v_px}});
  ASSERT_TRUE(st) << st.status().toString();
  EXPECT_EQ(st->phase, TaskPhase::Succeeded) << st->message;
  auto t = r->truthTipPx();
  EXPECT_NEAR(t->u_px, t0.u_px + 50, 1.0);
  EXPECT_NEAR(t->v_px, t0.v_px, 1.0);
  EXPECT_FALSE(r->engine().latestSnapshot()->safety.latched);
}

TEST(ServoSim, DeterministicForASeed) {
  auto run = [] {
    auto r = servoBench(11);
    r->engine().pushCommand(stepBy(*r, 30, -20));
    EXPECT_TRUE(r->engine().runTicks(20));
    auto t = r->truthTipPx();
    return std::pair{t->u_px, t->v_px};
  };
  EXPECT_EQ(run(), run());
}

TEST(ServoSim, RespectsTheVelocityLimit) {
  SafetyConfig safety;
  safety.velocity_limits_um_s["probe"] = {150, 150, 150};
  auto r = servoBench(3, safety);
  ASSERT_TRUE(r);
  r->engine().pushCommand(stepBy(*r, 60, 30));
  double vmax = 0;
  for (int i = 0; i < 200; ++i) {
    ASSERT_TRUE(r->engine().runTicks(1));
    auto s = r->engine().latestSnapshot();
    for (int k = 0; k < 3; ++k) {
      auto v = s->task.telemetry.find("v" + std::to_string(k) + "_um_s");
      if (v != s->task.telemetry.end()) {
        vmax = std::max(vmax, std::abs(v->second));
      }
    }
    if (ended(*s)) {
      break;
    }
  }
  EXPECT_LE(vmax, 150.0 + 1e-9);
  EXPECT_FALSE(r->engine().latestSnapshot()->safety.latched);
  EXPECT_EQ(r->engine().latestSnapshot()->task.phase, TaskPhase::Succeeded);
}

TEST(ServoSim, TargetBeyondASoftLimitIsRefused) {
  auto probe = servoBench(5);
  ASSERT_TRUE(probe);
  const auto p = probe->world->stageTruthUm("probe");
  SafetyConfig safety;
  safety.soft_limits["probe"] = {
      {p[0] - 20, p[0] + 20}, {p[1] - 20, p[1] + 20}, {p[2] - 100, p[2] + 100}};
  auto r = servoBench(5, safety);
  r->engine().pushCommand(stepBy(*r, 100, 0));
  ASSERT_TRUE(r->engine().runTicks(2));
  auto s = r->engine().latestSnapshot();
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
  EXPECT_NE(s->task.message.find("soft limits"), std::string::npos) << s->task.message;
  EXPECT_NEAR(r->world->stageTruthUm("probe")[0], p[0], 0.5);
}

TEST(ServoSim, ForceAboveTheStopThresholdTrips) {
  SafetyConfig safety;
  safety.force["probe"] = {10.0, 20.0, "probe", 10.0};  // the saturated sensor reads its range
  auto r = servoBench(9, safety);
  ASSERT_TRUE(r);
  ASSERT_TRUE(r->world->saturateForceAt("probe", r->clock->now() + fromSeconds(0.1)));
  r->engine().pushCommand(stepBy(*r, 50, 0));
  auto tripped = r->engine().runUntil([](const Snapshot& s) { return s.safety.latched; }, 60);
  ASSERT_TRUE(tripped && *tripped);
  EXPECT_EQ(r->engine().latestSnapshot()->safety.latch_kind, TripKind::ForceStop);
  EXPECT_EQ(safetyStatus(*r->engine().latestSnapshot()).code(), ErrorCode::SafetyStop);
}

TEST(ServoSim, FramesThatStopArrivingTrip) {
  auto r = servoBench(13);
  ASSERT_TRUE(r);
  ASSERT_TRUE(r->world->disconnectCameraAt("fine", r->clock->now() + fromSeconds(0.1)));
  r->engine().pushCommand(stepBy(*r, 60, 0));
  auto tripped = r->engine().runUntil([](const Snapshot& s) { return s.safety.latched; }, 60);
  ASSERT_TRUE(tripped && *tripped);
  const auto kind = r->engine().latestSnapshot()->safety.latch_kind;
  EXPECT_TRUE(kind == TripKind::StaleFrame || kind == TripKind::DeviceFault) << tripKindName(kind);
}

TEST(ServoSim, StageFaultTripsAndMapsToExit3) {
  auto r = servoBench(17);
  ASSERT_TRUE(r);
  ASSERT_TRUE(r->world->failStageAt("probe", r->clock->now() + fromSeconds(0.1)));
  r->engine().pushCommand(stepBy(*r, 60, 0));
  auto tripped = r->engine().runUntil([](const Snapshot& s) { return s.safety.latched; }, 60);
  ASSERT_TRUE(tripped && *tripped);
  EXPECT_EQ(r->engine().latestSnapshot()->safety.latch_kind, TripKind::DeviceFault);
  EXPECT_EQ(safetyStatus(*r->engine().latestSnapshot()).code(), ErrorCode::HardwareFault);
}

TEST(ServoSim, EmergencyStopMidMove) {
  auto r = servoBench(19);
  ASSERT_TRUE(r);
  r->engine().pushCommand(stepBy(*r, 80, 0));
  ASSERT_TRUE(r->engine().runTicks(3));
  r->engine().emergencyStop();
  ASSERT_TRUE(r->engine().runTicks(10));  // decelerating to rest
  const auto p = r->world->stageTruthUm("probe");
  ASSERT_TRUE(r->engine().runTicks(10));
  EXPECT_NEAR(r->world->stageTruthUm("probe")[0], p[0], 0.05);
  auto s = r->engine().latestSnapshot();
  EXPECT_EQ(s->safety.latch_kind, TripKind::EmergencyStop);
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
}

/// Moves the focus drive to one target and succeeds once the drive has arrived (the engine's
/// optics readout), noting which cameras' frames the task saw.
class FocusToTask final : public Task {
 public:
  explicit FocusToTask(double target_um) : m_target(target_um) {}
  std::string name() const override { return "focus-to"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext&) override {
    return std::vector<PlannedTarget>{};
  }
  TaskStep step(const TaskContext& ctx) override {
    TaskStep s;
    for (const auto& [camera, frame] : ctx.frames) {
      if (frame) {
        cameras_seen.insert(camera);
      }
    }
    if (!m_sent) {
      s.focus_um = m_target;
      m_sent = true;
    } else if (ctx.optics && !ctx.optics->focus_moving &&
               std::abs(ctx.optics->focus_um - m_target) < 0.5) {
      s.phase = TaskPhase::Succeeded;
    }
    return s;
  }
  std::vector<std::string> stages() const override { return {}; }
  std::set<std::string> cameras_seen;

 private:
  double m_target;
  bool m_sent = false;
};

TEST(ServoSim, TasksMoveTheFocusDriveAndSeeTheOpticsAndTheFrames) {
  auto r = servoBench();
  ASSERT_TRUE(r);
  const double start = r->world->focusNowUm();
  auto task = std::make_shared<FocusToTask>(start + 60.0);
  r->engine().pushCommand(StartTaskCommand{task});
  auto done = r->engine().runUntil(ended, 120);
  ASSERT_TRUE(done && *done);
  auto s = r->engine().latestSnapshot();
  EXPECT_EQ(s->task.phase, TaskPhase::Succeeded) << s->task.message;
  EXPECT_NEAR(r->world->focusNowUm(), start + 60.0, 0.5);  // the truth
  ASSERT_TRUE(s->optics);
  EXPECT_NEAR(s->optics->focus_um, start + 60.0, 0.5);
  EXPECT_NEAR(s->optics->zoom, r->world->zoomNow(), 1e-9);
  EXPECT_EQ(task->cameras_seen, (std::set<std::string>{"coarse", "fine", "side"}));
}

TEST(ServoSim, EmergencyStopHoldsTheFocusDriveMidMove) {
  auto r = servoBench();
  ASSERT_TRUE(r);
  const double start = r->world->focusNowUm();
  r->engine().pushCommand(StartTaskCommand{std::make_shared<FocusToTask>(start + 500.0)});
  ASSERT_TRUE(r->engine().runTicks(6));  // 1000 um/s: about 130 um on the way
  const double mid = r->world->focusNowUm();
  ASSERT_GT(mid, start + 20.0);
  ASSERT_LT(mid, start + 480.0);
  r->engine().emergencyStop();
  ASSERT_TRUE(r->engine().runTicks(20));
  // One tick of motion at most after the stop (the flag is read at the next tick).
  EXPECT_LT(r->world->focusNowUm(), mid + 1000.0 / 30.0 + 1.0);
  EXPECT_FALSE(r->engine().latestSnapshot()->optics->focus_moving);
  EXPECT_TRUE(r->engine().latestSnapshot()->safety.latched);
}

TEST(ServoSim, AFocusTargetOutsideTheDriveFailsTheTaskWithTheDrivesReason) {
  auto r = servoBench();
  ASSERT_TRUE(r);
  const double start = r->world->focusNowUm();
  auto task = std::make_shared<FocusToTask>(1e6);
  r->engine().pushCommand(StartTaskCommand{task});
  auto done = r->engine().runUntil(ended, 30);
  ASSERT_TRUE(done && *done);
  auto s = r->engine().latestSnapshot();
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
  EXPECT_NE(s->task.message.find("focus"), std::string::npos) << s->task.message;
  EXPECT_NE(s->task.message.find("outside [-2000, 8000]"), std::string::npos) << s->task.message;
  EXPECT_EQ(r->world->focusNowUm(), start);  // refused, not clamped
}

// The simulator's blur barely grows within half a depth of field of focus (a flat top one depth
// of field wide), so a focus measure on a noisy frame peaks somewhere on that top. Tenengrad
// averages the noise over gradients and peaks within a quarter of the depth of field; the
// normalized variance (the thesis's choice) is noisier on a single frame (+-3 % here), and its
// maximum can be anywhere on the flat top: within half the depth of field.
struct AutofocusCase {
  double zoom;
  vision::FocusMeasure measure;
  double tolerance_dof;
};

class AutofocusSim : public ::testing::TestWithParam<AutofocusCase> {};

TEST_P(AutofocusSim, FindsTheSpheresFocusWithinTheFlatTopOfTheFocusCurve) {
  {
    const double zoom = GetParam().zoom;
    auto made = servoBench(5, SafetyConfig{}, zoom);
    ASSERT_TRUE(made);
    SimBench& r = *made;
    const sim::CameraTruth ct = r.world->cameraTruth("fine");
    // A sphere well inside the view, away from the probe tip.
    const auto tip = r.truthTipPx();
    std::optional<sim::SphereTruth> pick;
    cv::Rect roi;
    for (const auto& sp : r.world->spheres()) {
      auto c = r.world->project("fine", {sp.x_um, sp.y_um, sp.z_um});
      const double rpx = 0.5 * sp.diameter_um / ct.um_per_px;
      if (!c || sp.in_cluster || std::hypot(c->u_px - tip->u_px, c->v_px - tip->v_px) < 4 * rpx) {
        continue;
      }
      const int half = static_cast<int>(1.6 * rpx) + 4;
      const cv::Rect box(static_cast<int>(c->u_px) - half, static_cast<int>(c->v_px) - half,
                         2 * half + 1, 2 * half + 1);
      if ((box & cv::Rect(0, 0, ct.width, ct.height)) == box) {
        pick = sp;
        roi = box;
        break;
      }
    }
    ASSERT_TRUE(pick) << "zoom " << zoom;
    const double truth = *r.world->focusForUm("fine", {pick->x_um, pick->y_um, pick->z_um});
    AutofocusConfig ac;
    ac.roi = roi;
    ac.min_um = truth - 330.0;  // asymmetric around the truth
    ac.max_um = truth + 410.0;
    ac.resolution_um = 0.05 * ct.dof_um;
    ac.measure = GetParam().measure;
    auto task = std::make_shared<AutofocusTask>(ac);
    r.engine().pushCommand(StartTaskCommand{task});
    auto done = r.engine().runUntil(ended, 3000);
    ASSERT_TRUE(done && *done) << "zoom " << zoom;
    auto s = r.engine().latestSnapshot();
    ASSERT_EQ(s->task.phase, TaskPhase::Succeeded) << s->task.message;
    const nlohmann::json res = task->result();
    const double found = res["best_focus_um"];
    EXPECT_NEAR(found, truth, GetParam().tolerance_dof * ct.dof_um)
        << "zoom " << zoom << " dof " << ct.dof_um;
    EXPECT_NEAR(r.world->focusNowUm(), found, 0.25 * ac.resolution_um);  // parked there
    EXPECT_EQ(res["evaluations"].get<int>(), static_cast<int>(res["history"].size()));
    std::printf(
        "autofocus zoom %.0f %s: found %.1f um, truth %.1f um, dof %.1f um, %d "
        "evaluations, %.2f s\n",
        zoom, res["measure"].get<std::string>().c_str(), found, truth, ct.dof_um,
        res["evaluations"].get<int>(), res["time_s"].get<double>());
  }
}

INSTANTIATE_TEST_SUITE_P(
    ZoomAndMeasure, AutofocusSim,
    ::testing::Values(AutofocusCase{2.0, vision::FocusMeasure::Tenengrad, 0.25},
                      AutofocusCase{4.0, vision::FocusMeasure::Tenengrad, 0.25},
                      AutofocusCase{2.0, vision::FocusMeasure::NormalizedVariance, 0.5},
                      AutofocusCase{4.0, vision::FocusMeasure::NormalizedVariance, 0.5}));

TEST(ServoSim, AutofocusRefusesARangeOutsideTheDriveAndABadRoi) {
  auto r = servoBench();
  ASSERT_TRUE(r);
  AutofocusConfig ac;
  ac.min_um = -5000.0;  // the drive goes down to -2000
  ac.max_um = 100.0;
  r->engine().pushCommand(StartTaskCommand{std::make_shared<AutofocusTask>(ac)});
  ASSERT_TRUE(r->engine().runTicks(2));
  auto s = r->engine().latestSnapshot();
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
  EXPECT_NE(s->task.message.find("outside the focus drive"), std::string::npos) << s->task.message;
  ac.min_um = 0.0;
  ac.roi = cv::Rect(1000, 700, 100, 100);  // past the 1024 x 768 frame
  r->engine().pushCommand(StartTaskCommand{std::make_shared<AutofocusTask>(ac)});
  ASSERT_TRUE(r->engine().runTicks(2));
  s = r->engine().latestSnapshot();
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
  EXPECT_NE(s->task.message.find("not inside"), std::string::npos) << s->task.message;
  ac.roi = {};
  ac.max_um = -1.0;  // empty range
  r->engine().pushCommand(StartTaskCommand{std::make_shared<AutofocusTask>(ac)});
  ASSERT_TRUE(r->engine().runTicks(2));
  s = r->engine().latestSnapshot();
  EXPECT_EQ(s->task.phase, TaskPhase::Failed);
  EXPECT_NE(s->task.message.find("empty"), std::string::npos) << s->task.message;
}

}  // namespace
}  // namespace umanip
