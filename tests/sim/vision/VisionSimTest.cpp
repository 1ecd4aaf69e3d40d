// SPDX-License-Identifier: GPL-3.0-or-later
// core/vision against the simulator's ground truth (issue 4, "what must be true"): single-sphere
// recall/precision and centres, the probe tip in the top view (full frame and tracking ROI), the
// gripper-opening centre (the side-view tip: ProbeSideSimTest.cpp). Default simulated frames,
// noise on; tolerances follow the configured noise.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/vision/Gripper.h"
#include "core/vision/Probe.h"
#include "core/vision/Spheres.h"
#include "devices/sim/SimWorld.h"
#include "tests/sim/IdealOptics.h"
#include "tests/sim/vision/ToolTruth.h"

namespace umanip::vision {
namespace {

using sim::SimWorld;

constexpr double kDeg = std::numbers::pi / 180.0;
// The geometry this test configures (so it does not depend on the shipped defaults).
constexpr double kProbeAzimuthDeg = 200.0;
constexpr double kProbeTiltDeg = 20.0;
constexpr double kProbeWidthUm = 40.0;
constexpr double kProbeTaperUm = 60.0;
constexpr double kProbeThicknessUm = 6.0;
constexpr double kGripperAzimuthDeg = -10.0;
constexpr double kJawWidthUm = 60.0;
constexpr double kJawHeightUm = 60.0;
constexpr double kOpeningUm = 200.0;
constexpr double kReadNoiseDn = 1.0;
constexpr double kElectronsPerDn = 40.0;

// Ideal optics and mechanics: the detectors are scored against the truth with bounds from the
// pixel noise (the tools' drift and vibration would move them off the poses the truth is taken at).
nlohmann::json simConfig(double zoom, double sphere_um) {
  return umanip::testing::withIdealMechanics(umanip::testing::withIdealOptics(
      {{"zoom_focus", {{"zoom", zoom}, {"focus_um", 0.5 * sphere_um}}},
       {"scene", {{"sphere_diameter_um", sphere_um}, {"sphere_count", 20}}},
       {"probe",
        {{"azimuth_deg", kProbeAzimuthDeg},
         {"tilt_deg", kProbeTiltDeg},
         {"width_um", kProbeWidthUm},
         {"taper_um", kProbeTaperUm},
         {"thickness_um", kProbeThicknessUm}}},
       {"gripper",
        {{"azimuth_deg", kGripperAzimuthDeg},
         {"jaw_width_um", kJawWidthUm},
         {"jaw_height_um", kJawHeightUm},
         {"opening_um", kOpeningUm}}},
       {"cameras",
        {{"fine", {{"read_noise_dn", kReadNoiseDn}, {"e_per_dn", kElectronsPerDn}}},
         {"side", {{"read_noise_dn", kReadNoiseDn}, {"e_per_dn", kElectronsPerDn}}}}},
       {"noise", true}}));
}

/// Gray-level noise (1 sigma) of the background of a frame: shot noise through the conversion
/// gain plus read noise, at the background level measured on the frame.
double backgroundNoiseDn(double level) {
  return std::sqrt(level / kElectronsPerDn + kReadNoiseDn * kReadNoiseDn);
}

/// Image direction (holder -> tip) of a tool whose back direction in the world is `back`.
double imageAxis(const SimWorld& w, const std::string& cam, const Eigen::Vector3d& at,
                 const Eigen::Vector3d& back) {
  auto a = w.projectUnbounded(cam, at);
  auto b = w.projectUnbounded(cam, at + 200.0 * back);
  return std::atan2(a->v_px - b->v_px, a->u_px - b->u_px);
}

Eigen::Vector3d probeBack() {
  return {std::cos(kProbeAzimuthDeg * kDeg) * std::cos(kProbeTiltDeg * kDeg),
          std::sin(kProbeAzimuthDeg * kDeg) * std::cos(kProbeTiltDeg * kDeg),
          std::sin(kProbeTiltDeg * kDeg)};
}

/// The world point on z = z_um seen at pixel (u, v): Gauss-Newton on project().
Eigen::Vector3d backProject(const SimWorld& w, const std::string& cam, double u, double v,
                            double z_um) {
  Eigen::Vector3d p(0, 0, z_um);
  for (int it = 0; it < 8; ++it) {
    auto q = w.projectUnbounded(cam, p);
    auto qx = w.projectUnbounded(cam, p + Eigen::Vector3d(1, 0, 0));
    auto qy = w.projectUnbounded(cam, p + Eigen::Vector3d(0, 1, 0));
    Eigen::Matrix2d J;
    J << qx->u_px - q->u_px, qy->u_px - q->u_px, qx->v_px - q->v_px, qy->v_px - q->v_px;
    p.head<2>() += J.inverse() * Eigen::Vector2d(u - q->u_px, v - q->v_px);
  }
  return p;
}

struct Stats {
  double se = 0.0, max = 0.0;
  int n = 0, failures = 0;
  void add(double e) {
    se += e * e;
    max = std::max(max, e);
    ++n;
  }
  double rmse() const { return n > 0 ? std::sqrt(se / n) : 0.0; }
};

/// A probe tip position in the middle of the frame with no sphere under or against its end (the
/// accuracy case; a sphere in contact is another case).
Eigen::Vector3d clearTipPosition(const SimWorld& w, std::mt19937_64& rng, double z_um) {
  const auto ct = w.cameraTruth("fine");
  std::uniform_real_distribution<double> pos(0.25, 0.75);
  const double clear_um = kProbeTaperUm + kProbeWidthUm;
  Eigen::Vector3d p;
  for (int tries = 0; tries < 200; ++tries) {
    p = backProject(w, "fine", pos(rng) * ct.width, pos(rng) * ct.height, z_um);
    bool clear = true;
    for (const auto& s : w.spheres()) {
      clear = clear && std::hypot(s.x_um - p.x(), s.y_um - p.y()) > 0.5 * s.diameter_um + clear_um;
    }
    if (clear) {
      break;
    }
  }
  return p;
}

/// The apex of the probe's silhouette: the probe is a prism kThicknessUm thick, and in a slightly
/// tilted top camera the tip of its upper face can lie (a fraction of a pixel) beyond the tip of
/// its lower face, probeTipUm(). The one farther along the image axis is what the image shows.
Eigen::Vector2d silhouetteApex(const SimWorld& w, double axis_rad) {
  const auto lo = w.projectUnbounded("fine", w.probeTipUm());
  const auto hi =
      w.projectUnbounded("fine", w.probeTipUm() + Eigen::Vector3d(0, 0, kProbeThicknessUm));
  const Eigen::Vector2d a(std::cos(axis_rad), std::sin(axis_rad));
  const Eigen::Vector2d plo(lo->u_px, lo->v_px);
  const Eigen::Vector2d phi(hi->u_px, hi->v_px);
  return a.dot(phi) > a.dot(plo) ? phi : plo;
}

class TopTip : public ::testing::TestWithParam<double> {};

TEST_P(TopTip, TipWithinTwoTenthsOfAPixelInTheTrackingRoi) {
  const double zoom = GetParam();
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> jitter(-8.0, 8.0);
  Stats st;
  Stats vs_tip;
  for (int f = 0; f < 12; ++f) {
    auto w_or = SimWorld::create(simConfig(zoom, 40.0), 100 + static_cast<std::uint64_t>(f));
    ASSERT_TRUE(w_or) << w_or.error().toString();
    SimWorld& w = **w_or;
    ASSERT_TRUE(w.placeProbeTipUm(clearTipPosition(w, rng, 5.0)));
    const cv::Mat img = w.renderNow("fine", true);
    const auto tip = w.project("fine", w.probeTipUm());
    ASSERT_TRUE(tip);
    ProbeTopParams p;
    p.axis_angle_rad = imageAxis(w, "fine", w.probeTipUm(), probeBack());
    const Eigen::Vector2d apex = silhouetteApex(w, p.axis_angle_rad);
    // The simulator's own truth for the visible tip (what the detect experiment and the servo
    // experiments score against) is the same point.
    const auto sim_apex = w.probeTipApex("fine");
    ASSERT_TRUE(sim_apex);
    EXPECT_NEAR(sim_apex->u_px, apex.x(), 1e-9);
    EXPECT_NEAR(sim_apex->v_px, apex.y(), 1e-9);
    // The servo's ROI: it grows with the magnification.
    const int half = static_cast<int>(std::max(46.0, 40.0 * zoom));
    const cv::Rect roi =
        cv::Rect(static_cast<int>(tip->u_px + jitter(rng)) - half,
                 static_cast<int>(tip->v_px + jitter(rng)) - half, 2 * half + 1, 2 * half + 1) &
        cv::Rect(0, 0, img.cols, img.rows);
    auto d = detectProbeTipTop(img, p, roi);
    if (!d) {
      ++st.failures;
      ADD_FAILURE() << "zoom " << zoom << " frame " << f << ": " << d.error().toString();
      continue;
    }
    st.add(std::hypot(d->u_px - apex.x(), d->v_px - apex.y()));
    vs_tip.add(std::hypot(d->u_px - tip->u_px, d->v_px - tip->v_px));
  }
  std::printf(
      "top tip zoom %.1f: rmse %.3f max %.3f px vs the silhouette apex; %.3f / %.3f px vs "
      "probe_tip\n",
      zoom, st.rmse(), st.max, vs_tip.rmse(), vs_tip.max);
  EXPECT_EQ(st.failures, 0);
  EXPECT_LE(st.rmse(), 0.2);
  EXPECT_LE(st.max, 0.5);
}

INSTANTIATE_TEST_SUITE_P(Zoom, TopTip, ::testing::Values(1.0, 2.0, 4.0));

// ---- spheres ------------------------------------------------------------------------------------

/// Pixels where `a` and `b` differ by more than 2 DN (an object's image, from noise-free renders).
cv::Mat differs(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat d;
  cv::absdiff(a, b, d);
  return d > 2;
}

bool touches(const cv::Mat& mask, double u, double v, double r) {
  const cv::Rect box = cv::Rect(static_cast<int>(u - r) - 1, static_cast<int>(v - r) - 1,
                                static_cast<int>(2 * r) + 3, static_cast<int>(2 * r) + 3) &
                       cv::Rect(0, 0, mask.cols, mask.rows);
  for (int y = box.y; y < box.y + box.height; ++y) {
    for (int x = box.x; x < box.x + box.width; ++x) {
      if (mask.at<std::uint8_t>(y, x) != 0 && std::hypot(x - u, y - v) <= r) {
        return true;
      }
    }
  }
  return false;
}

/// Noise-limited standard deviation of one coordinate of the intensity centroid over the disc
/// window the detector uses (radius r + 3): sigma_n sqrt(sum dx^2) / sum (background - I), with
/// sigma_n the frame's noise at the background level.
double centroidSigmaPx(const cv::Mat& clean, double bg, double u, double v, double r) {
  const double wr = r + 3.0;
  double sw = 0.0;
  double sxx = 0.0;
  for (int y = static_cast<int>(v - wr); y <= static_cast<int>(v + wr) + 1; ++y) {
    for (int x = static_cast<int>(u - wr); x <= static_cast<int>(u + wr) + 1; ++x) {
      if (std::hypot(x - u, y - v) > wr) {
        continue;
      }
      sw += bg - clean.at<std::uint8_t>(y, x);
      sxx += (x - u) * (x - u);
    }
  }
  return backgroundNoiseDn(bg) * std::sqrt(sxx) / sw;
}

struct SphereCase {
  double zoom;
  double sphere_um;
};

class SphereTruth : public ::testing::TestWithParam<SphereCase> {};

// Isolated spheres (same rule as the detect experiment: not in a cluster, halo + 3 px inside the
// frame, rim >= 3 px from other rims, touching no dust speck) must be found, nothing else.
TEST_P(SphereTruth, RecallPrecisionAndCentresAgainstTheSimulator) {
  const auto [zoom, sphere_um] = GetParam();
  int scored = 0, found = 0, detections = 0, true_detections = 0;
  double se = 0.0, sigma_se = 0.0;
  int n_centres = 0;
  for (int f = 0; f < 5; ++f) {
    auto w_or = SimWorld::create(simConfig(zoom, sphere_um), 500 + static_cast<std::uint64_t>(f));
    ASSERT_TRUE(w_or) << w_or.error().toString();
    SimWorld& w = **w_or;
    w.setToolsVisible(false);
    const auto ct = w.cameraTruth("fine");
    const double r_exp = 0.5 * sphere_um / ct.um_per_px;
    const cv::Mat img = w.renderNow("fine", true);
    const cv::Mat clean = w.renderNow("fine", false);
    const nlohmann::json truth = w.truthJson("fine");
    w.clearDust();
    const cv::Mat dust = differs(clean, w.renderNow("fine", false));
    SphereDetectorParams dp;
    dp.expected_radius_px = r_exp;
    auto det = detectSpheres(img, dp);
    ASSERT_TRUE(det) << det.error().toString();
    const auto& ts = truth["spheres"];
    std::vector<int> kind;  // 0 scored, 1 unscored isolated, 2 cluster
    for (const auto& t : ts) {
      const double tu = t["u_px"], tv = t["v_px"], tr = t["radius_px"];
      const double reach = 1.15 * tr + 3.0;
      if (t["in_cluster"].get<bool>()) {
        kind.push_back(2);
        continue;
      }
      bool near = false;
      for (const auto& o : ts) {
        near = near || (o["id"] != t["id"] &&
                        std::hypot(o["u_px"].get<double>() - tu, o["v_px"].get<double>() - tv) <
                            tr + o["radius_px"].get<double>() + 3.0);
      }
      const bool inside =
          tu > reach && tv > reach && tu < ct.width - 1 - reach && tv < ct.height - 1 - reach;
      kind.push_back(inside && !near && !touches(dust, tu, tv, reach) ? 0 : 1);
    }
    for (const auto& d : det->spheres) {
      double bd = 1e9;
      std::size_t bi = 0;
      for (std::size_t i = 0; i < ts.size(); ++i) {
        const double e =
            std::hypot(d.u_px - ts[i]["u_px"].get<double>(), d.v_px - ts[i]["v_px"].get<double>());
        if (e < bd) {
          bd = e;
          bi = i;
        }
      }
      const bool hit = bd < 0.5 * r_exp;
      if (hit && kind[bi] == 1) {
        continue;
      }
      ++detections;
      if (hit && kind[bi] == 0) {
        ++true_detections;
        se += bd * bd;
        const double sc = centroidSigmaPx(clean, det->background_level, ts[bi]["u_px"],
                                          ts[bi]["v_px"], ts[bi]["radius_px"]);
        sigma_se += 2.0 * sc * sc;  // two coordinates
        ++n_centres;
      }
    }
    for (std::size_t i = 0; i < ts.size(); ++i) {
      scored += kind[i] == 0 ? 1 : 0;
    }
    found = true_detections;
  }
  const double recall = double(found) / scored;
  const double precision = double(true_detections) / detections;
  const double rmse = std::sqrt(se / n_centres);
  const double sigma = std::sqrt(sigma_se / n_centres);
  std::printf(
      "spheres zoom %.0f %.0f um: recall %.4f (%d/%d) precision %.4f (%d/%d) centre rmse %.3f px "
      "(noise limit %.3f px)\n",
      zoom, sphere_um, recall, found, scored, precision, true_detections, detections, rmse, sigma);
  ASSERT_GT(scored, 40);
  EXPECT_GE(recall, 0.99);
  EXPECT_GE(precision, 0.99);
  // The centre is noise-limited: within 3 noise sigmas plus 0.02 px of model error, and the
  // issue's 0.1 px.
  EXPECT_LE(rmse, 3.0 * sigma + 0.02);
  EXPECT_LE(rmse, 0.1);
}

INSTANTIATE_TEST_SUITE_P(ZoomAndSize, SphereTruth,
                         ::testing::Values(SphereCase{1, 20}, SphereCase{1, 40}, SphereCase{1, 70},
                                           SphereCase{2, 20}, SphereCase{2, 40}, SphereCase{2, 70},
                                           SphereCase{4, 20}, SphereCase{4, 40},
                                           SphereCase{4, 70}));

// ---- gripper ------------------------------------------------------------------------------------

// The jaws as configured above (their silhouette's corners: ToolTruth.h).

Eigen::Vector2d jawSilhouetteCorner(const SimWorld& w, int side) {
  return sim::testing::jawSilhouetteCorner(w, "fine", side);
}

struct GripperRun {
  Stats centre;          ///< vs the midpoint of the two silhouette corners
  Stats vs_projected;    ///< vs gripperCentreUm() projected (for the record)
  double along_sum = 0;  ///< signed error along the axis, summed
  double opening_max_err = 0;
};

/// Six frames: the gripper opening brought near the image centre (+-150 px / zoom), detected,
/// compared with the silhouette. `clear`: no sphere within reach of the jaw tips and no dust.
GripperRun runGripper(double zoom, bool clear) {
  GripperRun out;
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> pos(-150.0, 150.0);
  for (int f = 0; f < 6; ++f) {
    auto w_or = SimWorld::create(simConfig(zoom, 40.0), 900 + static_cast<std::uint64_t>(f));
    EXPECT_TRUE(w_or) << w_or.error().toString();
    if (!w_or) {
      ++out.centre.failures;
      continue;
    }
    SimWorld& w = **w_or;
    const Eigen::Vector3d target = backProject(w, "fine", 512.0 + pos(rng) / zoom,
                                               384.0 + pos(rng) / zoom, w.gripperCentreUm().z());
    std::vector<double> g = w.stageTruthUm("gripper");
    const Eigen::Vector3d shift = target - w.gripperCentreUm();
    g[0] += shift.x();
    g[1] += shift.y();
    EXPECT_TRUE(w.placeStageUm("gripper", g));
    EXPECT_TRUE(w.setGripperOpeningUm(kOpeningUm));
    const Eigen::Vector3d c = w.gripperCentreUm();
    if (clear) {
      // Keep the spheres whose outline stays 15 um clear of a circle around both jaw tips.
      std::vector<sim::SphereSpec> keep;
      for (const auto& sp : w.spheres()) {
        if (std::hypot(sp.x_um - c.x(), sp.y_um - c.y()) >
            0.5 * kOpeningUm + kJawWidthUm + 0.5 * sp.diameter_um + 15.0) {
          keep.push_back({sp.x_um, sp.y_um, sp.diameter_um});
        }
      }
      w.setSpheres(keep);
      w.clearDust();
    }
    const auto ct = w.cameraTruth("fine");
    const cv::Mat img = w.renderNow("fine", true);
    const Eigen::Vector3d back(std::cos(kGripperAzimuthDeg * kDeg),
                               std::sin(kGripperAzimuthDeg * kDeg), 0.0);
    GripperTopParams p;
    p.axis_angle_rad = imageAxis(w, "fine", c, back);
    const double opening_px = kOpeningUm / ct.um_per_px;  // nominal, for the accepted range
    p.min_opening_px = 0.8 * opening_px;
    p.max_opening_px = 1.2 * opening_px;
    p.min_jaw_width_px = 0.5 * kJawWidthUm / ct.um_per_px;
    auto d = detectGripperCentreTop(img, p);
    if (!d) {
      ++out.centre.failures;
      ADD_FAILURE() << "zoom " << zoom << " frame " << f << ": " << d.error().toString();
      continue;
    }
    const Eigen::Vector2d a(std::cos(p.axis_angle_rad), std::sin(p.axis_angle_rad));
    const Eigen::Vector2d n(-a.y(), a.x());
    const Eigen::Vector2d expect = 0.5 * (jawSilhouetteCorner(w, -1) + jawSilhouetteCorner(w, 1));
    const Eigen::Vector2d got(d->u_px, d->v_px);
    out.centre.add((got - expect).norm());
    out.along_sum += a.dot(got - expect);
    const auto mid = w.projectUnbounded("fine", c);
    out.vs_projected.add(std::hypot(d->u_px - mid->u_px, d->v_px - mid->v_px));
    // The silhouette's opening: the projected one, narrowed by the jaws' top-to-bottom offset
    // across the axis (one jaw's inner edge moves into the opening by it, the other's not at all).
    const auto j1 =
        w.projectUnbounded("fine", c - 0.5 * kOpeningUm * Eigen::Vector3d(-back.y(), back.x(), 0));
    const auto j2 =
        w.projectUnbounded("fine", c + 0.5 * kOpeningUm * Eigen::Vector3d(-back.y(), back.x(), 0));
    const auto top = w.projectUnbounded("fine", c + Eigen::Vector3d(0, 0, 0.5 * kJawHeightUm));
    const auto bot = w.projectUnbounded("fine", c - Eigen::Vector3d(0, 0, 0.5 * kJawHeightUm));
    const double seen_px =
        std::abs(n.dot(Eigen::Vector2d(j2->u_px - j1->u_px, j2->v_px - j1->v_px))) -
        std::abs(n.dot(Eigen::Vector2d(top->u_px - bot->u_px, top->v_px - bot->v_px)));
    out.opening_max_err = std::max(out.opening_max_err, std::abs(d->opening_px - seen_px));
  }
  return out;
}

class GripperTruth : public ::testing::TestWithParam<double> {};

// The accuracy case: nothing touches the jaws. Expected: the midpoint of the silhouette's two
// inner tip corners (jawSilhouetteCorner). The detector's error is then its own: 0.005-0.01 px
// without noise; with the configured noise each inner-edge and end point is located to ~0.02 px
// (2.6 DN of noise on edges of ~220 DN blurred by ~1.5 px) and each corner comes from line fits
// over tens to hundreds of them, ~0.01 px: measured 0.03 px at most. Bounds: 0.05 px rms, 0.1 px
// max, and the mean error along the axis (a bias, averaged over the frames) within 0.03 px.
// Before the vignetting fix (image-wide background level) that mean was -0.04 px; against the
// older expectation (the along-axis max of the top and bottom corners) it was +0.18 px at 4x.
TEST_P(GripperTruth, CentreAtTheSilhouetteCornersWhenNothingTouchesTheJaws) {
  const double zoom = GetParam();
  const GripperRun r = runGripper(zoom, true);
  const double bias = r.centre.n > 0 ? r.along_sum / r.centre.n : 0.0;
  std::printf(
      "gripper zoom %.0f, clear: rmse %.3f max %.3f px vs the silhouette (along-axis mean %+.3f "
      "px); %.3f / %.3f px vs the projected centre; opening within %.3f px\n",
      zoom, r.centre.rmse(), r.centre.max, bias, r.vs_projected.rmse(), r.vs_projected.max,
      r.opening_max_err);
  EXPECT_EQ(r.centre.failures, 0);
  EXPECT_LE(r.centre.rmse(), 0.05);
  EXPECT_LE(r.centre.max, 0.1);
  EXPECT_LE(std::abs(bias), 0.03);
  EXPECT_LE(r.opening_max_err, 0.1);
}

// The sphere field left in place: a sphere touching a jaw's end changes that end's silhouette
// (its dark rim lengthens it) by a fraction of a pixel, below what the level-jaws check can tell
// from the geometry (bigger disagreements take the shorter end; a sphere seen at some depths only
// is left out of the end's line fit). Measured: 0.11 px rms, 0.21 px max (zoom 2). Bounds: 0.2 px
// rms, 0.35 px max.
TEST_P(GripperTruth, CentreWithTheSphereFieldAroundTheJaws) {
  const double zoom = GetParam();
  const GripperRun r = runGripper(zoom, false);
  std::printf(
      "gripper zoom %.0f, spheres: rmse %.3f max %.3f px vs the silhouette; %.3f / %.3f px vs "
      "the projected centre; opening within %.3f px\n",
      zoom, r.centre.rmse(), r.centre.max, r.vs_projected.rmse(), r.vs_projected.max,
      r.opening_max_err);
  EXPECT_EQ(r.centre.failures, 0);
  EXPECT_LE(r.centre.rmse(), 0.2);
  EXPECT_LE(r.centre.max, 0.35);
  EXPECT_LE(r.opening_max_err, 0.1);
}

INSTANTIATE_TEST_SUITE_P(Zoom, GripperTruth, ::testing::Values(1.0, 2.0, 4.0));

}  // namespace
}  // namespace umanip::vision
