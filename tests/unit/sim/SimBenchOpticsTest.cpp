// SPDX-License-Identifier: GPL-3.0-or-later
// The optics and scene errors of a real bench (issue 11, resources/configs/SOURCES.md): uneven
// illumination and slow flicker, fixed-pattern noise, field curvature, the spread of bead sizes,
// dust that drifts. Each shows in the truth and in the images, measured with image statistics that
// are not the renderer's formulas; each test isolates its source where another would blur it.
#include <cmath>
#include <numbers>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "devices/sim/WorldState.h"
#include "tests/unit/sim/SimTestUtil.h"

namespace umanip::sim::test {
namespace {

nlohmann::json emptyScene() {
  return {{"scene", {{"sphere_count", 0}, {"cluster_count", 0}, {"dust_count", 0}}}};
}

cv::Mat frameF(SimWorld& w, bool noise = false) {
  cv::Mat f;
  w.renderNow("fine", noise).convertTo(f, CV_32F);
  return f;
}

double meanOf(const cv::Mat& f, cv::Rect r) {
  return cv::mean(f(r))[0];
}

TEST(SimBenchOptics, TheIlluminationFallsOffAcrossTheFieldAndFlickersSlowly) {
  nlohmann::json sim = emptyScene();
  sim["cameras"] = {{"fine", {{"illumination_tilt", {0.05, -0.03}}, {"vignetting", 0.0}}}};
  sim["optics"] = {{"flicker_fraction", 0.01}, {"flicker_period_s", 7}};
  auto rig = makeRig(sim);
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  w.setToolsVisible(false);
  const cv::Mat f = frameF(w);
  // Columns near the left and right edges, rows near the top and bottom edges: the tilt's ratio.
  const double left = meanOf(f, {0, 300, 20, 168}), right = meanOf(f, {1004, 300, 20, 168});
  const double top = meanOf(f, {412, 0, 200, 20}), bottom = meanOf(f, {412, 748, 200, 20});
  const double lx = (1003.5 - 511.5) / 511.5;  // the windows' centres, relative to the half-width
  const double ly = (757.5 - 383.5) / 383.5;
  EXPECT_NEAR(right / left, (1 + 0.05 * lx) / (1 - 0.05 * lx), 0.003);
  EXPECT_NEAR(bottom / top, (1 - 0.03 * ly) / (1 + 0.03 * ly), 0.003);
  // The flicker: the frame's level follows the truth's light_now, which swings by +-1 % over 7 s.
  std::vector<double> level, truth;
  for (int k = 0; k < 8; ++k) {
    level.push_back(meanOf(frameF(w), {312, 184, 400, 400}));
    truth.push_back(w.truthJson("fine")["light_now"].get<double>());
    rig->run(1.0, 0.1);
  }
  double lo = 1e9, hi = -1e9;
  for (std::size_t k = 0; k < level.size(); ++k) {
    EXPECT_NEAR(level[k] / level[0], truth[k] / truth[0], 0.0015) << "second " << k;
    lo = std::min(lo, truth[k]);
    hi = std::max(hi, truth[k]);
  }
  EXPECT_GT((hi - lo) / w.truthJson("fine")["light"].get<double>(), 0.01);
  EXPECT_LE((hi - lo) / w.truthJson("fine")["light"].get<double>(), 0.02 + 1e-9);
}

TEST(SimBenchOptics, FixedPatternNoiseIsTheSameInEveryFrameAtTheConfiguredLevel) {
  nlohmann::json sim = emptyScene();
  sim["cameras"] = {{"fine", {{"prnu_fraction", 0.01}, {"dsnu_dn", 1.0}}}};
  sim["optics"] = {{"flicker_fraction", 0.0}};
  auto rig = makeRig(sim);
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  w.setToolsVisible(false);
  // The mean of 16 noisy frames keeps the fixed pattern and averages the temporal noise away.
  cv::Mat sum = cv::Mat::zeros(768, 1024, CV_32F);
  for (int k = 0; k < 16; ++k) {
    sum += frameF(w, true);
  }
  const cv::Mat mean = sum / 16.0;
  // High-pass: the pixel minus its 15 x 15 box mean (the illumination is smooth).
  cv::Mat smooth;
  cv::blur(mean, smooth, {15, 15});
  const cv::Rect centre(256, 192, 512, 384);
  cv::Scalar m, sd;
  cv::meanStdDev(mean(centre) - smooth(centre), m, sd);
  const double level = meanOf(mean, centre);
  // Expected: the fixed pattern sqrt((prnu level)^2 + dsnu^2), the temporal noise left in the
  // mean (shot + read over 16 frames) and the 8-bit steps averaged the same way; the box mean
  // removes 1/225 of the variance.
  const double fixed2 = std::pow(0.01 * level, 2) + 1.0;
  const double temporal2 = (level / 40.0 + 1.0 + 1.0 / 12.0) / 16.0;
  EXPECT_NEAR(sd[0], std::sqrt((fixed2 + temporal2) * (1.0 - 1.0 / 225)), 0.1 * std::sqrt(fixed2));
  // Noise-free frames carry the same pattern: two of them are identical and differ from a world of
  // another seed.
  EXPECT_EQ(cv::norm(frameF(w), frameF(w), cv::NORM_INF), 0.0);
  auto other = makeRig(sim, 8);
  other->world().setToolsVisible(false);
  EXPECT_GT(cv::norm(frameF(w)(centre), frameF(other->world())(centre), cv::NORM_INF), 2.0);
}

TEST(SimBenchOptics, FieldCurvatureMovesTheFocusOverTheField) {
  // 600 um/mm^2 (exaggerated from 20) at 4x: a sphere near the corner is in focus about 125 um
  // (1.6 depths of field) higher than one at the centre.
  auto make = [](double curvature) {
    nlohmann::json sim = emptyScene();
    sim["optics"] = {{"field_curvature_um_per_mm2", curvature}};
    sim["zoom_focus"] = {{"zoom", 4.0}};
    return makeRig(sim);
  };
  auto rig = make(600);
  auto flat = make(0);
  ASSERT_TRUE(rig && flat);
  SimWorld& w = rig->world();
  w.setToolsVisible(false);
  const CameraTruth cam = w.cameraTruth("fine");
  auto c0 = w.worldAtPixel("fine", 511.5, 383.5, 35);
  auto c1 = w.worldAtPixel("fine", 900, 650, 35);
  ASSERT_TRUE(c0 && c1);
  w.setSpheres({{c0->x(), c0->y(), 40}, {c1->x(), c1->y(), 40}});
  const Eigen::Vector3d s0(c0->x(), c0->y(), 20), s1(c1->x(), c1->y(), 20);
  const double f0 = *w.focusForUm("fine", s0), f1 = *w.focusForUm("fine", s1);
  // Truth: beside the camera's tilt (the flat world's difference), the sag at the corner sphere
  // from its distance to the optical axis (the image centre; the centre sphere sits on it).
  const double tilt = *flat->world().focusForUm("fine", s0) - *flat->world().focusForUm("fine", s1);
  const auto o1 = w.projectUnbounded("fine", s1);
  const double r_mm = std::hypot(o1->u_px - 511.5, o1->v_px - 383.5) * cam.um_per_px * 1e-3;
  EXPECT_NEAR(f0 - f1 - tilt, 600 * r_mm * r_mm, 0.03 * 600 * r_mm * r_mm);
  EXPECT_GT(std::abs(f0 - f1), 1.3 * cam.dof_um);
  // Images: each sphere is sharpest at its own focus, not at the other's.
  auto sharpness = [&](double focus, const Eigen::Vector3d& s) {
    EXPECT_TRUE(rig->ws.devices.zoomFocus->setFocusUm(focus));
    rig->run(1.0, 0.05);
    auto p = w.project("fine", s);
    const int r = static_cast<int>(30.0 / cam.um_per_px);
    return gradientEnergy(
        w.renderNow("fine", false),
        cv::Rect(static_cast<int>(p->u_px) - r, static_cast<int>(p->v_px) - r, 2 * r, 2 * r));
  };
  EXPECT_GT(sharpness(f1, s1), 1.2 * sharpness(f0, s1));
  EXPECT_GT(sharpness(f0, s0), 1.2 * sharpness(f1, s0));
}

TEST(SimBenchOptics, BeadSizesSpreadByAFewPercentAndTheImagesShowIt) {
  nlohmann::json sim = {
      {"scene",
       {{"sphere_count", 60}, {"cluster_count", 0}, {"dust_count", 0}, {"area_um", {3000, 2400}}}},
      {"zoom_focus", {{"zoom", 1.0}}}};
  auto rig = makeRig(sim);
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  w.setToolsVisible(false);
  // Truth: the default spread is 3 % of 70 um.
  const auto spheres = w.spheres();
  ASSERT_GE(spheres.size(), 50u);
  double s = 0, s2 = 0;
  for (const auto& sp : spheres) {
    s += sp.diameter_um;
    s2 += sp.diameter_um * sp.diameter_um;
  }
  const double n = static_cast<double>(spheres.size());
  const double sd = std::sqrt(s2 / n - (s / n) * (s / n));
  EXPECT_NEAR(sd / (s / n), 0.03, 0.008);
  // Images: the darkening a sphere casts (background minus image, summed over a disc 1.5 nominal
  // radii wide) grows with its true diameter: they correlate across the spheres in view.
  const cv::Mat f = frameF(w);
  const CameraTruth cam = w.cameraTruth("fine");
  std::vector<double> d, dark;
  for (const auto& sp : spheres) {
    auto p = w.project("fine", {sp.x_um, sp.y_um, sp.z_um});
    const double R = 1.5 * 35.0 / cam.um_per_px;
    if (!p || p->u_px < 2 * R + 2 || p->v_px < 2 * R + 2 || p->u_px > 1021 - 2 * R ||
        p->v_px > 765 - 2 * R) {
      continue;
    }
    bool alone = true;
    for (const auto& o : spheres) {
      alone = alone && (o.id == sp.id || std::hypot(o.x_um - sp.x_um, o.y_um - sp.y_um) > 200);
    }
    if (!alone) {
      continue;
    }
    // The background: the mean over a ring from 1.6 to 2 R around it (the illumination is
    // linear across it).
    double ring = 0, ring_n = 0;
    for (int y = static_cast<int>(p->v_px - 2 * R); y <= static_cast<int>(p->v_px + 2 * R); ++y) {
      for (int x = static_cast<int>(p->u_px - 2 * R); x <= static_cast<int>(p->u_px + 2 * R); ++x) {
        const double r = std::hypot(x - p->u_px, y - p->v_px);
        if (r >= 1.6 * R && r <= 2 * R) {
          ring += f.at<float>(y, x);
          ring_n += 1;
        }
      }
    }
    const double b = ring / ring_n;
    double acc = 0;
    for (int y = static_cast<int>(p->v_px - R); y <= static_cast<int>(p->v_px + R); ++y) {
      for (int x = static_cast<int>(p->u_px - R); x <= static_cast<int>(p->u_px + R); ++x) {
        if (std::hypot(x - p->u_px, y - p->v_px) <= R) {
          acc += b - f.at<float>(y, x);
        }
      }
    }
    d.push_back(sp.diameter_um);
    dark.push_back(acc);
  }
  ASSERT_GE(d.size(), 8u);
  double md = 0, mk = 0;
  for (std::size_t i = 0; i < d.size(); ++i) {
    md += d[i];
    mk += dark[i];
  }
  md /= static_cast<double>(d.size());
  mk /= static_cast<double>(d.size());
  double sxy = 0, sxx = 0, syy = 0;
  for (std::size_t i = 0; i < d.size(); ++i) {
    sxy += (d[i] - md) * (dark[i] - mk);
    sxx += (d[i] - md) * (d[i] - md);
    syy += (dark[i] - mk) * (dark[i] - mk);
  }
  EXPECT_GT(sxy / std::sqrt(sxx * syy), 0.9);
}

TEST(SimBenchOptics, DustDriftsOverTheGlassInTruthAndImage) {
  nlohmann::json sim = {
      {"scene",
       {{"sphere_count", 0}, {"cluster_count", 0}, {"dust_count", 150}, {"dust_drift_um_s", 0.3}}},
      {"zoom_focus", {{"zoom", 4.0}}},
      {"optics", {{"flicker_fraction", 0.0}}},
      // No fixed pattern: it stays put and would pin the correlation at zero shift.
      {"cameras", {{"fine", {{"prnu_fraction", 0.0}, {"dsnu_dn", 0.0}}}}}};
  auto rig = makeRig(sim);
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  w.setToolsVisible(false);
  const auto dust0 = w.impl().dust;
  const cv::Mat f0 = frameF(w);
  rig->run(20.0, 0.1);
  const auto& dust1 = w.impl().dust;
  ASSERT_EQ(dust0.size(), dust1.size());
  // Truth: every speck moved by its drift, 0.15-0.45 um/s.
  int seen = 0;
  for (std::size_t i = 0; i < dust0.size(); ++i) {
    const double moved = (dust1[i].p - dust0[i].p).norm();
    EXPECT_GE(moved, 0.5 * 0.3 * 20 - 1e-9);
    EXPECT_LE(moved, 1.5 * 0.3 * 20 + 1e-9);
    // Images: a speck well inside the view moved by its truth's projection (phase correlation).
    const Eigen::Vector2d wp0 = dust0[i].p + w.impl().sample_offset_um +
                                Eigen::Vector2d(7500, 7500);  // the sample stage at its start
    auto p0 = w.project("fine", {wp0.x(), wp0.y(), 0});
    const double reach = dust0[i].a_um / w.cameraTruth("fine").um_per_px + 40;
    if (!p0 || p0->u_px < 60 + reach || p0->v_px < 60 + reach || p0->u_px > 964 - reach ||
        p0->v_px > 708 - reach || dust0[i].a_um < 6) {
      continue;
    }
    bool alone = true;
    for (std::size_t j = 0; j < dust0.size(); ++j) {
      alone = alone && (j == i || (dust0[j].p - dust0[i].p).norm() > 100);
    }
    if (!alone) {
      continue;
    }
    const cv::Rect roi(static_cast<int>(p0->u_px) - 48, static_cast<int>(p0->v_px) - 48, 96, 96);
    cv::Mat win;
    cv::createHanningWindow(win, roi.size(), CV_32F);
    const cv::Mat f1 = frameF(w);
    const cv::Point2d img = cv::phaseCorrelate(f0(roi), f1(roi), win);
    const Eigen::Vector2d wp1 = wp0 + (dust1[i].p - dust0[i].p);
    auto p1 = w.project("fine", {wp1.x(), wp1.y(), 0});
    // Phase correlation of a shift of several pixels: good to a few tenths.
    EXPECT_NEAR(img.x, p1->u_px - p0->u_px, 0.6) << "speck " << i;
    EXPECT_NEAR(img.y, p1->v_px - p0->v_px, 0.6) << "speck " << i;
    ++seen;
  }
  EXPECT_GE(seen, 1);
}

TEST(SimBenchOptics, TheShippedDefaultsHaveEveryOpticsSourceOn) {
  auto rig = makeRig();
  ASSERT_TRUE(rig);
  const auto& w = rig->world().impl();
  for (const auto& [name, c] : w.cameras) {
    EXPECT_GT(c.illumination_tilt.norm(), 0) << name;
    EXPECT_GT(c.prnu, 0) << name;
    EXPECT_GT(c.dsnu_dn, 0) << name;
  }
  EXPECT_GT(w.optics.flicker_fraction, 0);
  EXPECT_GT(w.optics.field_curvature_um_per_mm2, 0);
  for (const auto& d : w.dust) {
    EXPECT_GT(d.v_um_s.norm(), 0);
  }
  double s = 0, s2 = 0;
  for (const auto& sp : w.spheres) {
    s += sp.d_um;
    s2 += sp.d_um * sp.d_um;
  }
  const double n = static_cast<double>(w.spheres.size());
  EXPECT_GT(std::sqrt(s2 / n - (s / n) * (s / n)) / (s / n), 0.015);
}

}  // namespace
}  // namespace umanip::sim::test
