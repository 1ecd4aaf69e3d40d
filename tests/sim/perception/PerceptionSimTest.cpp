// SPDX-License-Identifier: GPL-3.0-or-later
// The perception pipelines against the simulator's truth (issue 10): the gripper opening (found,
// tracked, fused with the gripper stage's encoders) and the side-view probe tip (its end found,
// its template cut there, tracked), on rendered frames with the configured noise, the tools moving
// along smooth paths. The simulator is the ground truth here only: the pipelines see the frames,
// the stage positions (what the encoders report: the stage's true position, their 5 nm noise left
// out) and a Jacobian (the simulator's local one, standing in for a calibration's).
// Tolerances follow the configured noise (shot noise at 40 e-/DN plus 1 DN read noise).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <numbers>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "core/perception/GripperPipeline.h"
#include "core/perception/SideTipPipeline.h"
#include "core/vision/Spheres.h"
#include "devices/sim/SimWorld.h"
#include "tests/sim/IdealOptics.h"
#include "tests/sim/vision/ToolTruth.h"
#include "tests/unit/perception/PerceptionRig.h"

namespace umanip {
namespace {

using sim::SimWorld;

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr double kReadNoiseDn = 1.0;
constexpr double kElectronsPerDn = 40.0;
constexpr double kProbeThicknessUm = 6.0;
const sim::testing::JawGeometry kJaws{-10.0, 200.0, 60.0, 60.0};

// Ideal optics and mechanics: the fused estimates are scored within bounds from the pixel noise.
nlohmann::json simConfig(double zoom) {
  return umanip::testing::withIdealMechanics(umanip::testing::withIdealOptics(
      {{"zoom_focus", {{"zoom", zoom}, {"focus_um", 20.0}}},
       {"scene", {{"sphere_diameter_um", 40.0}, {"sphere_count", 20}}},
       {"probe",
        {{"azimuth_deg", 200.0},
         {"tilt_deg", 20.0},
         {"width_um", 40.0},
         {"taper_um", 60.0},
         {"thickness_um", kProbeThicknessUm}}},
       {"gripper",
        {{"azimuth_deg", kJaws.azimuth_deg},
         {"jaw_width_um", kJaws.jaw_width_um},
         {"jaw_height_um", kJaws.jaw_height_um},
         {"opening_um", kJaws.opening_um}}},
       {"cameras",
        {{"fine", {{"read_noise_dn", kReadNoiseDn}, {"e_per_dn", kElectronsPerDn}}},
         {"side", {{"read_noise_dn", kReadNoiseDn}, {"e_per_dn", kElectronsPerDn}}}}},
       {"noise", true}}));
}

/// Gray-level noise (1 sigma) at a level: shot noise through the conversion gain plus read noise.
double noiseDn(double level) {
  return std::sqrt(level / kElectronsPerDn + kReadNoiseDn * kReadNoiseDn);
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

/// The image-to-stage Jacobian of a point rigid on a stage (2x3, px per um), by central
/// differences of the simulator's projection: the local truth a calibration estimates.
template <typename ImagePoint>
ImageJacobian stageJacobian(SimWorld& w, const std::string& stage, ImagePoint point) {
  const std::vector<double> p0 = w.stageTruthUm(stage);
  ImageJacobian j(2, 3);
  constexpr double h = 5.0;
  for (int a = 0; a < 3; ++a) {
    std::vector<double> p = p0;
    p[static_cast<std::size_t>(a)] = p0[static_cast<std::size_t>(a)] + h;
    EXPECT_TRUE(w.placeStageUm(stage, p));
    const Eigen::Vector2d plus = point();
    p[static_cast<std::size_t>(a)] = p0[static_cast<std::size_t>(a)] - h;
    EXPECT_TRUE(w.placeStageUm(stage, p));
    j.col(a) = (plus - point()) / (2 * h);
  }
  EXPECT_TRUE(w.placeStageUm(stage, p0));
  return j;
}

/// A frame of `camera` exposed at t_s (renderNow's noise follows the world's time: the world is
/// moved there first, so every frame has its own noise).
cv::Mat frameAt(SimWorld& w, const std::string& camera, double t_s) {
  EXPECT_TRUE(w.advanceTo(fromSeconds(t_s)));
  return w.renderNow(camera, true);
}

// ---- gripper ------------------------------------------------------------------------------------

/// The noise-limited sigma (px) of the opening centre in a frame: the centre lies on the jaw tips'
/// ends, each located along the axis by a line through its half-level crossings at n_depth depths
/// (Gripper.cpp: from 2 sigma + 2 = 4 px to 0.6 of the jaw's width, at most 12 px more, 1 px
/// apart), extrapolated to the inner edge at depth 0; one crossing's sigma is the noise over the
/// end's gradient (measured on the noise-free frame); the inner edges, fitted over hundreds of
/// scan lines, add next to nothing. The two ends average: / sqrt 2.
double gripperCentreSigmaPx(const cv::Mat& clean, const sim::CameraTruth& ct,
                            const Eigen::Vector2d& corner, double axis_rad, double bg) {
  const Eigen::Vector2d a(std::cos(axis_rad), std::sin(axis_rad));
  // The steepest gradient along the axis across the end, a few px into the jaw.
  double g = 0.0;
  for (double depth : {4.0, 6.0, 8.0}) {
    for (double s = -6.0; s <= 6.0; s += 0.5) {
      const Eigen::Vector2d n(-a.y(), a.x());
      for (int side : {-1, 1}) {
        const Eigen::Vector2d p = corner + s * a + side * depth * n;
        const int x = static_cast<int>(std::lround(p.x()));
        const int y = static_cast<int>(std::lround(p.y()));
        if (x < 1 || y < 1 || x >= clean.cols - 1 || y >= clean.rows - 1) {
          continue;
        }
        const Eigen::Vector2d grad(
            0.5 * (clean.at<std::uint8_t>(y, x + 1) - clean.at<std::uint8_t>(y, x - 1)),
            0.5 * (clean.at<std::uint8_t>(y + 1, x) - clean.at<std::uint8_t>(y - 1, x)));
        g = std::max(g, std::abs(grad.dot(a)));
      }
    }
  }
  const double jaw_px = kJaws.jaw_width_um / ct.um_per_px;
  const double d0 = 4.0;
  const double d1 = std::max(d0 + 2.0, std::min(0.6 * jaw_px, d0 + 12.0));
  double sd = 0.0, sdd = 0.0;
  int n = 0;
  for (double d = d0; d <= d1; d += 1.0, ++n) {
    sd += d;
    sdd += d * d;
  }
  const double mean = sd / n;
  const double intercept_factor = std::sqrt(1.0 / n + mean * mean / (sdd - n * mean * mean));
  return noiseDn(0.5 * bg) / g * intercept_factor / std::sqrt(2.0);
}

struct GripperRun {
  Stats measured;  ///< the raw detections against the silhouette's centre
  Stats fused;     ///< the pipeline's position
  double sigma_px = 0.0;
  double bound_rmse = 0.0;
  double bound_max = 0.0;
  int rejected = 0;
};

// The gripper brought into the fine view, then moved by its stage along a circle of 40 px radius
// in 2 s (up to 4 px per frame). The pipeline is told the jaws' width only (as an operator's
// config: the search's reduction depends on it), not where they are or which way they point.
// Bounds per frame: 3 noise sigmas of the centre (above) plus the detector's own model error, 0.03
// px (VisionSimTest: noise-free 0.005-0.01 px, the along-axis mean within 0.03 px); the rmse 2
// sigmas plus that. The fused position may not be worse.
GripperRun runGripper(double zoom, bool clear) {
  GripperRun r;
  auto w_or = SimWorld::create(simConfig(zoom), 77);
  if (!w_or) {
    ADD_FAILURE() << w_or.error().toString();
    return r;
  }
  SimWorld& w = **w_or;
  const sim::CameraTruth ct = w.cameraTruth("fine");
  // The opening at the image centre (worldAtPixel: where the fine camera sees it).
  const auto target =
      w.worldAtPixel("fine", 0.45 * ct.width, 0.55 * ct.height, w.gripperCentreUm().z());
  if (!target) {
    ADD_FAILURE() << "no world point at the image centre";
    return r;
  }
  std::vector<double> g0 = w.stageTruthUm("gripper");
  g0[0] += target->x() - w.gripperCentreUm().x();
  g0[1] += target->y() - w.gripperCentreUm().y();
  EXPECT_TRUE(w.placeStageUm("gripper", g0));
  // Nothing touching the jaws anywhere on the path below (the accuracy case; a sphere against a jaw
  // end is VisionSimTest's, and the fusion's gate is ProbeTipPipelineTest's).
  const double radius_px = 40.0;
  const double path_um = 2.0 * radius_px * ct.um_per_px;
  std::vector<sim::SphereSpec> keep;
  for (const auto& s : w.spheres()) {
    if (std::hypot(s.x_um - target->x(), s.y_um - target->y()) >
        0.5 * kJaws.opening_um + kJaws.jaw_width_um + 0.5 * s.diameter_um + path_um + 15.0) {
      keep.push_back({s.x_um, s.y_um, s.diameter_um});
    }
  }
  if (clear) {
    w.setSpheres(keep);
    w.clearDust();
  }
  auto centre = [&]() { return sim::testing::gripperSilhouetteCentre(w, "fine"); };
  const ImageJacobian J = stageJacobian(w, "gripper", centre);

  testing::PerceptionRig rig;
  rig.jacobians[{"fine", "gripper"}] = J;
  GripperPipelineConfig cfg;
  cfg.search.detector.min_jaw_width_px = 0.5 * kJaws.jaw_width_um / ct.um_per_px;
  auto pipe_or = GripperPipeline::create(cfg);
  if (!pipe_or) {
    ADD_FAILURE() << pipe_or.error().toString();
    return r;
  }
  GripperPipeline& pipe = **pipe_or;

  // The path: a circle in the image, its stage motion through J's x-y block.
  const Eigen::Matrix2d Jxy = J.leftCols<2>();
  const double period_s = 2.0;
  auto stageAt = [&](double t) {
    const double ph = 2 * std::numbers::pi * t / period_s;
    const Eigen::Vector2d d_um =
        Jxy.inverse() * Eigen::Vector2d(radius_px * (std::cos(ph) - 1.0), radius_px * std::sin(ph));
    std::vector<double> p = g0;
    p[0] += d_um.x();
    p[1] += d_um.y();
    return p;
  };
  auto velocityAt = [&](double t) {
    const double ph = 2 * std::numbers::pi * t / period_s;
    const double k = 2 * std::numbers::pi / period_s;
    const Eigen::Vector2d v_um = Jxy.inverse() * Eigen::Vector2d(-radius_px * k * std::sin(ph),
                                                                 radius_px * k * std::cos(ph));
    return std::vector<double>{v_um.x(), v_um.y(), 0.0};
  };

  double t = 0.0;
  int frames_to_find = -1;
  Stats& measured = r.measured;
  Stats& fused = r.fused;
  double bound_max = 0.0, sigma_se = 0.0;
  int tracked = 0;
  for (int k = 0; k < 160; ++k, t += rig.frame_period_s) {
    const bool moving = frames_to_find >= 0;
    const double tm = moving ? t - (frames_to_find + 1) * rig.frame_period_s : 0.0;
    const std::vector<double> p = moving ? stageAt(tm) : g0;
    EXPECT_TRUE(w.placeStageUm("gripper", p));
    rig.commanded_v_um_s["gripper"] = moving ? velocityAt(tm) : std::vector<double>{0, 0, 0};
    rig.stages.record("gripper", fromSeconds(t), p);
    const cv::Mat img = frameAt(w, "fine", t);
    auto out = rig.tick(pipe, "fine", img, t);
    auto f = out.features.find("gripper_centre");
    if (f == out.features.end() || !f->second.valid) {
      EXPECT_LT(frames_to_find, 0) << "lost at frame " << k;
      continue;
    }
    if (frames_to_find < 0) {
      frames_to_find = k;
      EXPECT_TRUE(testing::hasEvent(out, "gripper_centre_found"));
    }
    // Clear jaws are detected in every frame; a sphere against one may hide its end.
    EXPECT_TRUE(f->second.detected || !clear) << "frame " << k;
    const Eigen::Vector2d truth = centre();
    if (f->second.detected) {
      measured.add(
          std::hypot(f->second.measured.u_px - truth.x(), f->second.measured.v_px - truth.y()));
    }
    fused.add(std::hypot(f->second.position.u_px - truth.x(), f->second.position.v_px - truth.y()));
    const auto bg = vision::backgroundLevel(img);
    if (!bg) {
      ADD_FAILURE() << bg.error().toString();
      return r;
    }
    const cv::Mat clean = w.renderNow("fine", false);
    const double sigma =
        gripperCentreSigmaPx(clean, ct, sim::testing::jawSilhouetteCorner(w, "fine", -1),
                             pipe.params()->axis_angle_rad, *bg);
    sigma_se += sigma * sigma;
    bound_max = std::max(bound_max, 3.0 * sigma + 0.03);
    if (++tracked >= 60) {
      break;
    }
  }
  EXPECT_GE(frames_to_find, 0) << "zoom " << zoom << ": the gripper was never found";
  EXPECT_EQ(tracked, 60);
  r.sigma_px = std::sqrt(sigma_se / std::max(1, tracked));
  r.bound_rmse = 2.0 * r.sigma_px + 0.03;
  r.bound_max = bound_max;
  r.rejected = pipe.rejected();
  std::printf(
      "gripper zoom %.0f%s: found after %d frames (direction %.2f deg); measured rmse %.3f max "
      "%.3f px, fused rmse %.3f max %.3f px (noise sigma %.3f px; bounds %.3f / %.3f px); %d "
      "rejected\n",
      zoom, clear ? "" : " with the spheres", frames_to_find + 1,
      pipe.params() ? pipe.params()->axis_angle_rad / kDeg : 0.0, r.measured.rmse(), r.measured.max,
      r.fused.rmse(), r.fused.max, r.sigma_px, r.bound_rmse, r.bound_max, r.rejected);
  return r;
}

class GripperSim : public ::testing::TestWithParam<double> {};

TEST_P(GripperSim, FoundTrackedAndFusedWithinTheNoise) {
  const GripperRun r = runGripper(GetParam(), true);
  EXPECT_LE(r.measured.rmse(), r.bound_rmse);
  EXPECT_LE(r.measured.max, r.bound_max);
  EXPECT_LE(r.fused.rmse(), r.bound_rmse);
  EXPECT_LE(r.fused.max, r.bound_max);
  EXPECT_EQ(r.rejected, 0);
}

INSTANTIATE_TEST_SUITE_P(Zoom, GripperSim, ::testing::Values(1.0, 2.0, 4.0));

// The same at 1x with the sphere field and the dust left in place: on the path a sphere comes
// against a jaw's end and corrupts detections by far more than the fusion's gate. The fusion's
// contract: those are rejected, so its position never strays by a gate (it still follows the
// corrupted detections that fall inside the gate, through its low-pass), and it is better than the
// raw detections.
TEST(GripperSim, DetectionsCorruptedBySpheresAreRejectedByTheFusion) {
  const GripperRun r = runGripper(1.0, false);
  const double gate = TipFusionParams{}.gate_px;
  EXPECT_GT(r.measured.max, gate);
  EXPECT_GE(r.rejected, 1);
  EXPECT_LT(r.fused.max, gate);
  EXPECT_LT(r.fused.rmse(), r.measured.rmse());
}

// ---- side-view tip ------------------------------------------------------------------------------

/// The centre of the probe's end in the side view: the tip of its lower face (probeTipUm, what
/// touches the glass) and of its upper face project kProbeThicknessUm apart, and the end the
/// search locates is the middle of that short edge.
Eigen::Vector2d sideEndCentre(const SimWorld& w) {
  const auto lo = w.projectUnbounded("side", w.probeTipUm());
  const auto hi =
      w.projectUnbounded("side", w.probeTipUm() + Eigen::Vector3d(0, 0, kProbeThicknessUm));
  return 0.5 * Eigen::Vector2d(lo->u_px + hi->u_px, lo->v_px + hi->v_px);
}

// The probe at three homes (depths in the side camera's field and positions across it), its end
// found and the template cut there by the pipeline alone; then a smooth rigid path (x +-60 um,
// z +-40 um over 2 s) with the commanded velocity through the simulator's Jacobian of the side
// camera. Bounds: the found end within 0.35 px of the end's centre (a systematic term, not noise:
// the half-level contour of a thin bar blurred by the side view's defocus; measured 0.1-0.2 px in
// the focal plane, 0.7 px at 400 um from it, so the homes stay within 300 um); the tracked tip's
// displacement against the truth's noise-limited, as in ProbeSideSimTest: rmse within 2 times the
// Cramer-Rao limit of the cut template plus 0.02 px, max within 4 times plus 0.05 px.
TEST(SideTipSim, EndFoundAndTrackedWithinTheNoise) {
  const std::vector<Eigen::Vector3d> homes = {
      {0.0, 0.0, 150.0}, {-250.0, 150.0, 120.0}, {200.0, -250.0, 180.0}};
  for (std::size_t h = 0; h < homes.size(); ++h) {
    auto w_or = SimWorld::create(simConfig(2.0), 30 + h);
    ASSERT_TRUE(w_or) << w_or.error().toString();
    SimWorld& w = **w_or;
    ASSERT_TRUE(w.placeProbeTipUm(homes[h]));
    auto tip = [&]() {
      const auto q = w.projectUnbounded("side", w.probeTipUm());
      return Eigen::Vector2d(q->u_px, q->v_px);
    };
    const ImageJacobian J = stageJacobian(w, "probe", tip);
    const std::vector<double> p0 = w.stageTruthUm("probe");

    testing::PerceptionRig rig;
    rig.jacobians[{"side", "probe"}] = J;
    SideTipPipeline pipe(SideTipPipelineConfig{});
    double t = 0.0;
    rig.stages.record("probe", fromSeconds(t), p0);
    auto out = rig.tick(pipe, "side", frameAt(w, "side", t), t);
    ASSERT_TRUE(pipe.templateTip()) << "home " << h << ": not found";
    const Eigen::Vector2d found(pipe.templateTip()->u_px, pipe.templateTip()->v_px);
    const Eigen::Vector2d home_truth = tip();
    const double end_err = (found - sideEndCentre(w)).norm();
    EXPECT_TRUE(testing::hasEvent(out, "probe_tip_side_found"));
    // The noise limit of the template the pipeline cut (its patch in the home frame).
    const vision::ProbeTemplate& tm = *pipe.probeTemplate();
    const cv::Rect patch(static_cast<int>(std::lround(found.x() - tm.tip_u_px)),
                         static_cast<int>(std::lround(found.y() - tm.tip_v_px)), tm.patch.cols,
                         tm.patch.rows);
    const double limit = sim::testing::templateNoiseLimitPx(w.renderNow("side", false), patch,
                                                            kElectronsPerDn, kReadNoiseDn);
    // The path.
    const double omega = std::numbers::pi;  // a period of 2 s
    Stats err;
    for (int k = 1; k <= 60; ++k) {
      t += rig.frame_period_s;
      std::vector<double> p = p0;
      p[0] += 60.0 * std::sin(omega * t);
      p[2] += 40.0 * (1.0 - std::cos(omega * t));
      ASSERT_TRUE(w.placeStageUm("probe", p));
      rig.commanded_v_um_s["probe"] = {60.0 * omega * std::cos(omega * t), 0.0,
                                       40.0 * omega * std::sin(omega * t)};
      rig.stages.record("probe", fromSeconds(t), p);
      out = rig.tick(pipe, "side", frameAt(w, "side", t), t);
      ASSERT_TRUE(out.features.count("probe_tip_side"));
      const FeatureState& f = out.features.at("probe_tip_side");
      ASSERT_TRUE(f.valid && f.detected) << "home " << h << ": lost at frame " << k;
      const Eigen::Vector2d moved = Eigen::Vector2d(f.measured.u_px, f.measured.v_px) - found;
      err.add((moved - (tip() - home_truth)).norm());
    }
    const double rmse_bound = 2.0 * limit + 0.02;
    const double max_bound = 4.0 * limit + 0.05;
    std::printf(
        "side tip home %zu: end found %.3f px from the end's centre; tracked displacement rmse "
        "%.4f "
        "max %.4f px over %d frames (noise limit %.4f px; bounds %.3f / %.3f px)\n",
        h, end_err, err.rmse(), err.max, err.n, limit, rmse_bound, max_bound);
    EXPECT_LE(end_err, 0.35) << "home " << h;
    EXPECT_LE(err.rmse(), rmse_bound) << "home " << h;
    EXPECT_LE(err.max, max_bound) << "home " << h;
  }
}

}  // namespace
}  // namespace umanip
