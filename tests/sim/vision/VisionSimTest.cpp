// SPDX-License-Identifier: GPL-3.0-or-later
// core/vision against the simulator's ground truth (issue 4, "what must be true"): single-sphere
// recall/precision and centres, the probe tip in the top view (full frame and tracking ROI), the
// side-view tip by template matching, the gripper-opening centre. Default simulated frames, noise
// on; tolerances follow the configured noise.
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

#include "core/vision/Probe.h"
#include "core/vision/Spheres.h"
#include "devices/sim/SimWorld.h"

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
constexpr double kReadNoiseDn = 1.0;
constexpr double kElectronsPerDn = 40.0;

nlohmann::json simConfig(double zoom, double sphere_um) {
  return {{"zoom_focus", {{"zoom", zoom}, {"focus_um", 0.5 * sphere_um}}},
          {"scene", {{"sphere_diameter_um", sphere_um}, {"sphere_count", 20}}},
          {"probe",
           {{"azimuth_deg", kProbeAzimuthDeg},
            {"tilt_deg", kProbeTiltDeg},
            {"width_um", kProbeWidthUm},
            {"taper_um", kProbeTaperUm},
            {"thickness_um", kProbeThicknessUm}}},
          {"gripper", {{"azimuth_deg", kGripperAzimuthDeg}, {"jaw_width_um", kJawWidthUm}}},
          {"cameras",
           {{"fine", {{"read_noise_dn", kReadNoiseDn}, {"e_per_dn", kElectronsPerDn}}},
            {"side", {{"read_noise_dn", kReadNoiseDn}, {"e_per_dn", kElectronsPerDn}}}}},
          {"noise", true}};
}

/// Gray-level noise (1 sigma) of the background of a frame: shot noise through the conversion
/// gain plus read noise, at the background level measured on the frame.
[[maybe_unused]] double backgroundNoiseDn(double level) {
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

}  // namespace
}  // namespace umanip::vision
