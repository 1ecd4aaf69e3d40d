// SPDX-License-Identifier: GPL-3.0-or-later
// The encoder fusion learns a stage's backlash from the image at its reversals (issue 11): the
// encoders read the motor, the tool sits on a slide behind 2 um of play. Synthetic: a known play
// model (its own code here, not the fusion's), detections = c + J slide + noise.
#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "core/perception/EncoderFusion.h"

namespace umanip {
namespace {

struct Bench {
  double b = 2.0;  ///< true play on x, um
  Eigen::Vector3d p{7000, 7000, 7000};
  double slide_x = 7000;
  Eigen::Vector2d c{-6500, -6800};  ///< true image offset, px
  ImageJacobian J = (ImageJacobian(2, 3) << 1.03, 0.02, 0.0, -0.03, 1.02, 0.0).finished();
  std::mt19937 rng{5};
  std::normal_distribution<double> noise{0.0, 0.05};

  void moveX(double dx) {
    p.x() += dx;
    slide_x = std::clamp(slide_x, p.x() - 0.5 * b, p.x() + 0.5 * b);
  }
  Eigen::Vector2d truthPx() const { return c + J * Eigen::Vector3d(slide_x, p.y(), p.z()); }
  Eigen::Vector2d detection() { return truthPx() + Eigen::Vector2d(noise(rng), noise(rng)); }
  std::vector<double> encoders() const { return {p.x(), p.y(), p.z()}; }
};

/// Runs a back-and-forth x motion (steps of 1.5 um per frame, like a slow servo approach) and
/// returns the worst fused error (px) in each leg after its first `settle` frames.
std::vector<double> legs(EncoderFusion& f, Bench& b, int settle) {
  std::vector<double> worst;
  for (int leg = 0; leg < 5; ++leg) {
    const double dir = leg % 2 == 0 ? 1.0 : -1.0;
    double w = 0;
    for (int k = 0; k < 20; ++k) {
      b.moveX(dir * 1.5);
      auto e = f.update(b.encoders(), b.detection());
      EXPECT_TRUE(e.valid && e.fused);
      if (k >= settle) {
        w = std::max(w, (e.position_px - b.truthPx()).norm());
      }
    }
    worst.push_back(w);
  }
  return worst;
}

TEST(EncoderFusion, LearnsTheBacklashAtTheFirstReversalAndPredictsTheNext) {
  Bench b;
  EncoderFusion f;
  ASSERT_TRUE(f.setJacobian(&b.J));
  const auto worst = legs(f, b, 3);
  // The first reversal is learnt within three frames; after it every leg is right from its
  // third frame, and the next reversals are predicted: right from the first frame.
  for (double w : worst) {
    EXPECT_LT(w, 0.2);
  }
  ASSERT_EQ(f.backlashUm().size(), 3);
  EXPECT_NEAR(f.backlashUm()(0), 2.0, 0.15);
  EXPECT_NEAR(f.backlashUm()(1), 0.0, 1e-9);  // y never reversed: nothing learnt
  const auto again = legs(f, b, 0);
  for (double w : again) {
    EXPECT_LT(w, 0.25);
  }
}

TEST(EncoderFusion, WithoutThePlayModelAReversalLeavesTheLostMotionInTheEstimate) {
  Bench b;
  TipFusionParams p;
  p.learn_backlash = false;
  EncoderFusion f(p);
  ASSERT_TRUE(f.setJacobian(&b.J));
  const auto worst = legs(f, b, 3);
  // 2 um of play at 1.03 px/um: beyond the 1.5 px gate, every detection after a reversal is
  // rejected and the estimate stays 2 px off until max_rejected (60) re-acquires it.
  EXPECT_GT(*std::max_element(worst.begin() + 1, worst.end()), 1.8);
}

TEST(EncoderFusion, FramesSeenBeforeTheFirstJacobianTeachThePlayWhenItArrives) {
  // A bootstrap's back-and-forth moves happen before there is a Jacobian: kept, they are replayed
  // when it arrives, so the first reversal a task makes is already predicted.
  Bench b;
  EncoderFusion f;
  for (int leg = 0; leg < 3; ++leg) {
    for (int k = 0; k < 10; ++k) {
      b.moveX(leg % 2 == 0 ? 1.5 : -1.5);
      auto e = f.update(b.encoders(), b.detection());
      EXPECT_FALSE(e.fused);  // no Jacobian yet: the raw detection
    }
  }
  ASSERT_TRUE(f.setJacobian(&b.J));
  ASSERT_EQ(f.backlashUm().size(), 3);
  EXPECT_NEAR(f.backlashUm()(0), b.b, 0.15);
  // The last leg went up: the next (down) is predicted from its first frame.
  const auto worst = legs(f, b, 0);
  for (double w : worst) {
    EXPECT_LT(w, 0.25);
  }
}

TEST(EncoderFusion, WithoutTheReplayThePlayIsOnlyLearntAtTheFirstReversalAfterTheJacobian) {
  Bench b;
  TipFusionParams p;
  p.replay_frames = 0;
  EncoderFusion f(p);
  for (int leg = 0; leg < 3; ++leg) {
    for (int k = 0; k < 10; ++k) {
      b.moveX(leg % 2 == 0 ? 1.5 : -1.5);
      (void)f.update(b.encoders(), b.detection());
    }
  }
  ASSERT_TRUE(f.setJacobian(&b.J));
  EXPECT_NEAR(f.backlashUm()(0), 0.0, 1e-9);
}

TEST(EncoderFusion, ADetectionFarOffWhileNoAxisReversesIsStillAnOutlier) {
  Bench b;
  EncoderFusion f;
  ASSERT_TRUE(f.setJacobian(&b.J));
  (void)legs(f, b, 0);  // learns b
  b.moveX(1.5);
  auto e = f.update(b.encoders(), b.detection() + Eigen::Vector2d(0, 3.0));
  EXPECT_TRUE(e.rejected);
  EXPECT_LT((e.position_px - b.truthPx()).norm(), 0.2);
}

}  // namespace
}  // namespace umanip
