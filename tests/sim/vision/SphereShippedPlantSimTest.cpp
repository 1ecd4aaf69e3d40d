// SPDX-License-Identifier: GPL-3.0-or-later
// Sphere detection on the default simulated plant (optics on: vignetting, uneven backlight, field
// curvature, flicker), against the simulator's truth (issue 17, "Benchmark peer"): the frames the
// benchmark scores (tests/bench/bench_vision.cpp: zoom 4, 20 um spheres, seeds 101-104) and spheres
// placed along the frame's edges and in its corners, where the vignetting darkens the background
// most (a threshold at 90 % of the frame's one background level joined such a sphere to the
// border). VisionSimTest.cpp scores the detector with ideal optics; this one keeps them on.
// Tolerances follow the configured pixel noise.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/vision/Spheres.h"
#include "devices/sim/SimWorld.h"

namespace umanip::vision {
namespace {

using sim::SimWorld;

constexpr double kReadNoiseDn = 1.0;
constexpr double kElectronsPerDn = 40.0;

nlohmann::json plantConfig(double zoom, double sphere_um, int spheres) {
  return {
      {"zoom_focus", {{"zoom", zoom}, {"focus_um", 0.5 * sphere_um}}},
      {"scene", {{"sphere_diameter_um", sphere_um}, {"sphere_count", spheres}}},
      {"cameras", {{"fine", {{"read_noise_dn", kReadNoiseDn}, {"e_per_dn", kElectronsPerDn}}}}}};
}

/// Noise-limited sigma of one coordinate of the detector's intensity centroid (window r + 3) on
/// the noise-free frame `clean`: sigma_n sqrt(sum dx^2) / sum (background - I).
double centroidSigmaPx(const cv::Mat& clean, double bg, double u, double v, double r) {
  const double wr = r + 3.0;
  const double sigma_n = std::sqrt(bg / kElectronsPerDn + kReadNoiseDn * kReadNoiseDn);
  double sw = 0.0;
  double sxx = 0.0;
  for (int y = static_cast<int>(v - wr); y <= static_cast<int>(v + wr) + 1; ++y) {
    for (int x = static_cast<int>(u - wr); x <= static_cast<int>(u + wr) + 1; ++x) {
      if (x < 0 || y < 0 || x >= clean.cols || y >= clean.rows || std::hypot(x - u, y - v) > wr) {
        continue;
      }
      sw += bg - clean.at<std::uint8_t>(y, x);
      sxx += (x - u) * (x - u);
    }
  }
  return sigma_n * std::sqrt(sxx) / sw;
}

struct Tally {
  int scored = 0, found = 0, detections = 0, on_sphere = 0;
  double se = 0.0, sigma_se = 0.0;

