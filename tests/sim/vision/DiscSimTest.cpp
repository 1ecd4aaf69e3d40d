// SPDX-License-Identifier: GPL-3.0-or-later
// The chorion's ring (vision::detectDisc) in the simulated top (fine) and side views of the
// shipped embryo workstation, against the simulator's truth: the projection of the embryo's centre
// (at the equator's height) and its radius in px (SimWorld::truthJson). The embryo is moved about
// the views (the yolk is off-centre: the ring, not the yolk, must give the centre). Shot and read
// noise on, the shipped optics (defocus: the focal plane is not at the equator in the fine view).
// The tolerance: 4 of the detector's own standard errors (from its ring points' scatter) plus
// 0.25 px for what that scatter does not hold (the ring's blur is not symmetric where the yolk's
// edge is near it).
#include <chrono>
#include <cmath>
#include <fstream>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "core/vision/Disc.h"
#include "devices/sim/SimWorld.h"

namespace umanip::vision {
namespace {

nlohmann::json embryoSim() {
  std::ifstream in(std::string(UMANIP_SOURCE_DIR) + "/resources/configs/embryo.sim.json");
  return nlohmann::json::parse(in).at("sim");
}

struct Case {
  const char* camera;
  double dx_um, dy_um;  ///< the embryo moved from the config's place
};

class DiscSim : public ::testing::TestWithParam<Case> {};

TEST_P(DiscSim, FindsTheChorionsCentre) {
  const Case c = GetParam();
  auto w = sim::SimWorld::create(embryoSim(), 7);
  ASSERT_TRUE(w) << w.error().message();
  auto spec = sim::sceneEmbryoFromConfig(embryoSim());
  ASSERT_TRUE(spec);
  sim::EmbryoSpec e = spec->spec;
  e.x_um += c.dx_um;
  e.y_um += c.dy_um;
  (*w)->setEmbryo(e);
  ASSERT_TRUE((*w)->advanceTo((*w)->now() + std::chrono::milliseconds(1)));
  const cv::Mat img = (*w)->renderNow(c.camera, true);
  const nlohmann::json truth = (*w)->truthJson(c.camera).at("embryo");
  const double um_per_px = (*w)->cameraTruth(c.camera).um_per_px;
  DiscOptions o;
  o.min_radius_px = 550.0 / um_per_px;  // the chorion's expected size: 1.1 to 1.8 mm
  o.max_radius_px = 900.0 / um_per_px;
  auto d = detectDisc(img, o);
  ASSERT_TRUE(d) << d.error().message();
  const double tol = 4.0 * d->sigma_px + 0.25;
  EXPECT_NEAR(d->u_px, truth.at("u_px").get<double>(), tol) << c.camera;
  EXPECT_NEAR(d->v_px, truth.at("v_px").get<double>(), tol) << c.camera;
  // The radius: within 2 px (a defocused ring beside the slightly darker fluid inside it has its
  // minimum pulled inward; the centre, which the alignment uses, is not moved by that).
  EXPECT_NEAR(d->radius_px, truth.at("radius_px").get<double>(), 2.0) << c.camera;
  RecordProperty("centre_error_px",
                 std::to_string(std::hypot(d->u_px - truth.at("u_px").get<double>(),
                                           d->v_px - truth.at("v_px").get<double>())));
  std::printf(
      "%s (%+.0f, %+.0f) um: centre error (%+.3f, %+.3f) px, sigma %.3f px, radius %.2f "
      "(true %.2f) px, %d points, rms %.3f px\n",
      c.camera, c.dx_um, c.dy_um, d->u_px - truth.at("u_px").get<double>(),
      d->v_px - truth.at("v_px").get<double>(), d->sigma_px, d->radius_px,
      truth.at("radius_px").get<double>(), d->points, d->rms_px);
}

INSTANTIATE_TEST_SUITE_P(Views, DiscSim,
                         ::testing::Values(Case{"fine", 0, 0}, Case{"fine", 60, -40},
                                           Case{"side", 0, 0}, Case{"side", -80, 30},
                                           Case{"coarse", 0, 0}));

TEST(Disc, RefusesBadOptionsAndImages) {
  DiscOptions o;
  EXPECT_FALSE(checkDiscOptions(o));  // no radius range
  o.min_radius_px = 100;
  o.max_radius_px = 50;
  EXPECT_FALSE(checkDiscOptions(o));
  o.max_radius_px = 200;
  EXPECT_TRUE(checkDiscOptions(o));
  EXPECT_FALSE(detectDisc(cv::Mat(), o));
  EXPECT_FALSE(detectDisc(cv::Mat(100, 100, CV_32F, cv::Scalar(0)), o));
  // A blank image has no disc.
  EXPECT_FALSE(detectDisc(cv::Mat(480, 640, CV_8U, cv::Scalar(200)), o));
}

}  // namespace
}  // namespace umanip::vision
