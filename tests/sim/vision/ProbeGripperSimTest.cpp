// SPDX-License-Identifier: GPL-3.0-or-later
// The top-view probe tip where the probe's silhouette meets the gripper's (issue 17, "tip
// outliers"). On the shipped plant at 1x the gripper's jaws lie in the middle of the fine view,
// and a probe whose end lies on a jaw merges with it into one dark silhouette: the probe's end is
// hidden. The detector used to walk the mid-line through the jaw and report the jaw's far edge
// as the tip (8.8-30.5 px off in `micromanip-cli sweep detect --seeds 20 --set zoom=1`, seeds 4,
// 14, 16 and 19). It must now refuse those frames (the tip is not visible) or be within the noise
// bound; and a probe whose end is near the jaw but clear of it must still be found.
// The scenes are the sweep's frames: the same world seed, the probe tip where the experiment put
// it, the experiment's sim config (the shipped plant, 20 spheres of 40 um, focus on them, noise).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <numbers>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "core/vision/Probe.h"
#include "devices/sim/SimWorld.h"

namespace umanip::vision {
namespace {

using sim::SimWorld;

constexpr double kZoom = 1.0;
constexpr double kSphereUm = 40.0;
constexpr double kReadNoiseDn = 1.0;

/// The detect experiment's sim config at 1x over the shipped plant (the code defaults).
nlohmann::json detectConfig() {
  return {
      {"zoom_focus", {{"zoom", kZoom}, {"focus_um", 0.5 * kSphereUm}}},
      {"scene", {{"sphere_diameter_um", kSphereUm}, {"sphere_count", 20}}},
      {"cameras",
       {{"fine", {{"read_noise_dn", kReadNoiseDn}}}, {"side", {{"read_noise_dn", kReadNoiseDn}}}}},
      {"noise", true}};
}

struct Scene {
  const char* what;
  std::uint64_t world_seed;
  double x_um;
  double y_um;
};

/// The frames of the sweep that gave the outliers (sweep seed, frame): the world seed is
/// seed + 7919 frame, the tip where DetectExperiment placed it (its ground_truth.frames).
constexpr Scene kOnTheJaw[] = {
    {"seed 14 frame 3 (28.6 px)", 23771, 1044.9642250303004, -12.493820295735532},
    {"seed 19 frame 3 (30.5 px)", 23776, 990.4417146274609, 257.11878930180956},
    {"seed 4 frame 2 (13.3 px)", 15842, 1010.1217513100091, 287.3740456687183},
    {"seed 16 frame 19 (8.8 px)", 150477, 1082.6066603726485, 20.199703780123855},
};

/// The probe's back direction on the glass (the shipped probe's azimuth, 200 deg).
Eigen::Vector3d probeBackXy() {
  constexpr double kAz = 200.0 * std::numbers::pi / 180.0;
  return {std::cos(kAz), std::sin(kAz), 0.0};
}

/// Frames of the same sweep whose end is in view but close to a jaw, with the jaw against one of
/// the probe's side edges near the end (a first version of the check refused them): found before
/// and after.
constexpr Scene kNearTheJaw[] = {
    {"seed 1 frame 9", 71272, 997.8769553921902, 88.63506625248374},
    {"seed 1 frame 10", 79191, 1177.0003269274494, 59.90837827885207},
    {"seed 18 frame 15", 118803, 1047.7816884427666, 346.8078544290065},
    {"seed 5 frame 8", 63357, 890.3303481102866, 289.55849055943145},
};

struct Outcome {
  bool found = false;
  double error_px = 0.0;  ///< from the visible apex (SimWorld::probeTipApex)
  double bound_px = 0.0;  ///< the noise-free detection's error + 6 sigma of one edge point
  bool apex_on_gripper = false;
  double gripper_px = 1e9;  ///< from the apex to the nearest pixel of the gripper's image
  double clear_px = 0.0;    ///< the detect experiment's clearance (taper + width) in pixels
  std::string why;
};

/// Pixels where two noise-free renders differ by more than 2 DN.
cv::Mat differs(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat d;
  cv::absdiff(a, b, d);
  return d > 2;
}

/// 1 sigma of one edge point's position (px): the frame's noise (noisy minus clean, over the ROI's
/// background) over the steepest gradient of the probe's edge in the clean frame.
double edgeSigmaPx(const cv::Mat& img, const cv::Mat& clean, const cv::Rect& roi) {
  cv::Mat diff;
  cv::subtract(img(roi), clean(roi), diff, cv::noArray(), CV_32F);
  cv::Mat bg_mask = clean(roi) > 0.9 * cv::mean(clean(roi))[0];
  cv::Scalar mean_n, sd_n;
  cv::meanStdDev(diff, mean_n, sd_n, bg_mask);
  cv::Mat gx, gy, mag;
  cv::Mat cf;
  clean(roi).convertTo(cf, CV_32F);
  cv::Sobel(cf, gx, CV_32F, 1, 0, 3, 0.125);
  cv::Sobel(cf, gy, CV_32F, 0, 1, 3, 0.125);
  cv::magnitude(gx, gy, mag);
  double g_max = 0.0;
  cv::minMaxLoc(mag, nullptr, &g_max);
  return sd_n[0] / g_max;
}

/// The detector's parameters for the default probe (40 um wide) in the fine view, and the search
/// window round the true apex (2.5 probe widths, at least 60 px, either side).
std::pair<ProbeTopParams, cv::Rect> tipSearch(const sim::SimWorld& w, const sim::ImagePoint& apex,
                                              const cv::Mat& img) {
  const auto ct = w.cameraTruth("fine");
  ProbeTopParams p;
  p.axis_angle_rad = w.probeAxisImageAngle("fine").value_or(0.0);
  const double width_px = 40.0 / ct.um_per_px;  // the probe's default width
  p.min_width_px = 0.7 * width_px;
  p.max_width_px = 1.3 * width_px;
  const int half = static_cast<int>(std::max(60.0, 2.5 * width_px));
  const cv::Rect roi = cv::Rect(static_cast<int>(apex.u_px) - half,
                                static_cast<int>(apex.v_px) - half, 2 * half, 2 * half) &
                       cv::Rect(0, 0, img.cols, img.rows);
  return {p, roi};
}

Outcome detectAt(const Scene& s, double back_um = 0.0) {
  Outcome o;
  auto w_or = SimWorld::create(detectConfig(), s.world_seed);
  EXPECT_TRUE(w_or) << w_or.error().toString();
  SimWorld& w = **w_or;
  // The gripper's image: the tools drawn with the probe out of the view, against no tools.
  EXPECT_TRUE(w.placeProbeTipUm(Eigen::Vector3d(-7000.0, 0.0, 5.0)));
  const cv::Mat gripper_only = w.renderNow("fine", false);
  w.setToolsVisible(false);
  const cv::Mat no_tools = w.renderNow("fine", false);
  w.setToolsVisible(true);
  const cv::Mat gripper_mask = differs(gripper_only, no_tools);
  const Eigen::Vector3d tip(s.x_um, s.y_um, 5.0);
  EXPECT_TRUE(w.placeProbeTipUm(tip + back_um * probeBackXy()));
  const cv::Mat img = w.renderNow("fine", true);
  const cv::Mat clean = w.renderNow("fine", false);
  const auto apex = w.probeTipApex("fine");
  EXPECT_TRUE(apex);
  o.apex_on_gripper = gripper_mask.at<std::uint8_t>(static_cast<int>(std::lround(apex->v_px)),
                                                    static_cast<int>(std::lround(apex->u_px))) != 0;
  const auto ct = w.cameraTruth("fine");
  o.clear_px = (60.0 + 40.0) / ct.um_per_px;  // the probe's default taper and width
  for (int y = 0; y < gripper_mask.rows; ++y) {
    for (int x = 0; x < gripper_mask.cols; ++x) {
      if (gripper_mask.at<std::uint8_t>(y, x) != 0) {
        o.gripper_px = std::min(o.gripper_px, std::hypot(x - apex->u_px, y - apex->v_px));
      }
    }
  }
  const auto [p, roi] = tipSearch(w, *apex, img);
  // The bound: the detector's error on the noise-free frame (its model's bias) plus 6 sigma of one
  // edge point's position, the frame's noise (noisy minus clean, over the ROI's background) over
  // the steepest gradient of the probe's edge in the clean frame.
  auto d0 = detectProbeTipTop(clean, p, roi);
  const double bias = d0 ? std::hypot(d0->u_px - apex->u_px, d0->v_px - apex->v_px) : 0.0;
  o.bound_px = bias + 6.0 * edgeSigmaPx(img, clean, roi);
  auto d = detectProbeTipTop(img, p, roi);
  if (d) {
    o.found = true;
    o.error_px = std::hypot(d->u_px - apex->u_px, d->v_px - apex->v_px);
  } else {
    o.why = d.error().toString();
  }
  return o;
}

/// The gripper moved 4 mm along y, out of the fine view.
::testing::AssertionResult moveGripperOut(SimWorld& w) {
  std::vector<double> g = w.stageTruthUm("gripper");
  if (g.size() < 2) {
    return ::testing::AssertionFailure() << "the gripper stage has " << g.size() << " axes";
  }
  g[1] += 4000.0;
  if (Status st = w.placeStageUm("gripper", g); !st) {
    return ::testing::AssertionFailure() << st.toString();
  }
  return ::testing::AssertionSuccess();
}

TEST(ProbeOnTheGripper, AHiddenEndIsRefusedNotReportedOnTheJaw) {
  for (const Scene& s : kOnTheJaw) {
    const Outcome o = detectAt(s);
    std::printf("%s: apex %s the gripper; %s %.3f px (bound %.3f) %s\n", s.what,
                o.apex_on_gripper ? "on" : "off", o.found ? "found" : "refused", o.error_px,
                o.bound_px, o.why.c_str());
    // The scene is what it should be: the tip the camera would see lies on a jaw's image.
    EXPECT_TRUE(o.apex_on_gripper) << s.what;
    // Hidden: refused (the old detector reported the jaw's far edge, 8.8-30.5 px off).
    EXPECT_FALSE(o.found) << s.what << ": " << o.error_px << " px";
  }
}

TEST(ProbeOnTheGripper, AnEndClearOfTheJawIsStillFound) {
  // The same scenes with the probe drawn back along its axis until its end is as clear of the
  // jaw's image as the detect experiment keeps it of dust (its taper and width): its body still
  // crosses or passes the jaw, which the detector must not take for the end.
  for (const Scene& s : kOnTheJaw) {
    Outcome o;
    double back_um = 0.0;
    for (int k = 1; k <= 16; ++k) {
      back_um = 25.0 * k;
      o = detectAt(s, back_um);
      if (o.gripper_px > o.clear_px) {
        break;
      }
    }
    std::printf("%s, end %.0f um back (%.1f px from the gripper): %s %.3f px (bound %.3f) %s\n",
                s.what, back_um, o.gripper_px, o.found ? "found" : "refused", o.error_px,
                o.bound_px, o.why.c_str());
    ASSERT_GT(o.gripper_px, o.clear_px) << s.what;
    ASSERT_TRUE(o.found) << s.what << ": " << o.why;
    EXPECT_LE(o.error_px, o.bound_px) << s.what;
  }
}

TEST(ProbeOnTheGripper, AnEndInViewBesideTheJawIsFound) {
  for (const Scene& s : kNearTheJaw) {
    const Outcome o = detectAt(s);
    std::printf("%s: %.1f px from the gripper; %s %.3f px (bound %.3f) %s\n", s.what, o.gripper_px,
                o.found ? "found" : "refused", o.error_px, o.bound_px, o.why.c_str());
    EXPECT_FALSE(o.apex_on_gripper) << s.what;
    ASSERT_TRUE(o.found) << s.what << ": " << o.why;
    EXPECT_LE(o.error_px, o.bound_px) << s.what;
  }
}

// A sphere beside or ahead of the probe's end is not a jaw: the end stays in view and must be found
// (the virtual pattern's grid meets spheres; the refusal of ends that merge with something dark
// must not catch them). The gripper is moved out of the view, one 40 um sphere is put at a gap of
// 2 um (half a pixel at 1x: under the blur the two silhouettes touch) or 10 um from the tip, ahead
// of it, diagonally ahead on either side and beside either side edge near the end.
TEST(ProbeOnTheGripper, AnEndBesideASphereIsFound) {
  auto w_or = SimWorld::create(detectConfig(), 71272);
  ASSERT_TRUE(w_or) << w_or.error().toString();
  SimWorld& w = **w_or;
  ASSERT_TRUE(moveGripperOut(w));
  const auto ct = w.cameraTruth("fine");
  const auto centre = w.worldAtPixel("fine", 0.5 * ct.width, 0.5 * ct.height, 5.0);
  ASSERT_TRUE(centre);
  const Eigen::Vector3d tip(centre->x(), centre->y(), 5.0);
  ASSERT_TRUE(w.placeProbeTipUm(tip));
  const Eigen::Vector3d ahead = -probeBackXy();
  const double r_um = 0.5 * kSphereUm;
  int n = 0;
  for (double gap_um : {2.0, 10.0}) {
    for (double deg : {0.0, 45.0, -45.0, 100.0, -100.0}) {
      const double a = deg * std::numbers::pi / 180.0;
      const Eigen::Vector3d dir(std::cos(a) * ahead.x() - std::sin(a) * ahead.y(),
                                std::sin(a) * ahead.x() + std::cos(a) * ahead.y(), 0.0);
      // Beside a side edge (100 deg): the sphere's rim that far from the edge, its centre level
      // with a point a radius back from the tip (not against the taper).
      const Eigen::Vector3d c =
          std::abs(deg) > 90.0
              ? Eigen::Vector3d(tip - r_um * ahead + (20.0 + r_um + gap_um) * dir.normalized())
              : Eigen::Vector3d(tip + (r_um + gap_um) * dir);
      w.setSpheres({});
      const cv::Mat no_sphere = w.renderNow("fine", false);
      // Spheres are placed on the sample (its frame): the sample point the world's c lies on.
      Eigen::Vector2d on_sample = c.head<2>();
      for (int it = 0; it < 5; ++it) {
        on_sample += c.head<2>() - w.sampleToWorldUm(on_sample);
      }
      w.setSpheres({{on_sample.x(), on_sample.y(), kSphereUm}});
      // The detection as detectAt does it, on this world (the gripper's image is empty here).
      const cv::Mat img = w.renderNow("fine", true);
      const cv::Mat clean = w.renderNow("fine", false);
      const auto apex = w.probeTipApex("fine");
      ASSERT_TRUE(apex);
      const auto [p, roi] = tipSearch(w, *apex, img);
      // The scene is what it should be: the sphere's image (where it changes the noise-free frame
      // by more than 2 DN) comes within the gap and the blur of the visible apex.
      const cv::Mat sphere_mask = differs(clean, no_sphere);
      double sphere_px = 1e9;
      for (int y = roi.y; y < roi.y + roi.height; ++y) {
        for (int x = roi.x; x < roi.x + roi.width; ++x) {
          if (sphere_mask.at<std::uint8_t>(y, x) != 0) {
            sphere_px = std::min(sphere_px, std::hypot(x - apex->u_px, y - apex->v_px));
          }
        }
      }
      ASSERT_LT(sphere_px, 20.0 + gap_um / ct.um_per_px) << deg << " deg, " << gap_um << " um";
      auto d = detectProbeTipTop(img, p, roi);
      auto d0 = detectProbeTipTop(clean, p, roi);
      std::printf(
          "sphere at %.0f deg, gap %.0f um (%.1f px from the apex): noisy %s %.3f px, clean %s "
          "%.3f px %s\n",
          deg, gap_um, sphere_px, d ? "found" : "refused",
          d ? std::hypot(d->u_px - apex->u_px, d->v_px - apex->v_px) : 0.0,
          d0 ? "found" : "refused",
          d0 ? std::hypot(d0->u_px - apex->u_px, d0->v_px - apex->v_px) : 0.0,
          d ? "" : d.error().toString().c_str());
      ASSERT_TRUE(d) << deg << " deg, " << gap_um << " um: " << d.error().toString();
      // As accurate as without the sphere: the noise-free frame's error with no sphere (the
      // model's bias at this tip) + 6 sigma of one edge point.
      auto d_free = detectProbeTipTop(no_sphere, p, roi);
      ASSERT_TRUE(d_free) << d_free.error().toString();
      const double bound = std::hypot(d_free->u_px - apex->u_px, d_free->v_px - apex->v_px) +
                           6.0 * edgeSigmaPx(img, clean, roi);
      EXPECT_LE(std::hypot(d->u_px - apex->u_px, d->v_px - apex->v_px), bound)
          << deg << " deg, " << gap_um << " um";
      ++n;
    }
  }
  EXPECT_EQ(n, 10);
}

// A probe with nothing near its end is never refused as hidden. At 0.9x the shipped probe's end is
// a point whose outline meets the side edges 11.5-12.2 px past where they stop (the rule's slack
// is 8.9 px): the rule refused it at most stations of the online-calibration experiment's Jacobian
// bootstrap, every seed. The refusal now needs something dark beside the end, outside the body.
TEST(ProbeOnTheGripper, AnEndWithNothingNearItIsFoundAtLowZoom) {
  nlohmann::json cfg = detectConfig();
  cfg["zoom_focus"]["zoom"] = 0.9;
  int n = 0;
  for (std::uint64_t seed : {3U, 6U, 7U, 8U}) {
    auto w_or = SimWorld::create(cfg, seed);
    ASSERT_TRUE(w_or) << w_or.error().toString();
    SimWorld& w = **w_or;
    ASSERT_TRUE(moveGripperOut(w));
    w.setSpheres({});
    const auto ct = w.cameraTruth("fine");
    for (double fu : {0.45, 0.55}) {
      const auto at = w.worldAtPixel("fine", fu * ct.width, fu * ct.height, 5.0);
      ASSERT_TRUE(at);
      ASSERT_TRUE(w.placeProbeTipUm(Eigen::Vector3d(at->x(), at->y(), 5.0)));
      const cv::Mat img = w.renderNow("fine", true);
      const cv::Mat clean = w.renderNow("fine", false);
      const auto apex = w.probeTipApex("fine");
      ASSERT_TRUE(apex);
      const auto [p, roi] = tipSearch(w, *apex, img);
      auto d = detectProbeTipTop(img, p, roi);
      ASSERT_TRUE(d) << "seed " << seed << ": " << d.error().toString();
      auto d0 = detectProbeTipTop(clean, p, roi);
      ASSERT_TRUE(d0) << "seed " << seed << ": " << d0.error().toString();
      const double bound = std::hypot(d0->u_px - apex->u_px, d0->v_px - apex->v_px) +
                           6.0 * edgeSigmaPx(img, clean, roi);
      EXPECT_LE(std::hypot(d->u_px - apex->u_px, d->v_px - apex->v_px), bound) << "seed " << seed;
      // And no flat-end reading of the short point on the noise-free frame (2.7 px short on two of
      // these before): the model's bias stays small.
      EXPECT_LE(std::hypot(d0->u_px - apex->u_px, d0->v_px - apex->v_px), 0.3) << "seed " << seed;
      ++n;
    }
  }
  EXPECT_EQ(n, 8);
}

}  // namespace
}  // namespace umanip::vision
