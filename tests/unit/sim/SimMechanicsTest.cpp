// SPDX-License-Identifier: GPL-3.0-or-later
// The stages' mechanics behind the encoders (issue 11, resources/configs/SOURCES.md): backlash,
// lead-screw periodic error, axis skew, thermal drift of the tool, vibration. Each shows in the
// truth (the tool's position against the motor's) and in the images (the tip's image shift,
// measured by phase correlation of noise-free frames, against the truth's projection), and the
// encoders do not see it. Each test isolates one source (the others zeroed) and exaggerates it
// where the default is below what a frame at that zoom resolves.
#include <cmath>
#include <numbers>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/imgproc.hpp>

#include "devices/sim/WorldState.h"
#include "tests/unit/sim/SimTestUtil.h"

namespace umanip::sim::test {
namespace {

/// Every mechanical error off, then `one` merged over stage_defaults (and `stages` over the
/// stages); an empty scene at zoom 4.
nlohmann::json mechanics(const nlohmann::json& one,
                         const nlohmann::json& stages = nlohmann::json::object()) {
  nlohmann::json sim = {{"scene", {{"sphere_count", 0}, {"cluster_count", 0}, {"dust_count", 0}}},
                        {"zoom_focus", {{"zoom", 4.0}}},
                        {"stage_defaults",
                         {{"backlash_um", 0},
                          {"leadscrew_error_um", 0},
                          {"axis_skew_urad", {0, 0, 0}},
                          {"vibration_um", 0}}},
                        {"stages",
                         {{"probe", {{"tool_drift_um_per_min", {0, 0, 0}}}},
                          {"gripper", {{"tool_drift_um_per_min", {0, 0, 0}}}}}}};
  if (one.is_object()) {
    sim["stage_defaults"].merge_patch(one);
  }
  if (stages.is_object()) {
    sim["stages"].merge_patch(stages);
  }
  // The camera's own errors off too: a fixed pattern that does not move with the tool would pin
  // the phase correlation at zero shift.
  sim["cameras"] = {
      {"fine", {{"prnu_fraction", 0.0}, {"dsnu_dn", 0.0}, {"illumination_tilt", {0.0, 0.0}}}}};
  sim["optics"] = {{"flicker_fraction", 0.0}};
  return sim;
}

/// The probe tip in focus at the fine view's centre.
void tipAtCentre(Rig& r) {
  SimWorld& w = r.world();
  const CameraTruth cam = w.cameraTruth("fine");
  auto p = w.worldAtPixel("fine", 0.5 * (cam.width - 1), 0.5 * (cam.height - 1), cam.focus_z_um);
  ASSERT_TRUE(p);
  ASSERT_TRUE(w.placeProbeTipUm(*p));
}

void moveBy(Rig& r, double dx, double dy, double dz = 0) {
  auto p = r.world().stageTruthUm("probe");
  std::vector<double> target{p[0] + dx, p[1] + dy, p[2] + dz};
  ASSERT_TRUE(r.stage("probe").moveAbsoluteUm(target));
  r.run(1.0, 0.01);
  ASSERT_TRUE(*r.stage("probe").onTarget());
}

Eigen::Vector2d tipPx(SimWorld& w) {
  auto p = w.project("fine", w.probeTipUm());
  EXPECT_TRUE(p);
  return p ? Eigen::Vector2d(p->u_px, p->v_px) : Eigen::Vector2d::Zero();
}

/// A noise-free fine frame, as float.
cv::Mat frame(SimWorld& w) {
  cv::Mat f;
  w.renderNow("fine", false).convertTo(f, CV_32F);
  return f;
}

/// What the phase correlation below resolves of a shift of a few pixels of the probe (a long,
/// straight shaft: the shift along it is weakly determined): a few tenths of a pixel.
constexpr double kImageTolPx = 0.6;

/// How far the image moved from a to b inside a window around centre (phase correlation with a
/// Hann window: a measure of the pixels, not of the renderer's geometry).
Eigen::Vector2d imageShiftPx(const cv::Mat& a, const cv::Mat& b, const Eigen::Vector2d& centre,
                             int half = 96) {
  const cv::Rect roi(static_cast<int>(centre.x()) - half, static_cast<int>(centre.y()) - half,
                     2 * half, 2 * half);
  cv::Mat win;
  cv::createHanningWindow(win, roi.size(), CV_32F);
  const cv::Point2d d = cv::phaseCorrelate(a(roi), b(roi), win);
  return {d.x, d.y};
}

/// The fine camera's px per um of tool motion in x and y (the truth's projection).
Eigen::Matrix2d pxPerUm(SimWorld& w) {
  const Eigen::Vector3d t = w.probeTipUm();
  auto p0 = w.projectUnbounded("fine", t);
  auto px = w.projectUnbounded("fine", t + Eigen::Vector3d(1, 0, 0));
  auto py = w.projectUnbounded("fine", t + Eigen::Vector3d(0, 1, 0));
  Eigen::Matrix2d J;
  J << px->u_px - p0->u_px, py->u_px - p0->u_px, px->v_px - p0->v_px, py->v_px - p0->v_px;
  return J;
}

TEST(SimMechanics, BacklashLosesThePlayOnReversalInTruthAndImageNotInTheEncoders) {
  auto rig = makeRig(mechanics({{"backlash_um", 2.0}}));
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  tipAtCentre(*rig);
  moveBy(*rig, 20, 0);  // takes up the play in +x
  const auto m1 = w.stageTruthUm("probe");
  const Eigen::Vector3d t1 = w.probeTipUm();
  const cv::Mat f1 = frame(w);
  const Eigen::Vector2d p1 = tipPx(w);
  moveBy(*rig, -12, 0);  // reverses: the first 2 um of motor travel do not move the slide
  const auto m2 = w.stageTruthUm("probe");
  const Eigen::Vector3d t2 = w.probeTipUm();
  const double motor = m2[0] - m1[0];
  EXPECT_NEAR(motor, -12.0, 0.2);  // the motor went where it was told (repeatability)
  EXPECT_NEAR((t2 - t1).x(), motor + 2.0, 1e-6);
  // y was not commanded: its motor moved by the repeatability's hundredths, inside its own play.
  EXPECT_NEAR((t2 - t1).y(), 0.0, 1e-6);
  // The encoders read the motor: 2 um off the tool, far beyond their noise (5 nm).
  const auto enc = *rig->stage("probe").positionUm();
  EXPECT_NEAR(enc[0], m2[0], 0.03);
  // In the image: the tip moved by the truth's projection, 2 um (about 2 px at 4x) short of the
  // motor's.
  const Eigen::Vector2d img = imageShiftPx(f1, frame(w), 0.5 * (p1 + tipPx(w)));
  const Eigen::Vector2d truth = tipPx(w) - p1;
  const Eigen::Vector2d motor_px = pxPerUm(w) * Eigen::Vector2d(motor, 0);
  EXPECT_NEAR(img.x(), truth.x(), kImageTolPx);
  EXPECT_NEAR(img.y(), truth.y(), kImageTolPx);
  EXPECT_GT((img - motor_px).norm(), 1.5) << "the image must show the lost motion";
  // A second move the same way loses nothing more.
  moveBy(*rig, -5, 0);
  EXPECT_NEAR(w.probeTipUm().x() - t2.x(), w.stageTruthUm("probe")[0] - m2[0], 1e-6);
}

TEST(SimMechanics, LeadScrewErrorIsPeriodicInTheScrewPitch) {
  const double A = 0.15, pitch = 400;
  auto rig = makeRig(mechanics({{"leadscrew_error_um", A}, {"leadscrew_pitch_um", pitch}}));
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  tipAtCentre(*rig);
  // Tool minus motor along x over one pitch: A sin(2 pi x / pitch + phase) plus a constant.
  std::vector<double> xs, es;
  for (int i = 0; i < 16; ++i) {
    moveBy(*rig, pitch / 16, 0);
    xs.push_back(w.stageTruthUm("probe")[0]);
    es.push_back(w.probeTipUm().x() - xs.back());
  }
  Eigen::MatrixXd M(16, 3);
  Eigen::VectorXd e(16);
  for (int i = 0; i < 16; ++i) {
    const double th = 2 * std::numbers::pi * xs[static_cast<std::size_t>(i)] / pitch;
    M.row(i) << std::sin(th), std::cos(th), 1.0;
    e(i) = es[static_cast<std::size_t>(i)];
  }
  const Eigen::Vector3d c = M.colPivHouseholderQr().solve(e);
  EXPECT_NEAR(std::hypot(c(0), c(1)), A, 1e-6);
  EXPECT_LT((M * c - e).norm(), 1e-6);
}

TEST(SimMechanics, LeadScrewErrorShowsInTheImage) {
  // 8 um (exaggerated; the realistic 0.15 um is 0.15 px at 4x), 40 um of travel.
  const double A = 8.0, pitch = 400;
  auto rig = makeRig(mechanics({{"leadscrew_error_um", A}, {"leadscrew_pitch_um", pitch}}));
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  tipAtCentre(*rig);
  const double m0 = w.stageTruthUm("probe")[1];
  const Eigen::Vector2d p0 = tipPx(w);
  const cv::Mat f0 = frame(w);
  moveBy(*rig, 0, 40);
  const double motor = w.stageTruthUm("probe")[1] - m0;
  const Eigen::Vector2d img = imageShiftPx(f0, frame(w), 0.5 * (p0 + tipPx(w)));
  const Eigen::Vector2d truth = tipPx(w) - p0;
  EXPECT_NEAR(img.x(), truth.x(), kImageTolPx);
  EXPECT_NEAR(img.y(), truth.y(), kImageTolPx);
  const Eigen::Vector2d motor_px = pxPerUm(w) * Eigen::Vector2d(0, motor);
  // The periodic error over 40 um of a 400 um period: 2 A |sin(pi 40 / 400)| of difference at
  // most; here at least a quarter of a pixel of it shows.
  EXPECT_GT((img - motor_px).norm(), kImageTolPx);
  EXPECT_LE((truth - motor_px).norm(),
            2 * A * std::sin(std::numbers::pi * 40 / pitch) * 1.1 + 0.01);
}

TEST(SimMechanics, SkewedAxesMoveTheToolAcrossInTruthAndImage) {
  // y carries x by 20 mrad (exaggerated from the realistic 0.3 mrad, 0.3 um per mm).
  auto rig = makeRig(mechanics({{"axis_skew_urad", {20000, 0, 0}}}));
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  tipAtCentre(*rig);
  const Eigen::Vector3d t0 = w.probeTipUm();
  const double y0 = w.stageTruthUm("probe")[1];
  const Eigen::Vector2d p0 = tipPx(w);
  const cv::Mat f0 = frame(w);
  const double x0 = w.stageTruthUm("probe")[0];
  moveBy(*rig, 0, 60);
  const double dy = w.stageTruthUm("probe")[1] - y0;
  const double dx = w.stageTruthUm("probe")[0] - x0;  // the repeatability's few hundredths
  EXPECT_NEAR(w.probeTipUm().x() - t0.x(), dx + 2e-2 * dy, 1e-6);
  EXPECT_NEAR(w.probeTipUm().y() - t0.y(), dy, 1e-6);
  const Eigen::Vector2d img = imageShiftPx(f0, frame(w), 0.5 * (p0 + tipPx(w)));
  const Eigen::Vector2d truth = tipPx(w) - p0;
  EXPECT_NEAR(img.x(), truth.x(), kImageTolPx);
  EXPECT_NEAR(img.y(), truth.y(), kImageTolPx);
  EXPECT_GT((img - pxPerUm(w) * Eigen::Vector2d(dx, dy)).norm(), kImageTolPx);
}

TEST(SimMechanics, TheToolDriftsThermallyAtTheConfiguredRate) {
  // The realistic drift of the probe (0.4, -0.25, 0.15 um/min, SOURCES.md; off by default), the
  // rest off; a minute at rest at 11.25x, where 0.4 um is more than a pixel.
  auto rig = makeRig(mechanics(nlohmann::json::object(),
                               {{"probe", {{"tool_drift_um_per_min", {0.4, -0.25, 0.15}}}}}));
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  ASSERT_TRUE(rig->ws.devices.zoomFocus->setZoom(11.25));
  rig->run(8.0, 0.1);  // the zoom drive's travel
  tipAtCentre(*rig);
  const auto m0 = w.stageTruthUm("probe");
  const auto e0 = *rig->stage("probe").positionUm();
  const Eigen::Vector3d t0 = w.probeTipUm();
  const Eigen::Vector2d p0 = tipPx(w);
  const cv::Mat f0 = frame(w);
  rig->run(60.0, 0.1);
  const Eigen::Vector3d d = w.probeTipUm() - t0;
  EXPECT_NEAR(d.x(), 0.4, 1e-6);
  EXPECT_NEAR(d.y(), -0.25, 1e-6);
  EXPECT_NEAR(d.z(), 0.15, 1e-6);
  EXPECT_EQ(w.stageTruthUm("probe"), m0);  // the stage did not move
  const auto e1 = *rig->stage("probe").positionUm();
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(e1[static_cast<std::size_t>(i)], e0[static_cast<std::size_t>(i)], 0.04);
  }
  const Eigen::Vector2d img = imageShiftPx(f0, frame(w), 0.5 * (p0 + tipPx(w)));
  const Eigen::Vector2d truth = tipPx(w) - p0;
  EXPECT_GT(truth.norm(), 1.0);
  EXPECT_NEAR(img.x(), truth.x(), kImageTolPx);
  EXPECT_NEAR(img.y(), truth.y(), kImageTolPx);
}

TEST(SimMechanics, VibrationHasTheConfiguredRmsAndShowsFrameToFrame) {
  auto rig = makeRig(mechanics({{"vibration_um", 0.5}, {"vibration_hz", 23}}));
  ASSERT_TRUE(rig);
  SimWorld& w = rig->world();
  tipAtCentre(*rig);
  rig->run(0.5, 0.01);
  // Over 2 s at 1 ms: the rms about the mean, per axis.
  Eigen::Vector3d sum = Eigen::Vector3d::Zero(), sum2 = Eigen::Vector3d::Zero();
  const int n = 2000;
  for (int i = 0; i < n; ++i) {
    rig->run(0.001, 0.001);
    const Eigen::Vector3d t = w.probeTipUm();
    sum += t;
    sum2 += t.cwiseProduct(t);
  }
  const Eigen::Vector3d mean = sum / n;
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(std::sqrt(sum2(i) / n - mean(i) * mean(i)), 0.5, 0.02) << "axis " << i;
  }
  // Frame to frame (as a 30 Hz camera samples it): each frame's image shift from the first is the
  // truth's.
  const cv::Mat f0 = frame(w);
  const Eigen::Vector2d p0 = tipPx(w);
  double spread = 0;
  for (int k = 0; k < 6; ++k) {
    rig->run(1.0 / 30.0, 1.0 / 30.0);
    const Eigen::Vector2d truth = tipPx(w) - p0;
    const Eigen::Vector2d img = imageShiftPx(f0, frame(w), p0);
    EXPECT_NEAR(img.x(), truth.x(), kImageTolPx) << "frame " << k;
    EXPECT_NEAR(img.y(), truth.y(), kImageTolPx) << "frame " << k;
    spread = std::max(spread, truth.norm());
  }
  EXPECT_GT(spread, 0.3);
}

TEST(SimMechanics, TheShippedDefaultsHaveEveryStageSourceOn) {
  // Issue 11: no error source can be switched off by accident. Every stage carries the backlash,
  // the lead-screw error, the axis skew and the vibration of SOURCES.md, and the probe and the
  // gripper drift on their stages (the sample stage carries no tool that warms).
  auto rig = makeRig();
  ASSERT_TRUE(rig);
  const auto& w = rig->world().impl();
  for (const char* st : {"probe", "gripper", "sample"}) {
    const auto& s = w.stages.at(st);
    EXPECT_GT(s.backlash_um, 0) << st;
    EXPECT_GT(s.leadscrew_error_um, 0) << st;
    EXPECT_GT(s.axis_skew_rad.norm(), 0) << st;
    EXPECT_GT(s.vibration_um, 0) << st;
  }
  for (const char* st : {"probe", "gripper"}) {
    EXPECT_GT(w.stages.at(st).tool_drift_um_s.norm(), 0) << st;
  }
}

}  // namespace
}  // namespace umanip::sim::test
