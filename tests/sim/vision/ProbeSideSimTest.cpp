// SPDX-License-Identifier: GPL-3.0-or-later
// The side-view probe tip (thesis 3.1.1, template matching; issue 4) against the simulator's truth.
// The template is cut at a home position with the tip marked at project("side", probeTipUm()); the
// probe then moves rigidly (x and z: the side camera looks along world y) and the matched tip is
// compared with the projected truth. The side camera has a fixed magnification, so the cases are
// the probe's depth (its distance from the side camera's focal plane sets the blur) and its
// position, not the zoom. Default side camera, shot and read noise on, spheres on the glass.
#include <algorithm>
#include <chrono>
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

#include "core/vision/Probe.h"
#include "devices/sim/SimWorld.h"
#include "tests/sim/IdealOptics.h"
#include "tests/sim/vision/ToolTruth.h"

namespace umanip::vision {
namespace {

using sim::SimWorld;

constexpr double kDeg = std::numbers::pi / 180.0;
// The geometry and noise this test configures (so it does not depend on the shipped defaults).
constexpr double kProbeAzimuthDeg = 200.0;
constexpr double kProbeTiltDeg = 20.0;
constexpr double kReadNoiseDn = 1.0;
constexpr double kElectronsPerDn = 40.0;

nlohmann::json simConfig(bool noise) {
  return umanip::testing::withIdealOptics(
      {{"zoom_focus", {{"zoom", 2.0}, {"focus_um", 20.0}}},
       {"scene", {{"sphere_diameter_um", 40.0}, {"sphere_count", 20}}},
       {"probe",
        {{"azimuth_deg", kProbeAzimuthDeg},
         {"tilt_deg", kProbeTiltDeg},
         {"width_um", 40.0},
         {"taper_um", 60.0},
         {"thickness_um", 6.0}}},
       {"cameras", {{"side", {{"read_noise_dn", kReadNoiseDn}, {"e_per_dn", kElectronsPerDn}}}}},
       {"noise", noise}});
}

/// Image direction (holder -> tip) of the probe in the side view.
double sideAxis(const SimWorld& w) {
  const Eigen::Vector3d back(std::cos(kProbeAzimuthDeg * kDeg) * std::cos(kProbeTiltDeg * kDeg),
                             std::sin(kProbeAzimuthDeg * kDeg) * std::cos(kProbeTiltDeg * kDeg),
                             std::sin(kProbeTiltDeg * kDeg));
  const auto a = w.projectUnbounded("side", w.probeTipUm());
  const auto b = w.projectUnbounded("side", w.probeTipUm() + 200.0 * back);
  return std::atan2(a->v_px - b->v_px, a->u_px - b->u_px);
}

/// The template's patch, as the detect experiment cuts it: the bounding box of the tip + 20 px
/// beyond it and 60 px back along the probe, plus 12 px.
cv::Rect templatePatch(double tu, double tv, double axis, const cv::Size& frame) {
  const double au = std::cos(axis);
  const double av = std::sin(axis);
  const double u0 = std::min(tu + 20.0 * au, tu - 60.0 * au) - 12.0;
  const double u1 = std::max(tu + 20.0 * au, tu - 60.0 * au) + 12.0;
  const double v0 = std::min(tv + 20.0 * av, tv - 60.0 * av) - 12.0;
  const double v1 = std::max(tv + 20.0 * av, tv - 60.0 * av) + 12.0;
  return cv::Rect(static_cast<int>(u0), static_cast<int>(v0), static_cast<int>(u1 - u0),
                  static_cast<int>(v1 - v0)) &
         cv::Rect(0, 0, frame.width, frame.height);
}

double noiseLimitPx(const cv::Mat& clean, const cv::Rect& patch) {
  return sim::testing::templateNoiseLimitPx(clean, patch, kElectronsPerDn, kReadNoiseDn);
}

struct Stats {
  double se = 0.0, max = 0.0;
  int n = 0;
  void add(double e) {
    se += e * e;
    max = std::max(max, e);
    ++n;
  }
  double rmse() const { return n > 0 ? std::sqrt(se / n) : 0.0; }
};

/// Renders a side frame. renderNow's noise depends on the world time only, so the clock is moved
/// on by 1 ms first: every frame gets its own noise (two frames of a real camera never share it;
/// with the same noise in the template and the frame, the noise itself would match at zero shift).
cv::Mat sideFrame(SimWorld& w, bool noise) {
  EXPECT_TRUE(w.advanceTo(w.now() + std::chrono::milliseconds(1)));
  return w.renderNow("side", noise);
}

struct Result {
  Stats err;
  double noise_limit_px = 0.0;  // RMS over the homes
  int failures = 0;
};

/// For each home (probe depth y, position x, tip 150 um above the glass): template there, then
/// 12 random rigid moves (x +-80 um, z -40..+60 um: 33 x 41 px, arbitrary sub-pixel phase) and a
/// sweep of z over one pixel in 0.1 px steps (the phase where a quadratic through the 3x3 scores
/// erred most: 1.2 px along the probe).
Result run(bool noise) {
  Result out;
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> dmove(-80.0, 80.0);
  std::uniform_real_distribution<double> dlift(-40.0, 60.0);
  const std::vector<Eigen::Vector3d> homes = {
      {-300.0, -400.0, 150.0}, {0.0, 0.0, 150.0}, {250.0, 300.0, 150.0}};
  double limit_se = 0.0;
  for (std::size_t h = 0; h < homes.size(); ++h) {
    auto w_or = SimWorld::create(simConfig(noise), 40 + h);
    EXPECT_TRUE(w_or) << w_or.error().toString();
    if (!w_or) {
      ++out.failures;
      continue;
    }
    SimWorld& w = **w_or;
    EXPECT_TRUE(w.placeProbeTipUm(homes[h]));
    const cv::Mat home = sideFrame(w, noise);
    const auto hp = w.project("side", w.probeTipUm());
    EXPECT_TRUE(hp);
    if (!hp) {
      ++out.failures;
      continue;
    }
    const cv::Rect patch = templatePatch(hp->u_px, hp->v_px, sideAxis(w), home.size());
    const double limit = noiseLimitPx(w.renderNow("side", false), patch);
    limit_se += limit * limit;
    auto tmpl = makeProbeTemplate(home, patch, hp->u_px, hp->v_px);
    EXPECT_TRUE(tmpl) << tmpl.error().toString();
    if (!tmpl) {
      ++out.failures;
      continue;
    }
    const double um_per_px = w.cameraTruth("side").um_per_px;
    std::vector<Eigen::Vector3d> moves;
    for (int k = 0; k < 12; ++k) {
      moves.emplace_back(dmove(rng), 0.0, dlift(rng));
    }
    for (int k = 1; k <= 10; ++k) {
      moves.emplace_back(0.0, 0.0, 0.1 * k * um_per_px);
    }
    for (const auto& mv : moves) {
      EXPECT_TRUE(w.placeProbeTipUm(homes[h] + mv));
      const cv::Mat img = sideFrame(w, noise);
      const auto tp = w.project("side", w.probeTipUm());
      auto m = matchProbeTemplate(img, *tmpl);
      if (!m || !tp) {
        ++out.failures;
        ADD_FAILURE() << "home " << h << " move (" << mv.x() << ", " << mv.z() << ") um: "
                      << (m ? std::string("tip not in the frame") : m.error().toString());
        continue;
      }
      EXPECT_GT(m->score, 0.95);
      out.err.add(std::hypot(m->tip_u_px - tp->u_px, m->tip_v_px - tp->v_px));
    }
  }
  out.noise_limit_px = std::sqrt(limit_se / static_cast<double>(homes.size()));
  return out;
}

// Noise off: what is left is the estimator's own error (bicubic interpolation, 8-bit rounding,
// radial distortion and vignetting over a move). Measured 0.008-0.014 px rms, 0.03 px at most.
TEST(ProbeSideTruth, NoiseFreeTipWithinTwoHundredthsOfAPixel) {
  const Result r = run(false);
  std::printf("side tip, noise off: rmse %.4f max %.4f px over %d frames\n", r.err.rmse(),
              r.err.max, r.err.n);
  EXPECT_EQ(r.failures, 0);
  EXPECT_LE(r.err.rmse(), 0.02);
  EXPECT_LE(r.err.max, 0.05);
}

// Noise on (shot noise at e_per_dn = 40 plus 1 DN read noise: 2.6 DN on the 235 DN background).
// The bound is derived from that noise: the Cramer-Rao limit of the template's shift (0.02-0.03 px:
// the probe's image is a thin bar, so nearly all the information along its axis comes from the
// few pixels of its end), times 2 for the estimator's efficiency (it smooths both images by a
// 1-px Gaussian first; measured 1.0-1.4 times the limit), plus the noise-free error above (0.02
// px). The max allows 4 times the limit (66 frames of a 2-D error) plus 0.05 px.
TEST(ProbeSideTruth, NoisyTipNoiseLimited) {
  const Result r = run(true);
  const double rmse_bound = 2.0 * r.noise_limit_px + 0.02;
  const double max_bound = 4.0 * r.noise_limit_px + 0.05;
  std::printf(
      "side tip, noise on: rmse %.4f max %.4f px over %d frames (noise limit %.4f px; bounds "
      "%.3f / %.3f px)\n",
      r.err.rmse(), r.err.max, r.err.n, r.noise_limit_px, rmse_bound, max_bound);
  EXPECT_EQ(r.failures, 0);
  EXPECT_GT(r.noise_limit_px, 0.0);
  EXPECT_LE(r.err.rmse(), rmse_bound);
  EXPECT_LE(r.err.max, max_bound);
  EXPECT_LE(r.err.rmse(), 0.1);  // the sub-pixel requirement, with margin
}

// Bad input is an error value with a reason, never a crash or a fake match.
TEST(ProbeSideTruth, BadInputIsAnError) {
  auto w_or = SimWorld::create(simConfig(true), 7);
  ASSERT_TRUE(w_or) << w_or.error().toString();
  SimWorld& w = **w_or;
  ASSERT_TRUE(w.placeProbeTipUm({0.0, 0.0, 150.0}));
  const cv::Mat home = sideFrame(w, true);
  const auto hp = w.project("side", w.probeTipUm());
  ASSERT_TRUE(hp);
  const cv::Rect patch = templatePatch(hp->u_px, hp->v_px, sideAxis(w), home.size());
  auto tmpl = makeProbeTemplate(home, patch, hp->u_px, hp->v_px);
  ASSERT_TRUE(tmpl) << tmpl.error().toString();

  auto expectInvalid = [](const Expected<TemplateMatch>& m, const char* what) {
    ASSERT_FALSE(m) << what;
    EXPECT_EQ(m.error().code(), ErrorCode::InvalidArgument) << what;
    EXPECT_FALSE(m.error().message().empty()) << what;
  };
  // A template larger than the image (a frame cropped below the template's size).
  const cv::Mat small = home(cv::Rect(0, 0, patch.width - 1, patch.height + 10)).clone();
  auto m = matchProbeTemplate(small, *tmpl);
  expectInvalid(m, "template wider than the image");
  if (!m) {
    EXPECT_NE(m.error().message().find("larger"), std::string::npos) << m.error().message();
  }
  expectInvalid(
      matchProbeTemplate(home(cv::Rect(0, 0, patch.width + 10, patch.height - 1)).clone(), *tmpl),
      "template taller than the image");
  // Empty image, empty template.
  m = matchProbeTemplate(cv::Mat(), *tmpl);
  expectInvalid(m, "empty image");
  if (!m) {
    EXPECT_NE(m.error().message().find("empty"), std::string::npos) << m.error().message();
  }
  expectInvalid(matchProbeTemplate(home, ProbeTemplate{}), "empty template");
  // Wrong pixel types, of the image and of the template.
  for (int type : {CV_16UC1, CV_32FC1, CV_8UC3}) {
    cv::Mat other;
    if (type == CV_8UC3) {
      cv::Mat ch[] = {home, home, home};
      cv::merge(ch, 3, other);
    } else {
      home.convertTo(other, type);
    }
    m = matchProbeTemplate(other, *tmpl);
    expectInvalid(m, "wrong image type");
    if (!m) {
      EXPECT_NE(m.error().message().find("CV_8UC1"), std::string::npos) << m.error().message();
    }
    auto t2 = makeProbeTemplate(other, patch, hp->u_px, hp->v_px);
    ASSERT_FALSE(t2);
    EXPECT_EQ(t2.error().code(), ErrorCode::InvalidArgument);
    ProbeTemplate bad = *tmpl;
    bad.patch.convertTo(bad.patch, type == CV_8UC3 ? CV_32FC1 : type);
    expectInvalid(matchProbeTemplate(home, bad), "wrong template type");
  }
  // makeProbeTemplate: empty image, a patch outside the frame, a non-finite tip.
  EXPECT_FALSE(makeProbeTemplate(cv::Mat(), patch, hp->u_px, hp->v_px));
  EXPECT_FALSE(makeProbeTemplate(home, cv::Rect(home.cols - 10, 0, 40, 40), 0.0, 0.0));
  EXPECT_FALSE(makeProbeTemplate(home, patch, std::nan(""), hp->v_px));
  // The probe out of the frame: "not found", not a match on the glass or a sphere.
  ASSERT_TRUE(w.placeProbeTipUm({0.0, 0.0, 3000.0}));
  m = matchProbeTemplate(sideFrame(w, true), *tmpl);
  ASSERT_FALSE(m);
  EXPECT_EQ(m.error().code(), ErrorCode::NotSupported);
}

}  // namespace
}  // namespace umanip::vision
