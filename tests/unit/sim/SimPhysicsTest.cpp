// SPDX-License-Identifier: GPL-3.0-or-later
// Physics of the simulator: stages (limits, speed, acceleration, lag), pushing, collisions,
// lift-off, the embryo membrane model, force sensors.
#include <algorithm>
#include <cmath>

#include <gtest/gtest.h>

#include "tests/unit/sim/SimTestUtil.h"

namespace umanip::sim::test {
namespace {

nlohmann::json emptyScene() {
  return {{"scene", {{"sphere_count", 0}, {"cluster_count", 0}, {"dust_count", 0}}}};
}

/// An empty scene on ideal stage mechanics (no backlash, lead-screw error, skew, drift or
/// vibration): the membrane tests check the model's own derivatives against a motion they know
/// exactly; the mechanics are SimMechanicsTest's.
nlohmann::json emptySceneIdealStages() {
  nlohmann::json j = emptyScene();
  j["stage_defaults"] = {{"backlash_um", 0},
                         {"leadscrew_error_um", 0},
                         {"axis_skew_urad", {0, 0, 0}},
                         {"vibration_um", 0}};
  j["stages"] = {{"probe", {{"tool_drift_um_per_min", {0, 0, 0}}}},
                 {"gripper", {{"tool_drift_um_per_min", {0, 0, 0}}}}};
  return j;
}

TEST(SimStage, OutOfRangeTargetsAreRefusedNotClamped) {
  auto rig = makeRig();
  Stage& s = rig->stage("probe");
  auto before = *s.targetUm();
  std::vector<double> bad{7500, 15000.01, 7500};
  Status st = s.moveAbsoluteUm(bad);
  EXPECT_EQ(st.code(), ErrorCode::OutOfRange);
  EXPECT_NE(st.message().find("y_um=15000.01"), std::string::npos) << st.message();
  EXPECT_EQ(*s.targetUm(), before);
  std::vector<double> fast{1500.5, 0, 0};
  EXPECT_EQ(s.setVelocityUmS(fast).code(), ErrorCode::OutOfRange);
}

TEST(SimStage, PositionMoveAccelCruiseSettleWithinRepeatability) {
  // The 10 mm/s^2 ramp of the figures below (the identified default is 100 mm/s^2).
  auto rig = makeRig({{"stage_defaults", {{"acceleration_um_s2", 10000}}}});
  Stage& s = rig->stage("probe");
  auto p0 = rig->world().stageTruthUm("probe");
  std::vector<double> target{p0[0] + 3000, p0[1], p0[2]};
  ASSERT_TRUE(s.moveAbsoluteUm(target).ok());
  double prev = p0[0], vmax_seen = 0;
  const double dt = 0.001;
  double t_half = -1;
  for (int i = 0; i < 3000; ++i) {
    rig->run(dt, dt);
    double x = rig->world().stageTruthUm("probe")[0];
    vmax_seen = std::max(vmax_seen, (x - prev) / dt);
    if (t_half < 0 && x > p0[0] + 1500) {
      t_half = (i + 1) * dt;
    }
    prev = x;
  }
  EXPECT_LE(vmax_seen, 1500.0 * (1 + 1e-9));  // speed limit holds
  EXPECT_GT(vmax_seen, 1400.0);               // and it does cruise
  // 3 mm at 1.5 mm/s with 10 mm/s^2: 2.15 s; half way after about 1.08 s (+ servo lag).
  EXPECT_NEAR(t_half, 1.075, 0.03);
  EXPECT_TRUE(*s.onTarget());
  auto enc = *s.positionUm();
  EXPECT_NEAR(enc[0], target[0], 0.1);  // 0.1 um repeatability
  EXPECT_NEAR(rig->world().stageTruthUm("probe")[0], target[0], 0.1);
}

TEST(SimStage, VelocityModeFollowsWithFiniteAccelerationAndStopsAtTheLimit) {
  auto rig = makeRig({{"stage_defaults", {{"acceleration_um_s2", 10000}}}});  // a slow ramp
  Stage& s = rig->stage("probe");
  std::vector<double> v{0, 0, 1500};
  ASSERT_TRUE(s.setVelocityUmS(v).ok());
  rig->run(0.05, 0.001);
  double z = rig->world().stageTruthUm("probe")[2];
  // after 50 ms with 10 mm/s^2 the reference has covered at most a t^2 / 2 = 12.5 um
  EXPECT_LT(z - 7500, 12.6);
  EXPECT_GT(z - 7500, 5.0);
  rig->run(6.0, 0.01);
  auto p = rig->world().stageTruthUm("probe");
  EXPECT_LE(p[2], 15000.0);
  EXPECT_NEAR(p[2], 15000.0, 1e-6);
  ASSERT_TRUE(s.stop().ok());
}

TEST(SimStage, ServoLagMakesTheVisualLoopRealistic) {
  // A 10 mm/s^2 ramp (slower than the identified default's 100) so that both terms show.
  auto rig = makeRig({{"stage_defaults", {{"acceleration_um_s2", 10000}}}});
  Stage& s = rig->stage("probe");
  std::vector<double> v{200, 0, 0};
  ASSERT_TRUE(s.setVelocityUmS(v).ok());
  rig->run(1.0, 1.0 / 30);
  double x = rig->world().stageTruthUm("probe")[0] - 7500;
  // 200 um/s for 1 s, minus acceleration (v^2 / 2a = 2 um) and servo lag (v tau = 1 um)
  EXPECT_NEAR(x, 200 - 2 - 1, 0.5);
}

TEST(SimStage, NotReferencedRefusesAbsoluteMovesUntilReferenced) {
  auto rig = makeRig({{"stage_defaults", {{"referenced", false}}}});
  Stage& s = rig->stage("gripper");
  EXPECT_FALSE(s.isReferenced());
  std::vector<double> t{100, 100, 100};
  EXPECT_EQ(s.moveAbsoluteUm(t).code(), ErrorCode::InvalidState);
  ASSERT_TRUE(s.reference().ok());
  rig->run(1.0, 0.01);
  EXPECT_TRUE(s.isReferenced());
  EXPECT_TRUE(s.moveAbsoluteUm(t).ok());
}

class Pushing : public ::testing::Test {
 protected:
  void SetUp() override {
    // Ideal mechanics: the sample stage's lead-screw error and vibration would move the spheres'
    // world positions by tenths of a micrometre, which these contact tests compare exactly.
    rig = makeRig(emptySceneIdealStages());
    ASSERT_TRUE(rig);
  }
  /// Pushes along +x at 50 um/s for dt_s from a tip start point.
  void push(Eigen::Vector3d tip, double dt_s, double vx = 50.0) {
    ASSERT_TRUE(rig->world().placeProbeTipUm(tip).ok());
    std::vector<double> v{vx, 0, 0};
    ASSERT_TRUE(rig->stage("probe").setVelocityUmS(v).ok());
    for (int i = 0; i < static_cast<int>(dt_s * 100); ++i) {
      rig->run(0.01, 0.01);
      max_force = std::max(max_force, rig->world().contact().probe_force_uN);
    }
  }
  std::unique_ptr<Rig> rig;
  double max_force = 0;
};

TEST_F(Pushing, UntouchedSphereDoesNotMove) {
  SimWorld& w = rig->world();
  w.setSpheres({{0, 0, 70}, {200, 200, 40}});
  push({-300, -150, 20}, 3.0);  // passes 150 um away from both
  auto s = w.spheres();
  EXPECT_EQ(s[0].x_um, 0.0);
  EXPECT_EQ(s[0].y_um, 0.0);
  EXPECT_EQ(s[1].x_um, 200.0);
  EXPECT_EQ(s[1].y_um, 200.0);
  EXPECT_EQ(max_force, 0.0);
}

TEST_F(Pushing, CentredPushMovesAlongThePushLine) {
  SimWorld& w = rig->world();
  w.setSpheres({{0, 0, 70}});
  push({-100, 0, 20}, 4.0);  // contact after ~1.3 s, then 2.7 s of pushing
  auto s = w.spheres()[0];
  EXPECT_GT(s.x_um, 100.0);
  EXPECT_NEAR(s.y_um, 0.0, 1e-6);
  // The sphere keeps touching the tip: centre = tip + R + contact radius (+ small penetration).
  EXPECT_NEAR(s.x_um - w.probeTipUm().x(), 35 + 3, 0.5);
  EXPECT_EQ(w.contact().sphere_id, 0);
  // The force sensor sees the sliding friction along its (tilted) axis: positive, a few uN.
  EXPECT_GT(max_force, 0.5);
  EXPECT_LT(max_force, 5.0);
}

TEST_F(Pushing, OffCentrePushDeflectsSideways) {
  SimWorld& w = rig->world();
  w.setSpheres({{0, 0, 70}});
  push({-100, 15, 20}, 4.0);  // the tip passes 15 um above the centre line
  auto s = w.spheres()[0];
  EXPECT_LT(s.y_um, -5.0);  // pushed away from the tip's side
  EXPECT_GT(s.x_um, 5.0);
}

TEST_F(Pushing, ProbeAboveTheSphereLiftsOffAndPassesOver) {
  SimWorld& w = rig->world();
  w.setSpheres({{0, 0, 70}});
  push({-100, 0, 75}, 4.0);
  auto s = w.spheres()[0];
  EXPECT_EQ(s.x_um, 0.0);
  EXPECT_EQ(max_force, 0.0);
}

TEST_F(Pushing, PushedSphereShovesTheNextOne) {
  SimWorld& w = rig->world();
  w.setSpheres({{0, 0, 70}});
  push({-100, 0, 20}, 3.0);
  double single = w.contact().probe_force_uN;
  w.setSpheres({{0, 0, 70}, {90, 0, 70}});
  push({-100, 0, 20}, 5.0);
  auto s = w.spheres();
  EXPECT_GT(s[1].x_um, 110.0);
  EXPECT_GE(s[1].x_um - s[0].x_um, 70.0 - 1e-6);        // no interpenetration
  EXPECT_GT(w.contact().probe_force_uN, 1.5 * single);  // the chain's friction reaches the probe
}

TEST_F(Pushing, ProbeOnTheGlassDeflectsAndLoadsTheSensor) {
  SimWorld& w = rig->world();
  w.setSpheres({});
  ASSERT_TRUE(w.placeProbeTipUm({0, 0, -2}).ok());
  EXPECT_TRUE(w.contact().probe_on_glass);
  EXPECT_NEAR(w.probeTipUm().z(), 0.0, 1e-12);
  // 50 uN/um * 2 um along an axis tilted 20 deg down: 100 sin(20 deg)
  EXPECT_NEAR(w.contact().probe_force_uN, 100 * std::sin(20 * M_PI / 180), 1e-9);
}

TEST(SimEmbryo, MembraneForceMatchesTheModelForARampIndentation) {
  auto rig = makeRig(emptySceneIdealStages());
  SimWorld& w = rig->world();
  EmbryoSpec e = EmbryoSpec::modelOnly();  // (4.40) exactly: its own terms are checked
  e.x_um = 0;
  e.y_um = 0;
  e.diameter_um = 1400;
  e.b_uN_s_per_um = 1.2;
  e.k1_uN_per_um = 5.9;
  e.k2_uN_per_um3 = 4e-5;
  w.setEmbryo(e);
  // Probe at the equator height, 30 um outside the membrane, pushing +x at 20 um/s.
  ASSERT_TRUE(w.placeProbeTipUm({-700 - 3 - 30, 0, 700}).ok());
  std::vector<double> v{20, 0, 0};
  ASSERT_TRUE(rig->stage("probe").setVelocityUmS(v).ok());
  std::vector<double> xs, fs;
  const double dt = 0.01;
  for (int i = 0; i < 600; ++i) {
    rig->run(dt, dt);
    xs.push_back(w.contact().embryo_indentation_um);
    fs.push_back(w.contact().embryo_force_uN);
  }
  EXPECT_NEAR(xs.back(), 20 * 6 - 30 - 0.12, 0.1);  // minus acceleration and servo lag
  int checked = 0;
  for (std::size_t i = 1; i < xs.size(); ++i) {
    if (xs[i - 1] <= 1.0) {
      continue;
    }
    double xd = (xs[i] - xs[i - 1]) / dt;
    double model = 1.2 * xd + 5.9 * xs[i] + 4e-5 * std::pow(xs[i], 3);
    EXPECT_NEAR(fs[i], model, 1e-6 * std::max(1.0, model)) << "sample " << i;
    ++checked;
  }
  EXPECT_GT(checked, 200);
  // The force sensor reads it (projected on its axis, tared at zero load) within its noise.
  auto last = *rig->force("probe").latestSample();
  double axis_x = std::cos(20 * M_PI / 180);  // pointing +x, tilted 20 deg down (azimuth 200)
  EXPECT_NEAR(last.force_uN, fs.back() * axis_x * std::cos(20 * M_PI / 180), 3.0);
}

// A true mass m != 0 must not make the force spike: World::advance cuts a physics step to a
// nanosecond at frame and sample times, and a finite difference over such a step turned the
// servo's ordinary jitter of x' into x'' of millions of um/s^2. At constant speed x'' = 0 and the
// force is b v + k1 x + k2 x^3 exactly, whatever the steps.
TEST(SimEmbryo, AMassGivesNoForceSpikeAtNanosecondSteps) {
  auto rig = makeRig(emptySceneIdealStages());
  SimWorld& w = rig->world();
  EmbryoSpec e = EmbryoSpec::modelOnly();  // (4.40) exactly: its own terms are checked
  e.m_uN_s2_per_um = 0.5;
  w.setEmbryo(e);
  ASSERT_TRUE(w.placeProbeTipUm({-700 - 3 - 10, 0, 700}).ok());
  std::vector<double> v{20, 0, 0};
  ASSERT_TRUE(rig->stage("probe").setVelocityUmS(v).ok());
  int checked = 0;
  double worst = 0;
  for (int i = 0; i < 120; ++i) {
    // A nanosecond step, then the rest of a 30 Hz tick (as frame and sample times cut them).
    for (double dt : {1e-9, 1.0 / 30.0 - 1e-9}) {
      ASSERT_TRUE(rig->clock->advanceSeconds(dt).ok());
      ASSERT_TRUE(rig->ws.devices.advanceTo(rig->clock->now()).ok());
      const ContactTruth ct = w.contact();
      if (ct.embryo_indentation_um <= 1.0) {
        continue;
      }
      const double x = ct.embryo_indentation_um;
      const double model =
          e.b_uN_s_per_um * 20.0 + e.k1_uN_per_um * x + e.k2_uN_per_um3 * x * x * x;
      worst = std::max(worst, std::abs(ct.embryo_force_uN - model));
      EXPECT_NEAR(ct.embryo_velocity_um_s, 20.0, 1e-6) << "tick " << i;
      EXPECT_NEAR(ct.embryo_acceleration_um_s2, 0.0, 1e-6) << "tick " << i;
      ++checked;
    }
  }
  EXPECT_GT(checked, 100);
  EXPECT_LT(worst, 1e-5) << "the force left the model by " << worst << " uN";
}

// While the stage accelerates (10 mm/s^2 trajectory behind a 5 ms servo lag), the x' and x'' the
// membrane uses are the derivatives of its x: differences of the truth over 10 us steps
// agree, and the force carries m x''.
TEST(SimEmbryo, MembraneVelocityAndAccelerationAreTheDerivativesOfTheIndentation) {
  auto rig = makeRig(emptySceneIdealStages());
  SimWorld& w = rig->world();
  EmbryoSpec e = EmbryoSpec::modelOnly();  // (4.40) exactly: its own terms are checked
  e.m_uN_s2_per_um = 0.5;
  w.setEmbryo(e);
  ASSERT_TRUE(w.placeProbeTipUm({-700 - 3 + 5, 0, 700}).ok());  // 5 um in, at rest
  rig->run(0.1, 0.01);
  std::vector<double> v{50, 0, 0};
  ASSERT_TRUE(rig->stage("probe").setVelocityUmS(v).ok());
  const double h = 1e-5;
  std::vector<ContactTruth> cts;
  for (int i = 0; i < 3000; ++i) {  // 30 ms: the acceleration and most of the lag
    ASSERT_TRUE(rig->clock->advanceSeconds(h).ok());
    ASSERT_TRUE(rig->ws.devices.advanceTo(rig->clock->now()).ok());
    cts.push_back(w.contact());
  }
  double peak_acc = 0;
  for (std::size_t i = 1; i + 1 < cts.size(); ++i) {
    const double xd =
        (cts[i + 1].embryo_indentation_um - cts[i - 1].embryo_indentation_um) / (2 * h);
    // The reference is linear within a step and its slope steps from one step to the next, so x''
    // is compared with the backward difference (the mean of x'' over step i), which differs from
    // x'' at the step's end by about x''' h / 2 = x'' h / (2 lag) (1e-3 x'' here).
    const double xdd = (cts[i].embryo_velocity_um_s - cts[i - 1].embryo_velocity_um_s) / h;
    EXPECT_NEAR(cts[i].embryo_velocity_um_s, xd, 1e-3) << "step " << i;
    EXPECT_NEAR(cts[i].embryo_acceleration_um_s2, xdd,
                2e-3 * std::abs(cts[i].embryo_acceleration_um_s2) + 0.5)
        << "step " << i;
    peak_acc = std::max(peak_acc, std::abs(cts[i].embryo_acceleration_um_s2));
    const double x = cts[i].embryo_indentation_um;
    const double model = e.m_uN_s2_per_um * cts[i].embryo_acceleration_um_s2 +
                         e.b_uN_s_per_um * cts[i].embryo_velocity_um_s + e.k1_uN_per_um * x +
                         e.k2_uN_per_um3 * x * x * x;
    EXPECT_NEAR(cts[i].embryo_force_uN, model, 1e-6 * std::max(1.0, std::abs(model)));
  }
  // The servo lag bounds x'' by the trajectory's acceleration (1e4 um/s^2): no spike.
  EXPECT_GT(peak_acc, 100.0);
  EXPECT_LE(peak_acc, 1e4);
}

TEST(SimEmbryo, GripperPenetrationRelaxesTheIndentation) {
  auto rig = makeRig(emptySceneIdealStages());
  SimWorld& w = rig->world();
  EmbryoSpec e = EmbryoSpec::modelOnly();  // (4.40) exactly: its own terms are checked
  e.gripper_penetration = true;
  e.penetration_max_um = 25;
  e.penetration_rate_per_s = 0.5;
  w.setEmbryo(e);
  ASSERT_TRUE(w.placeProbeTipUm({-700 - 3 + 60, 0, 700}).ok());  // 60 um geometric indentation
  rig->run(10.0, 0.01);
  EXPECT_NEAR(w.contact().embryo_indentation_um, 60 - 25 * (1 - std::exp(-0.5 * 10.0)), 0.05);
}

// Where the embryo is not (4.40) (issue 11 item 4). Each term on its own, against the truth.

// Relaxation (a standard linear solid's Maxwell branch): pressed and held, the force decays by
// e^(-t/tau) toward k1 x + k2 x^3, the branch's part of it exactly so.
TEST(SimEmbryo, RelaxationDecaysTheForceAtAHeldIndentation) {
  auto rig = makeRig(emptySceneIdealStages());
  SimWorld& w = rig->world();
  EmbryoSpec e = EmbryoSpec::modelOnly();
  e.relax_k_uN_per_um = 0.3;
  e.relax_tau_s = 4.0;
  w.setEmbryo(e);
  ASSERT_TRUE(w.placeProbeTipUm({-700 - 3 - 5, 0, 700}).ok());
  std::vector<double> v{20, 0, 0};
  ASSERT_TRUE(rig->stage("probe").setVelocityUmS(v).ok());
  rig->run(3.0, 0.01);  // 55 um in at 20 um/s
  std::vector<double> stop{0, 0, 0};
  ASSERT_TRUE(rig->stage("probe").setVelocityUmS(stop).ok());
  rig->run(0.2, 0.01);  // stopped and settled
  const ContactTruth a = w.contact();
  const double x = a.embryo_indentation_um;
  ASSERT_GT(x, 40.0);
  // At 20 um/s for 2.75 s the branch reached kr tau v (1 - e^(-t/tau)) = 12 uN or so.
  EXPECT_GT(a.embryo_relaxation_force_uN, 5.0);
  const double elastic = e.k1_uN_per_um * x + e.k2_uN_per_um3 * x * x * x;
  EXPECT_NEAR(a.embryo_force_uN, elastic + a.embryo_relaxation_force_uN, 1e-6 * elastic);
  rig->run(4.0, 0.01);  // one time constant
  const ContactTruth b = w.contact();
  EXPECT_NEAR(b.embryo_indentation_um, x, 1e-6);
  EXPECT_NEAR(b.embryo_relaxation_force_uN, a.embryo_relaxation_force_uN * std::exp(-1.0),
              1e-6 * a.embryo_relaxation_force_uN);
  EXPECT_NEAR(b.embryo_force_uN, elastic + b.embryo_relaxation_force_uN, 1e-6 * elastic);
  EXPECT_LT(b.embryo_force_uN, a.embryo_force_uN - 0.5 * a.embryo_relaxation_force_uN);
}

// The permanent set (5.2's offset): after a press to 60 um the rest surface stays set_fraction of
// it inward, so the force is zero before the probe is back where contact began, and the force
// beyond the set is the model's of the indentation measured from it.
TEST(SimEmbryo, APermanentSetLeavesTheMembraneShortOfItsStart) {
  auto rig = makeRig(emptySceneIdealStages());
  SimWorld& w = rig->world();
  EmbryoSpec e = EmbryoSpec::modelOnly();
  e.set_fraction = 0.1;
  w.setEmbryo(e);
  ASSERT_TRUE(w.placeProbeTipUm({-700 - 3 + 60, 0, 700}).ok());
  rig->run(0.1, 0.01);
  const double peak = w.contact().embryo_indentation_um;
  EXPECT_NEAR(peak, 60.0, 0.01);
  EXPECT_NEAR(w.contact().embryo_set_um, 0.1 * peak, 1e-9);
  ASSERT_TRUE(w.placeProbeTipUm({-700 - 3 + 20, 0, 700}).ok());
  rig->run(0.1, 0.01);
  ContactTruth ct = w.contact();
  const double xe = ct.embryo_indentation_um - 0.1 * peak;
  EXPECT_NEAR(ct.embryo_set_um, 0.1 * peak, 1e-9);  // it does not recover
  EXPECT_NEAR(ct.embryo_force_uN, e.k1_uN_per_um * xe + e.k2_uN_per_um3 * xe * xe * xe, 1e-6);
  ASSERT_TRUE(w.placeProbeTipUm({-700 - 3 + 4, 0, 700}).ok());  // 4 um in: inside the set
  rig->run(0.1, 0.01);
  ct = w.contact();
  EXPECT_NEAR(ct.embryo_indentation_um, 4.0, 0.01);
  EXPECT_EQ(ct.embryo_force_uN, 0.0);
}

// The Hertz-like onset: a few tenths of a um in, the rounded tip's force is Hertz's
// (4/3) E* sqrt(R_eff) x^1.5, well below k1 x; a blunter tip has a shorter onset; far in, the
// force is k1 x less the onset's half length.
TEST(SimEmbryo, ContactOnsetIsHertzianAndDependsOnTheTipRadius) {
  EmbryoSpec e = EmbryoSpec::modelOnly();
  e.chorion_modulus_MPa = 1.5;
  const double estar = 1.5 / 0.75, R = 700;
  double onset[2] = {0, 0};
  const double radii[2] = {3.0, 12.0};
  for (int k = 0; k < 2; ++k) {
    nlohmann::json cfg = emptySceneIdealStages();
    cfg["probe"] = {{"contact_radius_um", radii[k]}};
    auto rig = makeRig(cfg);
    SimWorld& w = rig->world();
    w.setEmbryo(e);
    const double rc = radii[k];
    const double reff = rc * R / (rc + R);
    const double x0 = std::pow(3 * e.k1_uN_per_um / (4 * estar * std::sqrt(reff)), 2);
    ASSERT_TRUE(w.placeProbeTipUm({-700 - rc + 0.1 * x0, 0, 700}).ok());
    rig->run(0.1, 0.01);
    ContactTruth ct = w.contact();
    onset[k] = ct.embryo_onset_um;
    EXPECT_NEAR(ct.embryo_onset_um, x0, 1e-9 * x0);
    const double x = ct.embryo_indentation_um;
    ASSERT_GT(x, 0.05 * x0);
    const double hertz = 4.0 / 3.0 * estar * std::sqrt(reff) * std::pow(x, 1.5);
    // x^1.5 / sqrt(x + x0) against x^1.5 / sqrt(x0): within 5 % at x = x0 / 10.
    EXPECT_NEAR(ct.embryo_force_uN, hertz, 0.05 * hertz) << "tip " << rc;
    EXPECT_LT(ct.embryo_force_uN, 0.4 * e.k1_uN_per_um * x);
    ASSERT_TRUE(w.placeProbeTipUm({-700 - rc + 80, 0, 700}).ok());
    rig->run(0.1, 0.01);
    ct = w.contact();
    const double xf = ct.embryo_indentation_um;
    EXPECT_NEAR(ct.embryo_force_uN,
                e.k1_uN_per_um * (xf - 0.5 * x0) + e.k2_uN_per_um3 * xf * xf * xf,
                0.03 * e.k1_uN_per_um * x0);
  }
  EXPECT_LT(onset[1], 0.5 * onset[0]);  // the blunter tip
}

// The force sensor's own error: noise, drift and resolution off, a membrane pressed in and out;
// the reading is the true force plus the quadratic nonlinearity, lagging by half the hysteresis
// loop's width once the force has moved a few widths, below on loading and above on unloading.
TEST(SimForce, NonlinearityAndHysteresisShowInTheReading) {
  nlohmann::json cfg = emptySceneIdealStages();
  cfg["force"] = {{"probe",
                   {{"drift_uN_per_s", 0},
                    {"resolution_uN", 0},
                    {"nonlinearity_fs", 0.003},
                    {"hysteresis_fs", 0.002}}}};
  auto rig = makeRig(cfg);
  SimWorld& w = rig->world();
  w.setNoise(false);
  EmbryoSpec e = EmbryoSpec::modelOnly();
  w.setEmbryo(e);
  ASSERT_TRUE(w.placeProbeTipUm({-700 - 3 - 5, 0, 700}).ok());
  rig->run(0.1, 0.001);
  ASSERT_TRUE(rig->force("probe").tare().ok());
  const double range = 2000, hw = 0.5 * 0.002 * range;
  auto expectLag = [&](double sign, const char* phase) {
    rig->run(0.001, 0.001);
    const double ft = w.contact().probe_force_uN;
    const double reading = rig->force("probe").latestSample()->force_uN;
    const double lin = ft + 0.003 * ft * std::abs(ft) / range;
    EXPECT_NEAR(reading - lin, -sign * hw, 0.05 * hw) << phase << " at " << ft << " uN";
    return ft;
  };
  std::vector<double> in{40, 0, 0}, out{-40, 0, 0};
  ASSERT_TRUE(rig->stage("probe").setVelocityUmS(in).ok());
  rig->run(3.0, 0.001);
  const double f_in = expectLag(+1.0, "loading");
  ASSERT_GT(f_in, 500.0);
  ASSERT_TRUE(rig->stage("probe").setVelocityUmS(out).ok());
  rig->run(1.0, 0.001);
  const double f_out = expectLag(-1.0, "unloading");
  ASSERT_GT(f_out, 100.0);
  // The nonlinearity at the largest force: its share of the reading against the truth.
  EXPECT_GT(0.003 * f_in * f_in / range, 0.5);
}

TEST(SimForce, SamplesAt1kHzWithResolutionNoiseAndTare) {
  auto rig = makeRig(emptyScene());
  ForceSensor& f = rig->force("gripper");
  rig->run(0.5, 0.01);
  auto s = *f.takeSamples();
  EXPECT_EQ(s.size(), 501u);  // t = 0, 1, ..., 500 ms
  for (std::size_t i = 1; i < s.size(); ++i) {
    EXPECT_EQ((s[i].t - s[i - 1].t).count(), 1000000);
  }
  double mean = 0;
  for (auto& x : s) {
    mean += x.force_uN / static_cast<double>(s.size());
    double steps = x.force_uN / 0.01;
    EXPECT_NEAR(steps, std::round(steps), 1e-6);  // quantised to the resolution
  }
  EXPECT_NEAR(mean, 0.0, 0.01);
  EXPECT_TRUE(f.tare().ok());
}

}  // namespace
}  // namespace umanip::sim::test
