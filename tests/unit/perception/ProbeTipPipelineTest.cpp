// SPDX-License-Identifier: GPL-3.0-or-later
// ProbeTipPipeline on synthetic top views: the probe is drawn (SyntheticScene) where a known
// image-to-stage map puts it, s = c0 + J p, for the stage position p the "encoders" report; the
// pipeline sees only the frames, the encoder history, the commanded velocity and the Jacobian the
// "engine" holds. It must acquire the probe by itself, track it under commanded motion, re-anchor
// its encoder fusion when the Jacobian changes and reject a detection that disagrees with the
// encoders.
#include <algorithm>
#include <cmath>
#include <utility>
#include <vector>

#include <Eigen/Core>
#include <gtest/gtest.h>

#include "core/perception/ProbeTipPipeline.h"
#include "tests/unit/perception/PerceptionRig.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace umanip {
namespace {

using testing::PerceptionRig;
using vision::testing::SynthCanvas;

constexpr double kAngleRad = 0.5;  // the probe points down-right; its body runs out up-left
constexpr double kWidthPx = 16.0;
// The synthetic detector's accuracy on a flat end, noise 2 gray (ProbeTest: rmse 0.2 px): the
// bound of every position check.
constexpr double kTipTolPx = 0.4;

/// The synthetic workstation: the probe tip's image position for a stage position.
struct World {
  ImageJacobian J = (ImageJacobian(2, 3) << 0.8, 0.05, 0.0, -0.04, 0.8, 0.0).finished();
  Eigen::Vector2d c0{40.0, -10.0};
  Eigen::Vector2d tip(const std::vector<double>& p_um) const {
    return c0 + J * Eigen::Vector3d(p_um[0], p_um[1], p_um[2]);
  }
  cv::Mat frame(const Eigen::Vector2d& tip_px, std::uint64_t seed) const {
    SynthCanvas c(480, 360);
    c.probe(tip_px.x(), tip_px.y(), kAngleRad, kWidthPx, 700.0, 0.0);
    c.sphere(400.0, 60.0, 10.0);
    return c.finish(0.8, 2.0, seed);
  }
};

ProbeTipPipelineConfig config() {
  ProbeTipPipelineConfig c;
  c.search.detector.min_width_px = 8;
  c.search.detector.max_width_px = 30;
  return c;
}

double dist(const PointPx& a, const Eigen::Vector2d& b) {
  return std::hypot(a.u_px - b.x(), a.v_px - b.y());
}

/// Ticks with a static probe until the tip is tracked; returns the frames used.
int acquire(ProbeTipPipeline& pipe, PerceptionRig& rig, const World& w,
            const std::vector<double>& p, double& t_s) {
  for (int k = 0; k < 20; ++k, t_s += rig.frame_period_s) {
    rig.stages.record("probe", fromSeconds(t_s), p);
    auto out = rig.tick(pipe, "fine", w.frame(w.tip(p), 100 + k), t_s);
    auto f = out.features.find("probe_tip");
    if (f != out.features.end() && f->second.valid && f->second.detected) {
      t_s += rig.frame_period_s;
      return k + 1;
    }
  }
  return -1;
}

TEST(ProbeTipPipeline, AcquiresTheProbeByItself) {
  World w;
  PerceptionRig rig;
  ProbeTipPipeline pipe(config());
  const std::vector<double> p = {150.0, 200.0, 30.0};
  bool found_event = false;
  double t = 0.0;
  int frames = 0;
  PerceptionOutput out;
  for (; frames < 20; ++frames, t += rig.frame_period_s) {
    rig.stages.record("probe", fromSeconds(t), p);
    out = rig.tick(pipe, "fine", w.frame(w.tip(p), 7 + frames), t);
    found_event = found_event || testing::hasEvent(out, "probe_tip_found");
    if (out.features.count("probe_tip") && out.features.at("probe_tip").valid) {
      break;
    }
  }
  ASSERT_LT(frames, 20) << "never found";
  EXPECT_TRUE(found_event);
  // The search is spread over ticks (36 directions, 9 per tick), then tracking starts.
  EXPECT_EQ(frames, 3);
  ASSERT_TRUE(pipe.params());
  EXPECT_NEAR(std::remainder(pipe.params()->axis_angle_rad - kAngleRad, 2 * M_PI), 0.0, 0.01);
  const FeatureState& f = out.features.at("probe_tip");
  EXPECT_TRUE(f.detected);
  EXPECT_EQ(f.camera, "fine");
  EXPECT_NEAR(f.frame_t_s, t, 1e-9);
  // No Jacobian yet: the feature is the raw detection.
  EXPECT_LE(dist(f.position, w.tip(p)), kTipTolPx);
  EXPECT_DOUBLE_EQ(f.position.u_px, f.measured.u_px);
  // A tick without a frame keeps the feature but carries no detection.
  auto idle = rig.idle(pipe, t + 0.04);
  ASSERT_TRUE(idle.features.count("probe_tip"));
  EXPECT_FALSE(idle.features.at("probe_tip").detected);
  EXPECT_TRUE(idle.features.at("probe_tip").valid);
}

// The stage moves at 270 um/s (7 px per frame); the Kalman ROI follows it through the Jacobian and
// the fused position is c + J p at every frame.
TEST(ProbeTipPipeline, TracksUnderCommandedMotionWithAJacobian) {
  World w;
  PerceptionRig rig;
  rig.jacobians[{"fine", "probe"}] = w.J;
  ProbeTipPipeline pipe(config());
  std::vector<double> p = {100.0, 150.0, 30.0};
  double t = 0.0;
  ASSERT_GT(acquire(pipe, rig, w, p, t), 0);
  const std::vector<double> v = {240.0, 120.0, 0.0};
  rig.commanded_v_um_s["probe"] = v;
  double worst = 0.0;
  for (int k = 0; k < 30; ++k, t += rig.frame_period_s) {
    for (int i = 0; i < 3; ++i) {
      p[i] += v[i] * rig.frame_period_s;
    }
    rig.stages.record("probe", fromSeconds(t), p);
    auto out = rig.tick(pipe, "fine", w.frame(w.tip(p), 300 + k), t);
    ASSERT_TRUE(out.features.count("probe_tip")) << k;
    const FeatureState& f = out.features.at("probe_tip");
    ASSERT_TRUE(f.valid) << k;
    ASSERT_TRUE(f.detected) << "lost at frame " << k;
    worst = std::max(worst, dist(f.position, w.tip(p)));
    // The search window is where the tip is.
    ASSERT_FALSE(out.overlays.empty());
    const auto& roi = out.overlays.back().points;
    EXPECT_TRUE(roi[0].u_px < w.tip(p).x() && w.tip(p).x() < roi[1].u_px &&
                roi[0].v_px < w.tip(p).y() && w.tip(p).y() < roi[1].v_px)
        << k;
  }
  EXPECT_LE(worst, kTipTolPx);
  EXPECT_EQ(pipe.rejected(), 0);
}

// A recalibration installs another Jacobian: the offset c is re-acquired from the next detection
// (c = s - J_new p). Keeping the old c would put the tip J_new p - J_old p = 0.05 J p (about 8 px
// here) away.
TEST(ProbeTipPipeline, ReAnchorsWhenTheJacobianChanges) {
  World w;
  PerceptionRig rig;
  rig.jacobians[{"fine", "probe"}] = w.J;
  ProbeTipPipeline pipe(config());
  const std::vector<double> p = {150.0, 200.0, 30.0};
  double t = 0.0;
  ASSERT_GT(acquire(pipe, rig, w, p, t), 0);
  const ImageJacobian j_new = 1.05 * w.J;
  ASSERT_GT(
      (j_new * Eigen::Vector3d(p[0], p[1], p[2]) - w.J * Eigen::Vector3d(p[0], p[1], p[2])).norm(),
      20 * kTipTolPx);
  rig.jacobians[{"fine", "probe"}] = j_new;
  rig.stages.record("probe", fromSeconds(t), p);
  auto out = rig.tick(pipe, "fine", w.frame(w.tip(p), 900), t);
  const FeatureState& f = out.features.at("probe_tip");
  ASSERT_TRUE(f.valid && f.detected);
  // Re-anchored on this frame's detection: the fused position is the detection itself.
  EXPECT_NEAR(f.position.u_px, f.measured.u_px, 1e-9);
  EXPECT_NEAR(f.position.v_px, f.measured.v_px, 1e-9);
  EXPECT_LE(dist(f.position, w.tip(p)), kTipTolPx);
  // And it stays there on the next frames (no stale offset comes back).
  for (int k = 1; k < 5; ++k) {
    t += rig.frame_period_s;
    rig.stages.record("probe", fromSeconds(t), p);
    out = rig.tick(pipe, "fine", w.frame(w.tip(p), 900 + k), t);
    EXPECT_LE(dist(out.features.at("probe_tip").position, w.tip(p)), kTipTolPx) << k;
  }
  EXPECT_EQ(pipe.rejected(), 0);
}

// The image shows the tip 3 px away from where the encoders put it (twice the gate): one such
// frame (a speck against the tip, a flicker) is rejected and the fused position stays; when it
// persists (the probe slipped in its holder) the offset is re-acquired after max_rejected frames.
TEST(ProbeTipPipeline, RejectsAnOutlierDetection) {
  World w;
  PerceptionRig rig;
  rig.jacobians[{"fine", "probe"}] = w.J;
  ProbeTipPipelineConfig cfg = config();
  cfg.fusion.max_rejected = 5;
  ASSERT_GT(3.0, 2.0 * cfg.fusion.gate_px - 1e-9);
  ProbeTipPipeline pipe(cfg);
  const std::vector<double> p = {150.0, 200.0, 30.0};
  double t = 0.0;
  ASSERT_GT(acquire(pipe, rig, w, p, t), 0);
  const Eigen::Vector2d slip(3.0, 0.0);
  auto frameAt = [&](const Eigen::Vector2d& shown, std::uint64_t seed) {
    rig.stages.record("probe", fromSeconds(t), p);
    auto out = rig.tick(pipe, "fine", w.frame(shown, seed), t);
    t += rig.frame_period_s;
    return out.features.at("probe_tip");
  };
  // One outlier.
  FeatureState f = frameAt(w.tip(p) + slip, 500);
  ASSERT_TRUE(f.detected);
  EXPECT_LE(dist(f.measured, w.tip(p) + slip), kTipTolPx);  // the image says 3 px off
  EXPECT_LE(dist(f.position, w.tip(p)), kTipTolPx);         // the fusion does not follow
  EXPECT_EQ(pipe.rejected(), 1);
  f = frameAt(w.tip(p), 501);
  EXPECT_LE(dist(f.position, w.tip(p)), kTipTolPx);
  EXPECT_EQ(pipe.rejected(), 1);
  // A lasting slip: rejected max_rejected - 1 times, then the offset follows the detections.
  for (int k = 0; k < cfg.fusion.max_rejected - 1; ++k) {
    f = frameAt(w.tip(p) + slip, 510 + k);
    EXPECT_LE(dist(f.position, w.tip(p)), kTipTolPx) << k;
  }
  f = frameAt(w.tip(p) + slip, 520);
  EXPECT_EQ(pipe.rejected(), 1 + cfg.fusion.max_rejected);
  EXPECT_LE(dist(f.position, w.tip(p) + slip), kTipTolPx);
  f = frameAt(w.tip(p) + slip, 521);
  EXPECT_LE(dist(f.position, w.tip(p) + slip), kTipTolPx);
  EXPECT_EQ(pipe.rejected(), 1 + cfg.fusion.max_rejected);
}

// The zoom turns while the probe stands still: the image is magnified about its centre o by the
// ratio of the zooms, so the tip moves radially (u = o + k (c0 + J p - o)) and the probe widens by
// k. The zoom drive turns at 1.5 per second (the simulator's), and the pipeline reads it at each
// tick, one frame after the exposure (ProbeTipPipelineConfig::zoom). 1x -> 3x in one go (the tip 60
// px from the centre ends 180 px from it, the probe 16 -> 48 px wide) and back: the tip is detected
// in every frame, within the detector's accuracy, and the search window grows and shrinks with the
// probe.
TEST(ProbeTipPipeline, FollowsTheImageThroughALargeZoomChange) {
  const Eigen::Vector2d o(0.5 * (480 - 1), 0.5 * (360 - 1));
  const double rate = 1.5;
  for (const auto& [z0, z1] : {std::pair{1.0, 3.0}, std::pair{3.0, 1.0}}) {
    SCOPED_TRACE("zoom " + std::to_string(z0) + " -> " + std::to_string(z1));
    const double t_start = 0.5;
    auto zoomAt = [&](double t) {
      const double dz = std::clamp(rate * (t - t_start), 0.0, std::abs(z1 - z0));
      return z1 > z0 ? z0 + dz : z0 - dz;
    };
    // The tip's image at zoom 1 sits 60 px left of and 20 px above the centre at p.
    World w;
    const std::vector<double> p = {150.0, 200.0, 30.0};
    w.c0 = o + Eigen::Vector2d(-60.0, -20.0) / z0 - w.J * Eigen::Vector3d(p[0], p[1], p[2]);
    auto shown = [&](double z) -> Eigen::Vector2d { return o + z * (w.tip(p) - o); };
    auto frame = [&](double z, std::uint64_t seed) {
      SynthCanvas c(480, 360);
      c.probe(shown(z).x(), shown(z).y(), kAngleRad, kWidthPx * z, 700.0, 0.0);
      return c.finish(0.8, 2.0, seed);
    };
    PerceptionRig rig;
    rig.jacobians[{"fine", "probe"}] = z0 * w.J;
    double now_s = 0.0;  // the rig's tick: one frame period after the exposure
    ProbeTipPipelineConfig cfg = config();
    cfg.zoom = [&]() -> std::optional<double> { return zoomAt(now_s); };
    cfg.search.detector.max_width_px = 80;
    ProbeTipPipeline pipe(cfg);
    double t = 0.0;
    int k = 0;
    bool tracked = false;
    int roi_largest = 0;
    int roi_smallest = 1 << 20;
    double worst = 0.0;
    int lost_scans_at_start = 0;
    for (; t < t_start + std::abs(z1 - z0) / rate + 0.3; t += rig.frame_period_s, ++k) {
      rig.stages.record("probe", fromSeconds(t), p);
      const double z = zoomAt(t);
      now_s = t + rig.frame_period_s;
      auto out = rig.tick(pipe, "fine", frame(z, 40 + static_cast<std::uint64_t>(k)), t);
      auto f = out.features.find("probe_tip");
      if (!tracked) {
        tracked = f != out.features.end() && f->second.detected;
        ASSERT_TRUE(tracked || t < t_start) << "not found before the zoom turned";
        lost_scans_at_start = pipe.lostScans();  // the first tracking frame counts as one
        continue;
      }
      ASSERT_TRUE(f != out.features.end() && f->second.detected)
          << "lost at t = " << t << " s, zoom " << z;
      worst = std::max(worst, dist(f->second.measured, shown(z)));
      roi_largest = std::max(roi_largest, pipe.roiHalfPx());
      roi_smallest = std::min(roi_smallest, pipe.roiHalfPx());
    }
    ASSERT_TRUE(tracked);
    // The detector's bound scales with the probe's width (its edges' noise over a wider strip).
    EXPECT_LE(worst, kTipTolPx * std::max(z0, z1)) << "worst detection error";
    EXPECT_EQ(pipe.lostScans(), lost_scans_at_start) << "the track was lost";
    // The window: 2.4 probe widths at the largest zoom, the configured floor at the smallest.
    const int at_large = static_cast<int>(std::lround(cfg.roi_widths * kWidthPx * 3.0));
    EXPECT_NEAR(roi_largest, at_large, 0.1 * at_large);
    EXPECT_EQ(roi_smallest, cfg.min_roi_half_px);
  }
}

TEST(ProbeTipPipeline, ALostTrackIsSearchedForAFewTimesASecondNotEveryFrame) {
  World w;
  PerceptionRig rig;
  ProbeTipPipelineConfig c = config();
  c.lost_rescan_s = 0.25;
  ProbeTipPipeline pipe(c);
  const std::vector<double> p = {150.0, 200.0, 30.0};
  double t = 0.0;
  ASSERT_GT(acquire(pipe, rig, w, p, t), 0);
  // One second (30 frames) with the probe out of the view: lost after a few misses, then searched
  // for on the whole frame every 0.25 s, not 30 times (35 ms each on a full frame).
  for (int k = 0; k < 30; ++k, t += rig.frame_period_s) {
    rig.stages.record("probe", fromSeconds(t), p);
    SynthCanvas empty(480, 360);
    empty.sphere(400.0, 60.0, 10.0);
    (void)rig.tick(pipe, "fine", empty.finish(0.8, 2.0, 500 + k), t);
  }
  EXPECT_GE(pipe.lostScans(), 3);
  EXPECT_LE(pipe.lostScans(), 5);
  // Back in the view: found again within a rescan period and a frame.
  int frames = 0;
  for (; frames < 12; ++frames, t += rig.frame_period_s) {
    rig.stages.record("probe", fromSeconds(t), p);
    auto out = rig.tick(pipe, "fine", w.frame(w.tip(p), 900 + frames), t);
    auto f = out.features.find("probe_tip");
    if (f != out.features.end() && f->second.detected) {
      EXPECT_LE(dist(f->second.measured, w.tip(p)), kTipTolPx);
      break;
    }
  }
  EXPECT_LE(frames, static_cast<int>(std::ceil(0.25 / rig.frame_period_s)) + 1);
}

TEST(ProbeTipPipeline, NoProbeNoFeatureButAReason) {
  PerceptionRig rig;
  ProbeTipPipeline pipe(config());
  SynthCanvas c(480, 360);
  c.sphere(200.0, 200.0, 12.0);
  const cv::Mat img = c.finish(0.8, 2.0, 1);
  bool reason = false;
  double t = 0.0;
  for (int k = 0; k < 8; ++k, t += rig.frame_period_s) {
    auto out = rig.tick(pipe, "fine", img, t);
    EXPECT_FALSE(out.features.count("probe_tip"));
    for (const auto& [type, msg] : out.events) {
      if (type == "probe_tip_not_found") {
        EXPECT_NE(msg.find("fine"), std::string::npos) << msg;
        EXPECT_FALSE(reason) << "the same reason twice";
        reason = true;
      }
    }
  }
  EXPECT_TRUE(reason);
}

}  // namespace
}  // namespace umanip
