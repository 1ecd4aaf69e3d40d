// SPDX-License-Identifier: GPL-3.0-or-later
#include <cmath>
#include <cstdio>
#include <map>

#include <gtest/gtest.h>

#include "core/vision/Probe.h"
#include "core/vision/Tracking.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace umanip::vision {
namespace {

using testing::SynthCanvas;

TEST(PointKalman, ControlInputCarriesThePrediction) {
  KalmanConfig cfg;
  PointKalman kf({100.0, 50.0}, cfg);
  for (int k = 0; k < 10; ++k) {
    kf.predict(0.1, {20.0, -10.0});
    kf.update({100.0 + 2.0 * (k + 1), 50.0 - 1.0 * (k + 1)});
  }
  EXPECT_NEAR(kf.positionPx().x(), 120.0, 0.05);
  EXPECT_NEAR(kf.positionPx().y(), 40.0, 0.05);
  // The motion was fully commanded: no residual velocity learnt.
  EXPECT_LT(kf.residualVelocityPxS().norm(), 0.5);
}

TEST(PointKalman, LearnsUncommandedDrift) {
  PointKalman kf({0.0, 0.0}, KalmanConfig{});
  for (int k = 1; k <= 60; ++k) {
    kf.predict(1.0 / 30.0, {0.0, 0.0});
    kf.update({k * 0.5, 0.0});  // 15 px/s drift
  }
  EXPECT_NEAR(kf.residualVelocityPxS().x(), 15.0, 1.0);
}

// The sample stage moves the spheres at 300 um/s (scale 0.5 px/um: 150 px/s = 5 px/frame). The
// tracker, told the commanded velocity, keeps every identity, detects in ROIs only, and its error
// stays at the detector's noise level.
TEST(SphereTracker, KeepsIdentitiesWhileTheStageMoves) {
  const double r = 8.0;
  const double px_per_um = 0.5;
  const double dt = 1.0 / 30.0;
  std::vector<std::pair<double, double>> start = {
      {60.3, 60.1}, {150.7, 80.4}, {100.2, 150.9}, {220.5, 170.2}};
  SphereDetectorParams dp;
  dp.expected_radius_px = r;
  TrackerConfig tc;
  tc.motion = ImageMotion::fromScale(px_per_um);
  SphereTracker tracker(dp, tc);
  std::map<int, std::size_t> id_to_truth;
  double se = 0.0;
  int n = 0;
  int full_scans = 0;
  for (int k = 0; k < 40; ++k) {
    const Eigen::Vector3d v_um_s(k < 20 ? 300.0 : -200.0, k < 20 ? 100.0 : 150.0, 0.0);
    SynthCanvas c(480, 360);
    static std::vector<std::pair<double, double>> pos;
    if (k == 0) {
      pos = start;
    } else {
      for (auto& p : pos) {
        p.first += v_um_s.x() * px_per_um * dt;
        p.second += v_um_s.y() * px_per_um * dt;
      }
    }
    for (const auto& p : pos) {
      c.sphere(p.first, p.second, r);
    }
    auto tracks = tracker.step(c.finish(0.8, 2.0, 100 + static_cast<std::uint64_t>(k)), dt,
                               k == 0 ? Eigen::Vector3d::Zero() : v_um_s);
    ASSERT_TRUE(tracks) << tracks.error().toString();
    full_scans += tracker.fullFrameScans();
    ASSERT_EQ(tracks->size(), pos.size()) << "frame " << k;
    for (const auto& t : *tracks) {
      EXPECT_EQ(t.state, TrackState::Tracking);
      std::size_t best = 0;
      double bd = 1e9;
      for (std::size_t i = 0; i < pos.size(); ++i) {
        const double d = std::hypot(t.u_px - pos[i].first, t.v_px - pos[i].second);
        if (d < bd) {
          bd = d;
          best = i;
        }
      }
      if (k == 0) {
        id_to_truth[t.id] = best;
      } else {
        EXPECT_EQ(id_to_truth[t.id], best) << "identity swapped at frame " << k;
      }
      se += bd * bd;
      ++n;
    }
  }
  // Velocity 2 of 4 changes at frame 20; the control input carries it, so no scan is needed.
  EXPECT_EQ(full_scans, 1);
  const double rmse = std::sqrt(se / n);
  std::printf("sphere tracking rmse %.3f px\n", rmse);
  EXPECT_LE(rmse, 0.1);
}

// A sphere that jumps away (an uncommanded kick) is lost, then re-acquired on the full frame
// with its identity; a sphere that appears gets a new identity.
TEST(SphereTracker, ReacquiresLostSphereAndAddsNewOnes) {
  const double r = 8.0;
  SphereDetectorParams dp;
  dp.expected_radius_px = r;
  TrackerConfig tc;
  tc.max_missed_frames = 1;
  SphereTracker tracker(dp, tc);
  auto frame = [&](double u1, bool third) {
    SynthCanvas c(400, 300);
    c.sphere(100.0, 100.0, r);
    c.sphere(u1, 200.0, r);
    if (third) {
      c.sphere(300.0, 80.0, r);
    }
    return c.finish(0.8, 2.0, 9);
  };
  auto t0 = tracker.step(frame(200.0, false), 0.033, Eigen::Vector3d::Zero());
  ASSERT_TRUE(t0);
  ASSERT_EQ(t0->size(), 2U);
  const int moving_id = (*t0)[0].v_px > 150 ? (*t0)[0].id : (*t0)[1].id;
  // Kick by 14 px: the sphere leaves its ROI (lost) but stays inside the re-acquisition gate.
  for (int k = 0; k < 3; ++k) {
    auto t = tracker.step(frame(214.0, false), 0.033, Eigen::Vector3d::Zero());
    ASSERT_TRUE(t);
  }
  const TrackedSphere* m = tracker.find(moving_id);
  ASSERT_NE(m, nullptr);
  EXPECT_EQ(m->state, TrackState::Tracking);
  EXPECT_NEAR(m->u_px, 214.0, 0.3);
  auto t = tracker.step(frame(214.0, true), 0.033, Eigen::Vector3d::Zero());
  ASSERT_TRUE(t);
  tracker.step(frame(214.0, true), 0.033, Eigen::Vector3d::Zero()).status().ok();
  // The new sphere appears only after a full-frame scan: a periodic one is off here, so it comes
  // with the next loss. Ask for it explicitly through a periodic scan configuration.
  TrackerConfig tc2 = tc;
  tc2.reacquire_every_frames = 1;
  SphereTracker t2(dp, tc2);
  ASSERT_TRUE(t2.step(frame(214.0, false), 0.033, Eigen::Vector3d::Zero()));
  auto t3 = t2.step(frame(214.0, true), 0.033, Eigen::Vector3d::Zero());
  ASSERT_TRUE(t3);
  EXPECT_EQ(t3->size(), 3U);
  EXPECT_NE(t2.find(3), nullptr);
}

TEST(FeatureTracker, TracksProbeTipWithRoiAndRecoversFromLoss) {
  const double dt = 1.0 / 30.0;
  ProbeTopParams pp;
  pp.axis_angle_rad = 0.2;
  pp.min_width_px = 8;
  pp.max_width_px = 20;
  TrackerConfig tc;
  tc.motion = ImageMotion::fromScale(1.0);
  FeatureTracker ft(
      "probe_tip",
      [&](const cv::Mat& img, const cv::Rect& roi) -> Expected<Eigen::Vector2d> {
        auto tip = detectProbeTipTop(img, pp, roi);
        if (!tip) {
          return tip.error();
        }
        return Eigen::Vector2d(tip->u_px, tip->v_px);
      },
      tc, 30);
  double u = 150.2;
  double v = 120.6;
  double se = 0.0;
  int n = 0;
  for (int k = 0; k < 20; ++k) {
    const Eigen::Vector3d vel(60.0, -30.0, 0.0);
    if (k > 0) {
      u += vel.x() * dt;
      v += vel.y() * dt;
    }
    if (k == 10) {
      u += 40;  // uncommanded jump: lost, then found on the full frame
    }
    SynthCanvas c(400, 300);
    c.probe(u, v, 0.2, 14.0, 300.0, 0.0);
    auto f = ft.step(c.finish(0.8, 2.0, static_cast<std::uint64_t>(k)), dt,
                     k == 0 ? Eigen::Vector3d::Zero() : vel);
    ASSERT_TRUE(f) << f.error().toString();
    if (k != 10 && f->detected) {
      se += std::pow(f->measured_px.x() - u, 2) + std::pow(f->measured_px.y() - v, 2);
      ++n;
    }
    if (k < 10) {
      EXPECT_TRUE(f->detected) << k << " " << f->last_error.toString();
      if (k > 0) {
        EXPECT_LT(f->roi.area(), 400 * 300 / 4);
      }
    }
  }
  EXPECT_EQ(ft.feature().state, TrackState::Tracking);
  EXPECT_GE(n, 15);
  EXPECT_LE(std::sqrt(se / n), 0.25);
}

}  // namespace
}  // namespace umanip::vision
