// SPDX-License-Identifier: GPL-3.0-or-later
// The side-view tip on synthetic side views drawn by SyntheticScene: the slide edge-on (a dark band
// across the view) with spheres on it, a thick bar entering from the left (a gripper's jaws) and
// the probe, a thin bar entering from the right and ending in the view. vision::findProbeSide must
// find the probe's end without being told, SideTipPipeline must cut its template there and track
// the tip as the probe moves; with the automatic search off, from the operator's point.
#include <cmath>
#include <vector>

#include <Eigen/Core>
#include <gtest/gtest.h>

#include "core/perception/SideTipPipeline.h"
#include "core/vision/ProbeSideSearch.h"
#include "tests/unit/perception/PerceptionRig.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace umanip {
namespace {

using testing::PerceptionRig;
using vision::testing::SynthCanvas;

// The probe points left and down from its holder off the right border (160 deg), 5 px thick, with
// a flat end: its end's centre is the tip drawn.
constexpr double kProbeAngleRad = 160.0 * M_PI / 180.0;
constexpr double kProbeWidthPx = 5.0;
// The synthetic template match's accuracy (ProbeTest, ProbeSideTemplate: rmse 0.25 px) and the
// found end's (a flat end: the half-level contour's extreme is the end face itself; 0.8 px blur).
constexpr double kMatchTolPx = 0.25;
constexpr double kEndTolPx = 0.3;

cv::Mat sideView(const Eigen::Vector2d& tip, std::uint64_t seed, bool with_probe = true,
                 double probe_angle_rad = kProbeAngleRad) {
  SynthCanvas c(640, 480);
  c.probe(3000.0, 450.0, 0.0, 60.0, 6000.0, 0.0, 140.0);  // the slide: v 420-480, all across
  c.sphere(400.0, 406.0, 14.0);                           // spheres on the slide
  c.sphere(470.0, 406.0, 14.0);
  c.probe(150.0, 300.0, 0.0, 24.0, 400.0, 0.0, 20.0);  // a gripper's jaws, from the left
  if (with_probe) {
    c.probe(tip.x(), tip.y(), probe_angle_rad, kProbeWidthPx, 900.0, 0.0, 40.0);
  }
  return c.finish(0.8, 2.0, seed);
}

double dist(const PointPx& a, const Eigen::Vector2d& b) {
  return std::hypot(a.u_px - b.x(), a.v_px - b.y());
}

TEST(ProbeSideSearch, FindsTheThinBarEnteringTheViewAndItsEnd) {
  for (const Eigen::Vector2d& tip :
       {Eigen::Vector2d(300.4, 250.7), Eigen::Vector2d(420.2, 180.3)}) {
    auto f = vision::findProbeSide(sideView(tip, 3));
    ASSERT_TRUE(f) << f.error().toString();
    EXPECT_NEAR(f->tip_u_px, tip.x(), kEndTolPx);
    EXPECT_NEAR(f->tip_v_px, tip.y(), kEndTolPx);
    EXPECT_NEAR(std::remainder(f->axis_angle_rad - kProbeAngleRad, 2 * M_PI), 0.0, 0.02);
    EXPECT_EQ(f->border, vision::ImageBorder::Right);
    EXPECT_EQ(f->candidates, 2);  // the probe and the jaws; the slide and the spheres are not
    EXPECT_LT(f->width_px, 10.0);
  }
  // Naming the border picks the jaws instead (the operator knows where the probe comes from).
  vision::ProbeSideSearchOptions o;
  o.border = vision::ImageBorder::Left;
  auto jaws = vision::findProbeSide(sideView({300.4, 250.7}, 3), o);
  ASSERT_TRUE(jaws);
  EXPECT_NEAR(jaws->tip_u_px, 150.0, 1.0);
  EXPECT_EQ(jaws->border, vision::ImageBorder::Left);
}

TEST(ProbeSideSearch, RefusesAViewWithoutAProbeAndSaysWhy) {
  vision::ProbeSideSearchOptions o;
  o.border = vision::ImageBorder::Right;
  auto f = vision::findProbeSide(sideView({0, 0}, 4, false), o);
  ASSERT_FALSE(f);
  EXPECT_EQ(f.error().code(), ErrorCode::NotSupported);
  EXPECT_NE(f.error().message().find("1 across the view"), std::string::npos)
      << f.error().message();
  EXPECT_NE(f.error().message().find("another border than right"), std::string::npos)
      << f.error().message();
  // A probe touching a sphere on the slide merges with both: not found (a stated limitation).
  auto on_sphere = vision::findProbeSide(sideView({386.0, 395.0}, 5), o);
  EXPECT_FALSE(on_sphere);
  o.threshold_fraction = 1.5;
  EXPECT_EQ(vision::findProbeSide(sideView({300.0, 250.0}, 5), o).error().code(),
            ErrorCode::InvalidArgument);
}

TEST(ProbeSideSearch, AProbeLowOverTheSlideIsFoundWithTheSlideFlattenedOut) {
  // The probe's end 2 px above the slide's edge: through the blur their dark pixels join, one
  // component across the view. Divided by its grey closing the slide is background.
  const Eigen::Vector2d tip(300.4, 418.0);
  auto f = vision::findProbeSide(sideView(tip, 5));
  ASSERT_TRUE(f) << f.error().toString();
  EXPECT_TRUE(f->background_flattened);
  EXPECT_NEAR(f->tip_u_px, tip.x(), kEndTolPx);
  EXPECT_NEAR(f->tip_v_px, tip.y(), kEndTolPx);
  EXPECT_EQ(f->border, vision::ImageBorder::Right);
  // Without the second try the jaws, the one tool left, are taken for the probe; told the border,
  // nothing is found, and the reason says something lies across the view.
  vision::ProbeSideSearchOptions o;
  o.flatten_kernel_px = 0;
  auto plain = vision::findProbeSide(sideView(tip, 5), o);
  ASSERT_TRUE(plain);
  EXPECT_EQ(plain->border, vision::ImageBorder::Left);
  o.border = vision::ImageBorder::Right;
  plain = vision::findProbeSide(sideView(tip, 5), o);
  ASSERT_FALSE(plain);
  EXPECT_NE(plain.error().message().find("1 across the view"), std::string::npos);
  o.border = vision::ImageBorder::Any;
  // A probe clear of the slide is found without it.
  auto clear = vision::findProbeSide(sideView({300.4, 250.7}, 5));
  ASSERT_TRUE(clear);
  EXPECT_FALSE(clear->background_flattened);
  o.flatten_kernel_px = -1;
  EXPECT_EQ(vision::findProbeSide(sideView(tip, 5), o).error().code(), ErrorCode::InvalidArgument);
}

/// Ticks the pipeline over a probe moved by `moves` (px) from `home`, checking each tip.
void trackMoves(SideTipPipeline& pipe, PerceptionRig& rig, double& t, const Eigen::Vector2d& home,
                const Eigen::Vector2d& reported_home) {
  const std::vector<Eigen::Vector2d> moves = {{3.3, -1.2},  {7.9, 2.6}, {4.1, 6.4}, {-2.7, 3.5},
                                              {-8.2, -4.9}, {0.6, 0.3}, {12.4, 0.0}};
  double se = 0.0;
  for (std::size_t k = 0; k < moves.size(); ++k) {
    const Eigen::Vector2d tip = home + moves[k];
    auto out = rig.tick(pipe, "side", sideView(tip, 50 + k), t);
    t += rig.frame_period_s;
    ASSERT_TRUE(out.features.count("probe_tip_side")) << k;
    const FeatureState& f = out.features.at("probe_tip_side");
    ASSERT_TRUE(f.valid && f.detected) << "lost at move " << k;
    EXPECT_EQ(f.camera, "side");
    // The match moves the template's tip by the probe's displacement.
    const double e = dist(f.measured, reported_home + moves[k]);
    se += e * e;
  }
  EXPECT_LE(std::sqrt(se / static_cast<double>(moves.size())), kMatchTolPx);
}

TEST(SideTipPipeline, CutsItsTemplateAtTheFoundEndAndTracksTheTip) {
  PerceptionRig rig;
  SideTipPipeline pipe(SideTipPipelineConfig{});
  const Eigen::Vector2d home(300.4, 250.7);
  double t = 0.0;
  auto out = rig.tick(pipe, "side", sideView(home, 20), t);
  t += rig.frame_period_s;
  EXPECT_TRUE(testing::hasEvent(out, "probe_tip_side_found"));
  ASSERT_TRUE(pipe.templateTip());
  EXPECT_NEAR(pipe.templateTip()->u_px, home.x(), kEndTolPx);
  EXPECT_NEAR(pipe.templateTip()->v_px, home.y(), kEndTolPx);
  ASSERT_TRUE(out.features.count("probe_tip_side"));
  EXPECT_TRUE(out.features.at("probe_tip_side").detected);
  trackMoves(pipe, rig, t, home,
             Eigen::Vector2d(pipe.templateTip()->u_px, pipe.templateTip()->v_px));
  ASSERT_TRUE(pipe.lastMatch());
  EXPECT_GT(pipe.lastMatch()->score, 0.9);
}

TEST(SideTipPipeline, TemplateFromTheOperatorsPoint) {
  PerceptionRig rig;
  SideTipPipelineConfig cfg;
  cfg.search_automatically = false;
  SideTipPipeline pipe(cfg);
  const Eigen::Vector2d home(420.2, 180.3);
  double t = 0.0;
  // Nothing until the operator marks the tip.
  for (int k = 0; k < 3; ++k, t += rig.frame_period_s) {
    auto out = rig.tick(pipe, "side", sideView(home, 30 + k), t);
    EXPECT_FALSE(out.features.count("probe_tip_side"));
  }
  pipe.setTemplateAt(home.x(), home.y());
  auto out = rig.tick(pipe, "side", sideView(home, 40), t);
  t += rig.frame_period_s;
  EXPECT_TRUE(testing::hasEvent(out, "probe_tip_side_found"));
  ASSERT_TRUE(pipe.templateTip());
  EXPECT_DOUBLE_EQ(pipe.templateTip()->u_px, home.x());
  trackMoves(pipe, rig, t, home, home);
  // A point where no template can be cut (outside the image) is refused with a reason.
  pipe.setTemplateAt(-500.0, 20.0);
  out = rig.tick(pipe, "side", sideView(home, 60), t);
  EXPECT_TRUE(testing::hasEvent(out, "probe_tip_side_not_found"));
}

TEST(SideTipPipeline, AProbeFoundAgainstTheSlideIsTrackedClearOfIt) {
  // The template cut against the slide is cut and matched flattened: the slide's edge inside it
  // does not decide the match as the probe rises clear of it.
  PerceptionRig rig;
  SideTipPipeline pipe(SideTipPipelineConfig{});
  const Eigen::Vector2d home(300.4, 418.0);
  double t = 0.0;
  auto out = rig.tick(pipe, "side", sideView(home, 20), t);
  t += rig.frame_period_s;
  ASSERT_TRUE(testing::hasEvent(out, "probe_tip_side_found"));
  ASSERT_TRUE(pipe.templateTip());
  const Eigen::Vector2d ref(pipe.templateTip()->u_px, pipe.templateTip()->v_px);
  EXPECT_NEAR(ref.x(), home.x(), kEndTolPx);
  EXPECT_NEAR(ref.y(), home.y(), kEndTolPx);
  double se = 0.0;
  const std::vector<Eigen::Vector2d> rise = {{0.0, -2.0},  {0.0, -5.0},  {1.0, -9.0},
                                             {2.0, -14.0}, {2.0, -20.0}, {3.0, -28.0}};
  for (std::size_t k = 0; k < rise.size(); ++k) {
    out = rig.tick(pipe, "side", sideView(home + rise[k], 70 + k), t);
    t += rig.frame_period_s;
    ASSERT_TRUE(out.features.count("probe_tip_side")) << k;
    const FeatureState& f = out.features.at("probe_tip_side");
    ASSERT_TRUE(f.valid && f.detected) << "lost at step " << k;
    const double e = dist(f.measured, ref + rise[k]);
    se += e * e;
  }
  EXPECT_LE(std::sqrt(se / static_cast<double>(rise.size())), kMatchTolPx);
}

TEST(SideTipPipeline, ATrackLostTooLongFindsTheProbeAgain) {
  PerceptionRig rig;
  SideTipPipelineConfig cfg;
  SideTipPipeline pipe(cfg);
  double t = 0.0;
  const Eigen::Vector2d home(300.4, 250.7);
  auto out = rig.tick(pipe, "side", sideView(home, 20), t);
  t += rig.frame_period_s;
  ASSERT_TRUE(testing::hasEvent(out, "probe_tip_side_found"));
  // The probe leaves the view: the track is lost, and after research_after_s the search runs.
  // Only the gripper's jaws enter the view then (from the other border, five times as wide): they
  // are not taken for the probe, and the template stays.
  bool again = false;
  double lost_s = 0.0;
  for (int k = 0; k < 150 && !again; ++k, t += rig.frame_period_s, lost_s += rig.frame_period_s) {
    out = rig.tick(pipe, "side", sideView({0, 0}, 100 + k, false), t);
    again = testing::hasEvent(out, "probe_tip_side_search_again");
  }
  ASSERT_TRUE(again);
  EXPECT_GT(lost_s, cfg.research_after_s);
  EXPECT_LT(lost_s, cfg.research_after_s + 0.5);
  for (int k = 0; k < 60; ++k, t += rig.frame_period_s) {
    out = rig.tick(pipe, "side", sideView({0, 0}, 200 + k, false), t);
    EXPECT_FALSE(testing::hasEvent(out, "probe_tip_side_found")) << k;
  }
  ASSERT_TRUE(pipe.templateTip());
  EXPECT_NEAR(pipe.templateTip()->u_px, home.x(), kEndTolPx);
  // It comes back elsewhere and turned by 12 degrees, which the old template does not match: the
  // search finds it there and cuts a new one.
  bool found = false;
  const Eigen::Vector2d back(420.2, 180.3);
  const double turned = kProbeAngleRad + 12.0 * M_PI / 180.0;
  for (int k = 0; k < 60 && !found; ++k, t += rig.frame_period_s) {
    out = rig.tick(pipe, "side", sideView(back, 300 + k, true, turned), t);
    found = testing::hasEvent(out, "probe_tip_side_found");
  }
  ASSERT_TRUE(found);
  ASSERT_TRUE(pipe.templateTip());
  EXPECT_NEAR(pipe.templateTip()->u_px, back.x(), kEndTolPx);
  EXPECT_NEAR(pipe.templateTip()->v_px, back.y(), kEndTolPx);
  out = rig.tick(pipe, "side", sideView(back, 400, true, turned), t);
  t += rig.frame_period_s;
  ASSERT_TRUE(out.features.count("probe_tip_side"));
  EXPECT_TRUE(out.features.at("probe_tip_side").detected);
  // An operator's template is never replaced.
  SideTipPipelineConfig manual;
  manual.search_automatically = false;
  SideTipPipeline kept(manual);
  kept.setTemplateAt(back.x(), back.y());
  rig.tick(kept, "side", sideView(back, 400), t);
  for (int k = 0; k < 120; ++k, t += rig.frame_period_s) {
    out = rig.tick(kept, "side", sideView({0, 0}, 500 + k, false), t);
    EXPECT_FALSE(testing::hasEvent(out, "probe_tip_side_search_again"));
  }
  ASSERT_TRUE(kept.templateTip());
  EXPECT_DOUBLE_EQ(kept.templateTip()->u_px, back.x());
}

TEST(SideTipPipeline, BadConfigNamesTheField) {
  SideTipPipelineConfig c;
  c.min_score = 1.5;
  auto p = SideTipPipeline::create(c);
  ASSERT_FALSE(p);
  EXPECT_NE(p.error().message().find("min_score=1.5"), std::string::npos) << p.error().message();
  c = {};
  c.template_behind_px = 2.0;
  ASSERT_FALSE(SideTipPipeline::create(c));
}

}  // namespace
}  // namespace umanip
