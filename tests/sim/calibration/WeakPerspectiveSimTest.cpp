// SPDX-License-Identifier: GPL-3.0-or-later
// The weak-perspective calibration against the simulator's own projection: two independent
// implementations of the one camera convention (devices/sim/SimWorld.h and
// core/calibration/WeakPerspective.h). Grids of world points go through
// SimWorld::projectUnbounded, and the calibration must give back cameraTruth(): M, kappa1, the
// three angles, t_x and t_y, for the fine and coarse top cameras and the side camera.
#include <cmath>
#include <cstdio>
#include <numbers>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "app/DefaultConfig.h"
#include "core/calibration/Rotation.h"
#include "core/calibration/WeakPerspective.h"
#include "devices/sim/SimWorld.h"

namespace umanip::calib {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

nlohmann::json shippedSimConfig() {
  return nlohmann::json::parse(kDefaultWorkstationConfigJson)["sim"];
}

std::shared_ptr<sim::SimWorld> makeWorld(nlohmann::json config = shippedSimConfig()) {
  auto w = sim::SimWorld::create(config, 11);
  EXPECT_TRUE(w) << (w ? "" : w.error().toString());
  return w ? *w : nullptr;
}

/// Points of the grid origin + i * a + j * b that the camera sees (bounded project), with where
/// the simulator projects them (projectUnbounded, the same value without the bounds test).
std::vector<Correspondence> observe(const sim::SimWorld& w, const std::string& cam,
                                    const Eigen::Vector3d& origin, const Eigen::Vector3d& a,
                                    const Eigen::Vector3d& b, int na, int nb) {
  std::vector<Correspondence> out;
  for (int j = 0; j < nb; ++j) {
    for (int i = 0; i < na; ++i) {
      const Eigen::Vector3d p = origin + i * a + j * b;
      if (!w.project(cam, p)) {
        continue;
      }
      const auto px = w.projectUnbounded(cam, p);
      out.push_back({p, Eigen::Vector2d(px->u_px, px->v_px)});
    }
  }
  return out;
}

CalibrationOptions optionsFor(const sim::CameraTruth& t) {
  CalibrationOptions o;
  o.pixel_um = t.pixel_um;
  o.cx_px = 0.5 * (t.width - 1);
  o.cy_px = 0.5 * (t.height - 1);
  return o;
}

void expectTruth(const CalibrationResult& r, const sim::CameraTruth& t, const std::string& what) {
  const WeakPerspectiveModel& m = r.model;
  const Eigen::Vector3d a = m.anglesDeg();
  EXPECT_NEAR(m.M, t.M, 1e-9 * t.M) << what;
  EXPECT_NEAR(m.kappa1_per_um2, t.kappa1_per_um2, 1e-6 * std::abs(t.kappa1_per_um2)) << what;
  // Angles modulo 360 (the side camera's alpha = 180.4 comes back as -179.6).
  EXPECT_NEAR(std::remainder(a(0) - t.alpha_deg, 360.0), 0.0, 1e-7) << what << ": alpha";
  EXPECT_NEAR(std::remainder(a(1) - t.beta_deg, 360.0), 0.0, 1e-7) << what << ": beta";
  EXPECT_NEAR(std::remainder(a(2) - t.gamma_deg, 360.0), 0.0, 1e-7) << what << ": gamma";
  EXPECT_NEAR(m.tx_um, t.tx_um, 1e-6) << what;
  EXPECT_NEAR(m.ty_um, t.ty_um, 1e-6) << what;
  EXPECT_NEAR(m.umPerPx(), t.um_per_px, 1e-9 * t.um_per_px) << what;
  EXPECT_LT(r.reprojection.max_px, 1e-8) << what;
  std::printf(
      "[ measured ] %s: %zu points, |dM|/M %.1e, dkappa1 %.1e /um^2, dangles (%.1e, %.1e, %.1e) "
      "deg, dt (%.1e, %.1e) um, reprojection max %.1e px, %d LM steps\n",
      what.c_str(), r.reprojection.errors_px.size(), std::abs(m.M - t.M) / t.M,
      m.kappa1_per_um2 - t.kappa1_per_um2, std::remainder(a(0) - t.alpha_deg, 360.0),
      a(1) - t.beta_deg, a(2) - t.gamma_deg, m.tx_um - t.tx_um, m.ty_um - t.ty_um,
      r.reprojection.max_px, r.iterations);
}

TEST(WeakPerspectiveSimTest, FineCameraFromTheGlassAndFromTwoHeights) {
  auto w = makeWorld();
  ASSERT_TRUE(w);
  const sim::CameraTruth t = w->cameraTruth("fine");
  ASSERT_NEAR(t.M, 3.6, 1e-12) << "the shipped config: zoom 3";
  const Eigen::Vector3d x(110, 0, 0), y(0, 110, 0);
  const auto glass = observe(*w, "fine", {-550, -440, 0}, x, y, 11, 9);
  ASSERT_EQ(glass.size(), 99u);
  auto flat = calibrateWeakPerspective(glass, optionsFor(t));
  ASSERT_TRUE(flat) << flat.error().message();
  EXPECT_TRUE(flat->coplanar);
  expectTruth(*flat, t, "fine, glass pattern z = 0");

  auto deep = glass;
  for (const Correspondence& c : observe(*w, "fine", {-495, -385, 120}, x, y, 10, 8)) {
    deep.push_back(c);
  }
  auto r = calibrateWeakPerspective(deep, optionsFor(t));
  ASSERT_TRUE(r) << r.error().message();
  EXPECT_FALSE(r->coplanar);
  expectTruth(*r, t, "fine, virtual pattern on z = 0 and 120");
}

TEST(WeakPerspectiveSimTest, FineCameraAtAnotherZoom) {
  nlohmann::json config = shippedSimConfig();
  config["zoom_focus"]["zoom"] = 1.5;
  auto w = makeWorld(config);
  ASSERT_TRUE(w);
  const sim::CameraTruth t = w->cameraTruth("fine");
  ASSERT_NEAR(t.M, 1.8, 1e-12);
  auto r = calibrateWeakPerspective(
      observe(*w, "fine", {-1000, -800, 0}, {200, 0, 0}, {0, 200, 0}, 11, 9), optionsFor(t));
  ASSERT_TRUE(r) << r.error().message();
  expectTruth(*r, t, "fine at zoom 1.5, glass pattern");
}

TEST(WeakPerspectiveSimTest, CoarseCamera) {
  auto w = makeWorld();
  ASSERT_TRUE(w);
  const sim::CameraTruth t = w->cameraTruth("coarse");
  const Eigen::Vector3d x(250, 0, 0), y(0, 250, 0);
  const auto glass = observe(*w, "coarse", {-1500, -1000, 0}, x, y, 13, 9);
  ASSERT_GE(glass.size(), 100u);
  auto flat = calibrateWeakPerspective(glass, optionsFor(t));
  ASSERT_TRUE(flat) << flat.error().message();
  expectTruth(*flat, t, "coarse, glass pattern");
  auto deep = glass;
  for (const Correspondence& c : observe(*w, "coarse", {-1375, -875, 300}, x, y, 12, 8)) {
    deep.push_back(c);
  }
  auto r = calibrateWeakPerspective(deep, optionsFor(t));
  ASSERT_TRUE(r) << r.error().message();
  EXPECT_FALSE(r->coplanar);
  expectTruth(*r, t, "coarse, two heights");
}

TEST(WeakPerspectiveSimTest, SideCameraFromAPatternInTheXZPlane) {
  auto w = makeWorld();
  ASSERT_TRUE(w);
  const sim::CameraTruth t = w->cameraTruth("side");
  // A virtual pattern traced in the plane y = 0 (the side camera's focal plane).
  const auto plane = observe(*w, "side", {-1000, 0, 0}, {200, 0, 0}, {0, 0, 100}, 11, 10);
  ASSERT_GE(plane.size(), 80u);
  // The two tilt branches of a plane are mirror images about the plane's normal, so a prior
  // exactly along the normal (the ideal mounting alpha 180, beta 0, gamma -90) cannot choose; a
  // prior is useful when it knows which way the camera leans: here the mounting within a degree
  // (the truth is 180.4, -1.2, -90.6).
  CalibrationOptions o = optionsFor(t);
  o.prior_R = rotationFromAngles(180.0 * kDeg, -1.0 * kDeg, -91.0 * kDeg);
  auto r = calibrateWeakPerspective(plane, o);
  ASSERT_TRUE(r) << r.error().message();
  EXPECT_TRUE(r->coplanar);
  expectTruth(*r, t, "side, x-z plane, prior = mounting within 1 deg");

  // The other branch fits the plane as well (it is what the r13 >= 0 rule in the plane's frame
  // picks here): the tilt mirrored about the normal y, beta and gamma + 90 change sign.
  CalibrationOptions no_prior = optionsFor(t);
  auto other = calibrateWeakPerspective(plane, no_prior);
  ASSERT_TRUE(other) << other.error().message();
  EXPECT_LT(other->reprojection.max_px, 1e-8);
  EXPECT_NEAR(other->model.M, t.M, 1e-9 * t.M);
  EXPECT_NEAR(other->model.anglesDeg()(1), -t.beta_deg, 1e-3);
  EXPECT_NEAR(other->model.anglesDeg()(2) + 90.0, -(t.gamma_deg + 90.0), 1e-3);

  // Two planes (y = 0 and y = 150): the tilt sign is observed, no prior needed.
  auto deep = plane;
  for (const Correspondence& c :
       observe(*w, "side", {-900, 150, 50}, {200, 0, 0}, {0, 0, 100}, 10, 9)) {
    deep.push_back(c);
  }
  auto r3 = calibrateWeakPerspective(deep, no_prior);
  ASSERT_TRUE(r3) << r3.error().message();
  EXPECT_FALSE(r3->coplanar);
  expectTruth(*r3, t, "side, two planes, no prior");
}

}  // namespace
}  // namespace umanip::calib
