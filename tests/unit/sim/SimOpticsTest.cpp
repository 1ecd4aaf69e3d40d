// SPDX-License-Identifier: GPL-3.0-or-later
// Optics of the simulator: projection honesty (centroid vs project()), blur vs defocus, focus
// curves, the camera model convention, determinism of frames.
#include <algorithm>
#include <cmath>

#include <gtest/gtest.h>

#include "tests/unit/sim/SimTestUtil.h"

namespace umanip::sim::test {
namespace {

/// Intensity-moment centre of the sphere's transmission: the render with the sphere divided by
/// the same render without it (flat-field correction), weights |1 - ratio|. Backlit objects
/// multiply the light, so the ratio removes vignetting and the side view's glass band.
ImagePoint momentCentre(const cv::Mat& with, const cv::Mat& without, cv::Rect roi) {
  roi &= cv::Rect(0, 0, with.cols, with.rows);
  double sw = 0, su = 0, sv = 0;
  for (int y = roi.y; y < roi.y + roi.height; ++y) {
    for (int x = roi.x; x < roi.x + roi.width; ++x) {
      double d = std::abs(1.0 - static_cast<double>(with.at<std::uint8_t>(y, x)) /
                                    static_cast<double>(without.at<std::uint8_t>(y, x)));
      sw += d;
      su += d * x;
      sv += d * y;
    }
  }
  return {su / sw, sv / sw};
}

class IsolatedSphere : public ::testing::Test {
 protected:
  void SetUp() override {
    // The lamp held steady: these tests compare renders seconds apart, and the backlight's slow
    // flicker (1 %, SimBenchOpticsTest) would move their energies by 2 %.
    rig = makeRig({{"scene", {{"dust_count", 0}}}, {"optics", {{"flicker_fraction", 0.0}}}});
    ASSERT_TRUE(rig);
    rig->world().setToolsVisible(false);
  }
  std::unique_ptr<Rig> rig;
};

TEST_F(IsolatedSphere, ProjectedCentreMatchesIntensityMomentsWithin005Px) {
  SimWorld& w = rig->world();
  for (const char* cam : {"fine", "coarse", "side"}) {
    for (auto [x, y, d] : {std::tuple{0.0, 0.0, 70.0}, std::tuple{123.37, -87.61, 70.0},
                           std::tuple{-311.2, 201.9, 40.0}, std::tuple{57.05, 33.3, 20.0}}) {
      w.setSpheres({});
      cv::Mat bg = w.renderNow(cam, false);
      w.setSpheres({{x, y, d}});
      cv::Mat img = w.renderNow(cam, false);
      auto truth = w.spheres().at(0);
      auto p = w.project(cam, Eigen::Vector3d(truth.x_um, truth.y_um, truth.z_um));
      ASSERT_TRUE(p) << cam;
      double r_px = 0.5 * d / w.cameraTruth(cam).um_per_px;
      int half = static_cast<int>(std::ceil(1.6 * r_px + 14));
      cv::Rect roi(static_cast<int>(p->u_px) - half, static_cast<int>(p->v_px) - half, 2 * half + 1,
                   2 * half + 1);
      ImagePoint m = momentCentre(img, bg, roi);
      EXPECT_NEAR(m.u_px, p->u_px, 0.05) << cam << " sphere at " << x << "," << y << " d=" << d;
      EXPECT_NEAR(m.v_px, p->v_px, 0.05) << cam << " sphere at " << x << "," << y << " d=" << d;
    }
  }
}

TEST_F(IsolatedSphere, SphereLooksBackLitDarkRimBrightCentre) {
  SimWorld& w = rig->world();
  w.setSpheres({{0, 0, 70}});
  cv::Mat img = w.renderNow("fine", false);
  auto p = *w.project("fine", {0, 0, 35});
  int u = static_cast<int>(std::lround(p.u_px)), v = static_cast<int>(std::lround(p.v_px));
  double r_px = 35 / w.cameraTruth("fine").um_per_px;
  int centre = img.at<std::uint8_t>(v, u);
  int rim = img.at<std::uint8_t>(v, u + static_cast<int>(0.88 * r_px));
  int bg = img.at<std::uint8_t>(v, u + static_cast<int>(2.5 * r_px));
  EXPECT_NEAR(bg, 235, 6);
  EXPECT_GT(centre, bg);
  EXPECT_LT(rim, 90);
}

TEST_F(IsolatedSphere, BlurGrowsMonotonicallyWithDefocus) {
  SimWorld& w = rig->world();
  w.setSpheres({{0, 0, 70}});
  auto zf = rig->ws.devices.zoomFocus;
  std::vector<double> energy;
  for (double dz : {0.0, 25.0, 50.0, 100.0, 200.0, 400.0, 800.0}) {
    ASSERT_TRUE(zf->setFocusUm(35 + dz).ok());
    rig->run(1.0);  // the focus drive needs time
    ASSERT_NEAR(*zf->focusUm(), 35 + dz, 1e-9);
    cv::Mat img = w.renderNow("fine", false);
    auto p = *w.project("fine", {0, 0, 35});
    cv::Rect roi(static_cast<int>(p.u_px) - 80, static_cast<int>(p.v_px) - 80, 161, 161);
    energy.push_back(gradientEnergy(img, roi));
  }
  for (std::size_t i = 1; i < energy.size(); ++i) {
    EXPECT_LT(energy[i], energy[i - 1]) << "defocus step " << i;
  }
}

TEST_F(IsolatedSphere, FocusCurvesAreUnimodalNearFocus) {
  SimWorld& w = rig->world();
  w.setSpheres({{-200, -100, 70}, {150, 120, 70}, {300, -200, 70}});
  auto zf = rig->ws.devices.zoomFocus;
  std::vector<double> ten, lap, nvar, zs;
  for (double z = -265; z <= 335; z += 20) {
    ASSERT_TRUE(zf->setFocusUm(z).ok());
    rig->run(1.0);
    cv::Mat img = w.renderNow("fine", false);
    cv::Rect all(0, 0, img.cols, img.rows);
    ten.push_back(gradientEnergy(img, all));
    lap.push_back(laplacianEnergy(img, all));
    nvar.push_back(normalizedVariance(img, all));
    zs.push_back(z);
  }
  for (const auto* curve : {&ten, &lap, &nvar}) {
    EXPECT_TRUE(unimodal(*curve));
    auto peak = std::max_element(curve->begin(), curve->end()) - curve->begin();
    EXPECT_NEAR(zs[peak], 35, 20);  // the spheres' equators
  }
}

TEST(SimOptics, CameraModelConventionAndDistortion) {
  auto rig = makeRig({{"cameras",
                       {{"fine",
                         {{"alpha_deg", 30.0},
                          {"beta_deg", 0.0},
                          {"gamma_deg", 0.0},
                          {"tx_um", 0.0},
                          {"ty_um", 0.0},
                          {"kappa1_per_um2", 0.0}}}}}});
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  CameraTruth t = w.cameraTruth("fine");
  EXPECT_DOUBLE_EQ(t.M, 1.2 * 3.0);
  // R = Rz(alpha): world (100, 0) maps to objective (100 cos a, 100 sin a).
  auto p = *w.projectUnbounded("fine", {100, 0, 0});
  double cx = 511.5, cy = 383.5, s = t.M / t.pixel_um;
  EXPECT_NEAR(p.u_px, cx + s * 100 * std::cos(30 * M_PI / 180), 1e-9);
  EXPECT_NEAR(p.v_px, cy + s * 100 * std::sin(30 * M_PI / 180), 1e-9);
  // Distortion: u' = u (1 + k r^2) with (u, v) the distorted sensor coordinates.
  auto rig2 = makeRig({{"cameras",
                        {{"fine",
                          {{"kappa1_per_um2", 1e-9},
                           {"alpha_deg", 0.0},
                           {"beta_deg", 0.0},
                           {"gamma_deg", 0.0},
                           {"tx_um", 0.0},
                           {"ty_um", 0.0}}}}}});
  auto q = *rig2->world().projectUnbounded("fine", {400, 300, 0});
  double u = (q.u_px - cx) * t.pixel_um, v = (q.v_px - cy) * t.pixel_um;
  double r2 = u * u + v * v;
  EXPECT_NEAR(u * (1 + 1e-9 * r2), t.M * 400, 1e-6);
  EXPECT_NEAR(v * (1 + 1e-9 * r2), t.M * 300, 1e-6);
  EXPECT_FALSE(w.project("fine", {5000, 0, 0}).has_value());  // outside the image
}

TEST(SimOptics, SideCameraSeesTheXzPlaneUpright) {
  auto rig = makeRig();
  SimWorld& w = rig->world();
  auto a = *w.projectUnbounded("side", {0, 0, 0});
  auto up = *w.projectUnbounded("side", {0, 0, 100});
  auto deep = *w.projectUnbounded("side", {0, 100, 0});
  EXPECT_LT(up.v_px, a.v_px - 30);    // +z is up in the image
  EXPECT_NEAR(deep.u_px, a.u_px, 5);  // y is (nearly) the viewing direction
  EXPECT_NEAR(w.cameraTruth("side").M, 1.9, 1e-12);
  EXPECT_NEAR(w.cameraTruth("side").gamma_deg, -90.6, 1e-12);
}

TEST(SimOptics, ZoomChangesMagnificationContinuously) {
  auto rig = makeRig();
  auto zf = rig->ws.devices.zoomFocus;
  ASSERT_TRUE(zf->setZoom(6.0).ok());
  rig->run(0.5);
  double m_mid = rig->world().cameraTruth("fine").M;
  EXPECT_TRUE(zf->zoomMoving());
  EXPECT_GT(m_mid, 1.2 * 3.0 + 0.1);
  EXPECT_LT(m_mid, 1.2 * 6.0 - 0.1);
  rig->run(2.0);
  EXPECT_FALSE(zf->zoomMoving());
  EXPECT_NEAR(rig->world().cameraTruth("fine").M, 7.2, 1e-9);
  EXPECT_EQ(zf->setZoom(12.0).code(), ErrorCode::OutOfRange);
}

TEST(SimOptics, SameSeedSameBytesDifferentSeedDifferentNoise) {
  auto a = makeRig({}, 11, true);
  auto b = makeRig({}, 11, true);
  auto c = makeRig({}, 12, true);
  std::vector<double> v{80, 20, 0};
  for (auto* r : {a.get(), b.get(), c.get()}) {
    ASSERT_TRUE(r->stage("probe").setVelocityUmS(v).ok());
    r->run(0.2);
  }
  for (const char* cam : {"fine", "coarse", "side"}) {
    auto fa = a->camera(cam).latestFrame();
    auto fb = b->camera(cam).latestFrame();
    auto fc = c->camera(cam).latestFrame();
    ASSERT_TRUE(fa && fb && fc) << cam;
    EXPECT_EQ(fa->sequence, fb->sequence);
    EXPECT_EQ(fa->timestamp, fb->timestamp);
    EXPECT_EQ(cv::norm(fa->image, fb->image, cv::NORM_INF), 0.0) << cam;
    EXPECT_GT(cv::norm(fa->image, fc->image, cv::NORM_L1), 0.0) << cam;
  }
  auto sa = *a->force("probe").takeSamples();
  auto sb = *b->force("probe").takeSamples();
  ASSERT_EQ(sa.size(), sb.size());
  for (std::size_t i = 0; i < sa.size(); ++i) {
    EXPECT_EQ(sa[i].force_uN, sb[i].force_uN);
    EXPECT_EQ(sa[i].t, sb[i].t);
  }
}

TEST(SimOptics, RenderNowDrawsFreshNoiseEachCallLikeACamera) {
  auto a = makeRig({}, 11, true);
  auto b = makeRig({}, 11, true);
  const cv::Mat a1 = a->world().renderNow("fine", true);
  const cv::Mat a2 = a->world().renderNow("fine", true);
  EXPECT_GT(cv::norm(a1, a2, cv::NORM_L1), 0.0);  // same time, new noise
  EXPECT_EQ(cv::norm(a->world().renderNow("fine", false), a->world().renderNow("fine", false),
                     cv::NORM_INF),
            0.0);  // no noise: the same scene
  // Deterministic for the seed and the sequence of calls.
  const cv::Mat b1 = b->world().renderNow("fine", true);
  const cv::Mat b2 = b->world().renderNow("fine", true);
  EXPECT_EQ(cv::norm(a1, b1, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(a2, b2, cv::NORM_INF), 0.0);
}

TEST(SimOptics, NoiseHasTheConfiguredLevel) {
  auto rig = makeRig({{"scene", {{"sphere_count", 0}, {"cluster_count", 0}, {"dust_count", 0}}}});
  rig->world().setToolsVisible(false);
  cv::Mat clean = rig->world().renderNow("fine", false);
  cv::Mat noisy = rig->world().renderNow("fine", true);
  cv::Mat d;
  cv::subtract(noisy, clean, d, cv::noArray(), CV_32F);
  cv::Scalar mean, sd;
  cv::meanStdDev(d, mean, sd);
  // shot: sqrt(235 / 40) = 2.42 DN, read 1 DN -> 2.62 DN
  EXPECT_NEAR(sd[0], std::sqrt(235.0 / 40.0 + 1.0), 0.15);
  EXPECT_NEAR(mean[0], 0.0, 0.05);
}

}  // namespace
}  // namespace umanip::sim::test