  /// The benchmark's rule: a sphere is scored when it is in no cluster, 1.15 r + 3 px inside the
  /// frame and its rim 3 px from every other rim; a detection within r / 2 of a sphere is on it.
  void add(const SimWorld& w, const cv::Mat& clean, const SphereDetections& det) {
    const nlohmann::json truth = w.truthJson("fine");
    const auto& ts = truth["spheres"];
    detections += static_cast<int>(det.spheres.size());
    for (const Sphere& d : det.spheres) {
      bool on = false;
      for (const auto& t : ts) {
        on = on || std::hypot(d.u_px - t["u_px"].get<double>(), d.v_px - t["v_px"].get<double>()) <
                       0.5 * t["radius_px"].get<double>();
      }
      on_sphere += on ? 1 : 0;
    }
    for (const auto& t : ts) {
      const double u = t["u_px"], v = t["v_px"], r = t["radius_px"];
      const double reach = 1.15 * r + 3.0;
      bool scoredHere = !t["in_cluster"].get<bool>() && u - reach >= 0 && v - reach >= 0 &&
                        u + reach <= clean.cols - 1 && v + reach <= clean.rows - 1;
      for (const auto& o : ts) {
        const double d = std::hypot(o["u_px"].get<double>() - u, o["v_px"].get<double>() - v);
        scoredHere = scoredHere && !(d > 0.0 && d < r + o["radius_px"].get<double>() + 3.0);
      }
      if (!scoredHere) {
        continue;
      }
      ++scored;
      double best = 1e9;
      for (const Sphere& d : det.spheres) {
        best = std::min(best, std::hypot(d.u_px - u, d.v_px - v));
      }
      if (best < 0.5 * r) {
        ++found;
        se += best * best;
        const double s = centroidSigmaPx(clean, det.background_level, u, v, r);
        sigma_se += 2.0 * s * s;  // two coordinates
      } else {
        std::printf("  missed the sphere at (%.1f, %.1f), radius %.2f px\n", u, v, r);
      }
    }
  }
  double rmse() const { return found > 0 ? std::sqrt(se / found) : 0.0; }
  double sigma() const { return found > 0 ? std::sqrt(sigma_se / found) : 0.0; }
};

SphereDetections detect(const cv::Mat& img, const SimWorld& w, double sphere_um) {
  SphereDetectorParams p;
  p.expected_radius_px = 0.5 * sphere_um / w.cameraTruth("fine").um_per_px;
  auto d = detectSpheres(img, p);
  EXPECT_TRUE(d) << d.error().toString();
  return d ? *d : SphereDetections{};
}

// The benchmark's frames: every isolated sphere found (the one its global threshold lost at the
// frame's dark left edge included), nothing that is not a sphere, centres at the noise limit.
TEST(SphereShippedPlant, BenchmarkFramesEveryIsolatedSphereFound) {
  Tally t;
  for (int i = 0; i < 4; ++i) {
    auto w_or = SimWorld::create(plantConfig(4.0, 20.0, 20), 101 + static_cast<std::uint64_t>(i));
    ASSERT_TRUE(w_or) << w_or.error().toString();
    SimWorld& w = **w_or;
    w.setToolsVisible(false);
    const cv::Mat img = w.renderNow("fine", true);
    const cv::Mat clean = w.renderNow("fine", false);
    t.add(w, clean, detect(img, w, 20.0));
  }
  std::printf(
      "benchmark frames: recall %d/%d, %d of %d detections on a sphere, centre rmse %.4f px "
      "(noise limit %.4f px)\n",
      t.found, t.scored, t.on_sphere, t.detections, t.rmse(), t.sigma());
  ASSERT_GE(t.scored, 50);
  EXPECT_EQ(t.found, t.scored);
  EXPECT_EQ(t.on_sphere, t.detections);
  EXPECT_LE(t.rmse(), 3.0 * t.sigma() + 0.02);
}

struct EdgeCase {
  double zoom;
  double sphere_um;
};

class SphereEdges : public ::testing::TestWithParam<EdgeCase> {};

// Spheres in the four corners, at the middle of each edge and in the centre, their halo 1 px
// inside the frame (dust cleared: a speck on a sphere is another matter). Zoom 4: radius 10.3 px
// (the half-resolution search); zoom 1: 2.6 px (the full-resolution search).
TEST_P(SphereEdges, FoundInTheCornersAndAlongTheEdges) {
  const auto [zoom, sphere_um] = GetParam();
  Tally t;
  for (int seed = 0; seed < 3; ++seed) {
    auto w_or =
        SimWorld::create(plantConfig(zoom, sphere_um, 0), 900 + static_cast<unsigned>(seed));
    ASSERT_TRUE(w_or) << w_or.error().toString();
    SimWorld& w = **w_or;
    w.setToolsVisible(false);
    w.clearDust();
    const auto ct = w.cameraTruth("fine");
    const double r = 0.5 * sphere_um / ct.um_per_px;
    const double m = 1.15 * r + 4.0;
    const double u1 = ct.width - 1 - m;
    const double v1 = ct.height - 1 - m;
    const double uc = 0.5 * (ct.width - 1) + 3.3 * seed;
    const double vc = 0.5 * (ct.height - 1) - 2.1 * seed;
    const std::vector<std::pair<double, double>> at = {
        {m, m}, {uc, m}, {u1, m}, {m, vc}, {uc, vc}, {u1, vc}, {m, v1}, {uc, v1}, {u1, v1}};
    std::vector<sim::SphereSpec> specs;
    for (const auto& [u, v] : at) {
      auto p = w.worldAtPixel("fine", u + 0.37 * seed, v + 0.21 * seed, 0.5 * sphere_um);
      ASSERT_TRUE(p);
      specs.push_back({p->x(), p->y(), sphere_um});
    }
    w.setSpheres(specs);
    const cv::Mat img = w.renderNow("fine", true);
    const cv::Mat clean = w.renderNow("fine", false);
    t.add(w, clean, detect(img, w, sphere_um));
  }
  std::printf(
      "edges zoom %.0f %.0f um: recall %d/%d, %d of %d detections on a sphere, centre rmse "
      "%.4f px (noise limit %.4f px)\n",
      zoom, sphere_um, t.found, t.scored, t.on_sphere, t.detections, t.rmse(), t.sigma());
  ASSERT_GE(t.scored, 24);
  EXPECT_EQ(t.found, t.scored);
  EXPECT_EQ(t.on_sphere, t.detections);
  EXPECT_LE(t.rmse(), 3.0 * t.sigma() + 0.02);
}

INSTANTIATE_TEST_SUITE_P(ZoomAndSize, SphereEdges,
                         ::testing::Values(EdgeCase{4, 20}, EdgeCase{1, 20}, EdgeCase{2, 40}));

}  // namespace
}  // namespace umanip::vision
