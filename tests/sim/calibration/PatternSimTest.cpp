// SPDX-License-Identifier: GPL-3.0-or-later
// core/calibration/PatternFeatures against the simulator's calibration glass (thesis 4.2.1):
// every detected feature is compared with the true projection of the glass feature its indices
// name (SimWorld::projectUnbounded), which checks the sub-pixel position and that the indexing is
// one constant integer offset from the glass's own (i, j) over the whole image.
//
// The glass: features centred at sample-frame (i, j) * pitch at z = 0, square corners at
// +-feature / 2 (devices/sim/SimRender.cpp renderCalibrationGlass). The sample frame is the world
// frame shifted by the sample stage's position plus its tool offset and turned by its theta
// (SimWorld.h: equal to the world frame while the stage is at its start); sampleToWorld below
// rebuilds that from the stage truth and the config, and SampleFrameIsTheWorldFrameAtTheStart
// checks the default case.
//
// Tolerances follow the noise: each scene is rendered without noise (the systematic error, which
// must stay small: the renderer's own centroid honesty is 0.05 px, SimOpticsTest) and with kDraws
// independent noise draws. The spread of one feature's position over the draws measures the
// noise-induced error of the detector on that scene (the same estimator, the same pixels, only the
// shot and read noise differ); the RMS error against the truth must stay within
// kNoiseFactor * sqrt(bias^2 + spread^2) (+ 0.01 px): the RMS of a sum of a bias and a noise of
// those sizes, with room for the sampling error of kDraws draws.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>
#include <numbers>
#include <random>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "app/DefaultConfig.h"
#include "core/calibration/PatternFeatures.h"
#include "core/calibration/Rotation.h"
#include "core/calibration/WeakPerspective.h"
#include "devices/sim/SimWorld.h"
#include "tests/sim/IdealOptics.h"

namespace umanip::calib {
namespace {

using sim::SimWorld;

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr int kDraws = 4;
constexpr double kNoiseFactor = 1.5;

nlohmann::json shippedConfig() {
  return nlohmann::json::parse(kDefaultWorkstationConfigJson);
}

struct Scene {
  std::string camera = "fine";
  double zoom = 3.0;
  std::string kind = "circles";
  double pitch_um = 100.0;
  double feature_um = 50.0;
  double sample_theta_deg = 0.0;
  bool dust = false;
};

/// A world at the scene's zoom, focused on the glass (z = 0): the focus drive position comes from
/// SimWorld::focusForUm at the image centre's glass point, so the world is built twice.
std::shared_ptr<SimWorld> makeWorld(const Scene& s, std::uint64_t seed) {
  // Ideal optics and mechanics: the bias bounds are noise-free ones (tests/sim/IdealOptics.h); the
  // sample stage's skew and lead-screw error would move the glass off the pose the truth is
  // projected from by up to ~0.2 um (0.23 px at 6x).
  nlohmann::json sim =
      umanip::testing::withIdealMechanics(umanip::testing::withIdealOptics(shippedConfig()["sim"]));
  sim["zoom_focus"]["zoom"] = s.zoom;
  auto w = SimWorld::create(sim, seed);
  EXPECT_TRUE(w) << (w ? "" : w.error().toString());
  if (!w) {
    return nullptr;
  }
  const auto f = (*w)->focusForUm(s.camera, {0, 0, 0});
  EXPECT_TRUE(f.has_value());
  sim["zoom_focus"]["focus_um"] = *f;
  w = SimWorld::create(sim, seed);
  EXPECT_TRUE(w);
  if (!w) {
    return nullptr;
  }
  std::shared_ptr<SimWorld> world = *w;
  EXPECT_NEAR(world->focusNowUm(), *f, 1e-9);
  world->setSpheres({});
  if (!s.dust) {
    world->clearDust();
  }
  world->setToolsVisible(false);
  EXPECT_TRUE(world->setCalibrationGlass(s.kind, s.pitch_um, s.feature_um).ok());
  if (s.sample_theta_deg != 0.0) {
    auto p = world->stageTruthUm("sample");
    p[2] = s.sample_theta_deg;
    EXPECT_TRUE(world->placeStageUm("sample", p).ok());
  }
  return world;
}

/// Sample frame -> world (x-y, z = 0): stage position + tool offset, turned by the stage's theta.
Eigen::Vector3d sampleToWorld(const SimWorld& w, const Eigen::Vector2d& s) {
  static const nlohmann::json cfg = shippedConfig();
  const auto& off = cfg["sim"]["stages"]["sample"]["tool_offset_um"];
  const auto st = w.stageTruthUm("sample");
  const Eigen::Vector2d origin(st[0] + off[0].get<double>(), st[1] + off[1].get<double>());
  const Eigen::Vector2d p = origin + Eigen::Rotation2Dd(st[2] * kDeg) * s;
  return {p.x(), p.y(), 0.0};
}

Eigen::Vector2d truePx(const SimWorld& w, const std::string& cam, const Eigen::Vector2d& s) {
  const auto p = w.projectUnbounded(cam, sampleToWorld(w, s));
  EXPECT_TRUE(p.has_value());
  return {p->u_px, p->v_px};
}

PatternOptions options(const Scene& s) {
  PatternOptions o;
  o.pitch_um = s.pitch_um;
  o.feature_um = s.feature_um;
  return o;
}

Expected<PatternDetection> detect(const Scene& s, const cv::Mat& img, const PatternOptions& o) {
  return s.kind == "circles" ? detectCircleGrid(img, o) : detectSquareGrid(img, o);
}

/// One detection compared with the truth.
struct Match {
  bool ok = false;
  Eigen::Vector2i origin_site = Eigen::Vector2i::Zero();    ///< glass (i, j) of index (0, 0)
  std::map<std::pair<int, int>, Eigen::Vector2d> error_px;  ///< per (pattern x, y in um): det-true
  double max_error_px = 0;
  int visible = 0;  ///< glass features fully inside the image (border margin + blur)
  int found = 0;    ///< of those, detected
};

/// Finds which glass feature the index origin is (the site whose true projection is nearest the
/// detected (0, 0) feature), then compares every feature with the truth of its site.
Match compare(const SimWorld& w, const Scene& s, const PatternDetection& d, int border_px) {
  Match m;
  const auto ct = w.cameraTruth(s.camera);
  Eigen::Vector2d origin_px = Eigen::Vector2d::Zero();
  int n0 = 0;
  for (const auto& f : d.features) {
    if (f.i == 0 && f.j == 0) {
      origin_px += f.image_px;
      ++n0;
    }
  }
  EXPECT_GT(n0, 0) << "no feature has index (0, 0)";
  if (n0 == 0) {
    return m;
  }
  origin_px /= n0;  // the disc centre, or the mean of the square's corners
  const double pitch_px = s.pitch_um / ct.um_per_px;
  const int range = static_cast<int>(std::ceil(std::hypot(ct.width, ct.height) / pitch_px)) + 4;
  double best = 1e300;
  for (int a = -range; a <= range; ++a) {
    for (int b = -range; b <= range; ++b) {
      const double dist =
          (truePx(w, s.camera, Eigen::Vector2d(a, b) * s.pitch_um) - origin_px).norm();
      if (dist < best) {
        best = dist;
        m.origin_site = {a, b};
      }
    }
  }
  EXPECT_LT(best, 0.25 * pitch_px) << "the index origin is no glass feature";
  // Every feature against the truth of its site: one constant integer offset for the whole image
  // means every error is sub-pixel (a wrong index is off by a pitch).
  std::set<std::pair<int, int>> sites;
  for (const auto& f : d.features) {
    const Eigen::Vector2d glass =
        m.origin_site.cast<double>() * s.pitch_um + f.pattern_um.head<2>();
    const Eigen::Vector2d e = f.image_px - truePx(w, s.camera, glass);
    m.error_px[{static_cast<int>(std::lround(f.pattern_um.x() * 1000)),
                static_cast<int>(std::lround(f.pattern_um.y() * 1000))}] = e;
    m.max_error_px = std::max(m.max_error_px, e.norm());
    sites.insert({f.i + m.origin_site.x(), f.j + m.origin_site.y()});
  }
  // Recall: glass features whose whole blurred image lies inside the image and the border margin.
  const double h = 0.5 * s.feature_um;
  const double margin = border_px + 5.0;  // + the blurred edge (3 sigma, sigma <= 1.5 px)
  for (int a = -range; a <= range; ++a) {
    for (int b = -range; b <= range; ++b) {
      const Eigen::Vector2d c = Eigen::Vector2d(a, b) * s.pitch_um;
      bool inside = true;
      for (const auto& q : {Eigen::Vector2d(-h, -h), Eigen::Vector2d(h, -h), Eigen::Vector2d(-h, h),
                            Eigen::Vector2d(h, h)}) {
        const Eigen::Vector2d p = truePx(w, s.camera, c + q);
        inside = inside && p.x() >= margin && p.y() >= margin && p.x() <= ct.width - 1 - margin &&
                 p.y() <= ct.height - 1 - margin;
      }
      if (inside) {
        ++m.visible;
        m.found += sites.count({a, b}) > 0 ? 1 : 0;
      }
    }
  }
  m.ok = true;
  return m;
}

double rms(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) {
    s += x * x;
  }
  return v.empty() ? 0.0 : std::sqrt(s / static_cast<double>(v.size()));
}

struct Accuracy {
  double bias_rms_px = 0;    ///< noise-free render
  double noisy_rms_px = 0;   ///< over kDraws noisy renders
  double spread_rms_px = 0;  ///< per-feature standard deviation over the draws (RMS over features)
  double max_error_px = 0;
  double recall = 0;  ///< worst over the draws
  int features = 0;
  double detect_ms = 0;  ///< slowest detection of the draws
};

/// Renders the scene noise-free and with kDraws noise draws; the statistics of the errors.
Accuracy measure(const Scene& s, const PatternOptions& o, std::uint64_t seed) {
  Accuracy acc;
  auto w = makeWorld(s, seed);
  if (!w) {
    ADD_FAILURE();
    return acc;
  }
  const std::string what = s.camera + " zoom " + std::to_string(s.zoom) + " " + s.kind;
  auto clean = detect(s, w->renderNow(s.camera, false), o);
  EXPECT_TRUE(clean) << what << ": " << (clean ? "" : clean.error().toString());
  if (!clean) {
    return acc;
  }
  Match m0 = compare(*w, s, *clean, o.border_margin_px);
  std::vector<double> e0;
  for (const auto& [k, e] : m0.error_px) {
    e0.push_back(e.norm());
  }
  acc.bias_rms_px = rms(e0);
  acc.recall = 1.0;
  std::map<std::pair<int, int>, std::vector<Eigen::Vector2d>> per;
  std::vector<double> all;
  for (int k = 0; k < kDraws; ++k) {
    const cv::Mat img = w->renderNow(s.camera, true);
    const auto t0 = std::chrono::steady_clock::now();
    auto det = detect(s, img, o);
    acc.detect_ms = std::max(
        acc.detect_ms,
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    EXPECT_TRUE(det) << what << ": " << (det ? "" : det.error().toString());
    if (!det) {
      return acc;
    }
    Match m = compare(*w, s, *det, o.border_margin_px);
    EXPECT_EQ(m.origin_site, m0.origin_site) << what << ": the index origin moved with the noise";
    EXPECT_LT(m.max_error_px, 1.0) << what << ": an index is off";
    acc.max_error_px = std::max(acc.max_error_px, m.max_error_px);
    acc.recall = std::min(acc.recall, m.visible > 0 ? double(m.found) / m.visible : 0.0);
    for (const auto& [key, e] : m.error_px) {
      per[key].push_back(e);
      all.push_back(e.norm());
    }
  }
  acc.noisy_rms_px = rms(all);
  acc.features = static_cast<int>(per.size());
  double var = 0;
  int nv = 0;
  for (const auto& [key, es] : per) {
    if (es.size() < 2) {
      continue;
    }
    Eigen::Vector2d mean = Eigen::Vector2d::Zero();
    for (const auto& e : es) {
      mean += e;
    }
    mean /= static_cast<double>(es.size());
    double ss = 0;
    for (const auto& e : es) {
      ss += (e - mean).squaredNorm();
    }
    var += ss / static_cast<double>(es.size() - 1);
    ++nv;
  }
  acc.spread_rms_px = nv > 0 ? std::sqrt(var / nv) : 0.0;
  return acc;
}

struct Case {
  Scene scene;
  double max_bias_px;  ///< noise-free RMS error allowed
};

void runCases(const std::vector<Case>& cases, const char* label) {
  std::uint64_t seed = 11;
  for (const auto& c : cases) {
    const Scene& s = c.scene;
    const Accuracy a = measure(s, options(s), seed++);
    const double tol = kNoiseFactor * std::hypot(a.bias_rms_px, a.spread_rms_px) + 0.01;
    std::printf(
        "[%s] %-6s zoom %4.1f %-7s pitch %5.0f um: %3d features, recall %.3f, RMS %.3f px "
        "(noise-free %.3f, spread over draws %.3f, max %.3f; tolerance %.3f), %.0f ms\n",
        label, s.camera.c_str(), s.zoom, s.kind.c_str(), s.pitch_um, a.features, a.recall,
        a.noisy_rms_px, a.bias_rms_px, a.spread_rms_px, a.max_error_px, tol, a.detect_ms);
    const std::string what = s.camera + " zoom " + std::to_string(s.zoom) + " " + s.kind;
    EXPECT_GE(a.recall, 0.98) << what;
    EXPECT_LE(a.bias_rms_px, c.max_bias_px) << what;
    EXPECT_LE(a.noisy_rms_px, tol) << what;
  }
}

// Pitches chosen as a lab would choose its glass per magnification (thesis 4.2.1): 25-80 px.
TEST(PatternSim, CircleCentresAcrossZoomsAndCameras) {
  runCases({{{"fine", 1.0, "circles", 200, 100}, 0.05},
            {{"fine", 1.0, "circles", 100, 50}, 0.05},
            {{"fine", 3.0, "circles", 100, 50}, 0.05},
            {{"fine", 6.0, "circles", 50, 25}, 0.05},
            {{"coarse", 3.0, "circles", 200, 100}, 0.05},
            {{"coarse", 1.0, "circles", 500, 250}, 0.05}},
           "circles");
}

TEST(PatternSim, SquareCornersAcrossZoomsAndCameras) {
  runCases({{{"fine", 1.0, "squares", 200, 100}, 0.05},
            {{"fine", 1.0, "squares", 100, 50}, 0.05},
            {{"fine", 3.0, "squares", 100, 50}, 0.05},
            {{"fine", 6.0, "squares", 50, 25}, 0.05},
            {{"coarse", 3.0, "squares", 200, 100}, 0.05},
            {{"coarse", 1.0, "squares", 500, 250}, 0.05}},
           "squares");
}

TEST(PatternSim, CircleMomentsBeatTheEdgeFit) {
  Scene s{"fine", 3.0, "circles", 100, 50};
  PatternOptions o = options(s);
  const Accuracy moments = measure(s, o, 5);
  o.circle_method = CircleMethod::EdgeFit;
  const Accuracy edges = measure(s, o, 5);
  std::printf("[method] moments RMS %.3f px (noise-free %.3f), edge fit RMS %.3f px (%.3f)\n",
              moments.noisy_rms_px, moments.bias_rms_px, edges.noisy_rms_px, edges.bias_rms_px);
  EXPECT_LT(moments.noisy_rms_px, edges.noisy_rms_px);
  EXPECT_LT(edges.noisy_rms_px, 0.2);
}

// The features feed the weak-perspective calibration directly (thesis 4.2.1 -> 4.2): the recovered
// magnification, turn about the optical axis and distortion against the camera's truth. The
// pattern frame is parallel to the world frame here (sample stage at theta = 0), so alpha is
// comparable; the tilts of a plane are recovered only up to sign and are not checked.
TEST(PatternSim, FeaturesCalibrateTheCamera) {
  for (const Scene& s :
       {Scene{"fine", 3.0, "circles", 100, 50}, Scene{"fine", 3.0, "squares", 100, 50},
        Scene{"coarse", 3.0, "circles", 200, 100}}) {
    auto w = makeWorld(s, 31);
    ASSERT_TRUE(w);
    auto det = detect(s, w->renderNow(s.camera, true), options(s));
    ASSERT_TRUE(det) << det.error().toString();
    const auto t = w->cameraTruth(s.camera);
    CalibrationOptions co;
    co.pixel_um = t.pixel_um;
    co.cx_px = 0.5 * (t.width - 1);
    co.cy_px = 0.5 * (t.height - 1);
    co.prior_R = rotationFromAngles(t.alpha_deg * kDeg, t.beta_deg * kDeg, t.gamma_deg * kDeg);
    auto cal = calibrateWeakPerspective(toCorrespondences(*det), co);
    ASSERT_TRUE(cal) << cal.error().toString();
    const Eigen::Vector3d ang = cal->model.anglesDeg();
    std::printf(
        "[calibrate] %s zoom %.1f %s: M %.5f (truth %.5f), alpha %.4f deg (%.4f), kappa1 "
        "%.4g (%.4g), reprojection RMS %.3f px\n",
        s.camera.c_str(), s.zoom, s.kind.c_str(), cal->model.M, t.M, ang.x(), t.alpha_deg,
        cal->model.kappa1_per_um2, t.kappa1_per_um2, cal->reprojection.rms_px);
    EXPECT_NEAR(cal->model.M / t.M, 1.0, 2e-4) << s.kind;
    EXPECT_NEAR(ang.x(), t.alpha_deg, 0.005) << s.kind;
    EXPECT_NEAR(cal->model.kappa1_per_um2, t.kappa1_per_um2, 0.1 * std::abs(t.kappa1_per_um2))
        << s.kind;
    EXPECT_LT(cal->reprojection.rms_px, s.kind == "circles" ? 0.05 : 0.2) << s.kind;
  }
}

TEST(PatternSim, SampleFrameIsTheWorldFrameAtTheStart) {
  Scene s;
  auto w = makeWorld(s, 3);
  ASSERT_TRUE(w);
  const Eigen::Vector3d p = sampleToWorld(*w, Eigen::Vector2d(0, 0));
  EXPECT_NEAR(p.x(), 0.0, 1e-9);
  EXPECT_NEAR(p.y(), 0.0, 1e-9);
  EXPECT_NEAR(w->stageTruthUm("sample").at(2), 0.0, 1e-12);
}

TEST(PatternSim, RotatedGlassKeepsConsistentIndices) {
  for (const char* kind : {"circles", "squares"}) {
    for (double theta : {-25.0, 12.0, 25.0}) {
      Scene s{"fine", 3.0, kind, 100, 50, theta};
      auto w = makeWorld(s, 21);
      ASSERT_TRUE(w);
      auto det = detect(s, w->renderNow(s.camera, true), options(s));
      ASSERT_TRUE(det) << kind << " " << theta << ": " << det.error().toString();
      Match m = compare(*w, s, *det, options(s).border_margin_px);
      // The i axis is the lattice axis nearest the image's +u: the glass's own x axis for a glass
      // turned by less than 45 degrees (the fine camera adds alpha = 2.4 degrees).
      EXPECT_NEAR(det->angle_rad, (theta + w->cameraTruth("fine").alpha_deg) * kDeg, 0.02)
          << kind << " " << theta;
      EXPECT_LT(m.max_error_px, 0.5) << kind << " " << theta;
      EXPECT_GE(m.found, m.visible * 98 / 100) << kind << " " << theta;
    }
  }
}

TEST(PatternSim, DustAndMissingFeaturesDoNotBreakTheIndexing) {
  for (const char* kind : {"circles", "squares"}) {
    Scene s{"fine", 1.0, kind, 200, 100, 0.0, true};
    auto w = makeWorld(s, 4);
    ASSERT_TRUE(w);
    cv::Mat img = w->renderNow(s.camera, true);
    // Erase the feature at the image centre and a few others (missing chrome): paint them with
    // the background level, so the index origin moves to a neighbour.
    const auto ct = w->cameraTruth(s.camera);
    // Half the square's diagonal (covers a disc too).
    const double r_px = 0.71 * s.feature_um / ct.um_per_px;
    std::mt19937_64 rng(9);
    std::uniform_real_distribution<double> uu(0.1 * ct.width, 0.9 * ct.width),
        vv(0.1 * ct.height, 0.9 * ct.height);
    std::vector<cv::Point2d> erase = {{0.5 * (ct.width - 1), 0.5 * (ct.height - 1)}};
    for (int k = 0; k < 6; ++k) {
      erase.emplace_back(uu(rng), vv(rng));
    }
    // Extra dust specks of about a feature's size between the features (debris).
    std::vector<cv::Point> specks;
    for (int k = 0; k < 6; ++k) {
      specks.emplace_back(static_cast<int>(uu(rng)), static_cast<int>(vv(rng)));
    }
    auto noDust = makeWorld({s.camera, s.zoom, s.kind, s.pitch_um, s.feature_um}, 4);
    ASSERT_TRUE(noDust);
    auto clean = detect(s, noDust->renderNow(s.camera, false), options(s));
    ASSERT_TRUE(clean);
    // Erase whole features (by their centres: a disc, or the mean of a square's corners) near the
    // erase points.
    std::map<std::pair<int, int>, std::pair<Eigen::Vector2d, int>> centres;
    for (const auto& f : clean->features) {
      auto& c = centres.try_emplace({f.i, f.j}, Eigen::Vector2d::Zero(), 0).first->second;
      c.first += f.image_px;
      ++c.second;
    }
    const double pitch_px = s.pitch_um / ct.um_per_px;
    int erased = 0;
    for (const auto& [key, c] : centres) {
      const Eigen::Vector2d q = c.first / c.second;
      for (const auto& p : erase) {
        if (std::hypot(q.x() - p.x, q.y() - p.y) < 0.6 * pitch_px) {
          cv::circle(img, cv::Point(static_cast<int>(q.x()), static_cast<int>(q.y())),
                     static_cast<int>(r_px) + 4, cv::Scalar(233), cv::FILLED);
          ++erased;
          break;
        }
      }
    }
    for (const auto& p : specks) {
      cv::ellipse(img, p, cv::Size(static_cast<int>(r_px * 0.6), static_cast<int>(r_px * 0.4)), 30,
                  0, 360, cv::Scalar(40), cv::FILLED);
    }
    auto det = detect(s, img, options(s));
    ASSERT_TRUE(det) << kind << ": " << det.error().toString();
    Match m = compare(*w, s, *det, options(s).border_margin_px);
    EXPECT_TRUE(m.ok);
    EXPECT_NE(m.origin_site, Eigen::Vector2i(0, 0)) << "the centre feature was erased";
    // Every feature that is reported sits on its own site (dust under a feature may pull it by a
    // fraction of a pixel; an index error would be a whole pitch).
    EXPECT_LT(m.max_error_px, 0.25 * pitch_px) << kind;
    int off = 0;
    for (const auto& [key, e] : m.error_px) {
      off += e.norm() > 0.5 ? 1 : 0;
    }
    EXPECT_LE(off, static_cast<int>(m.error_px.size()) / 20) << kind << ": features pulled by dust";
    // Lost: the erased features, and those that dust (14 specks of the scene, 6 painted) touches.
    EXPECT_GE(m.found, m.visible - erased - 12) << kind << ": " << erased << " erased";
    std::printf(
        "[dust] %s: %d of %d visible found (%d erased), max error %.2f px, rejected: shape %d, "
        "lattice %d, fit %d\n",
        kind, m.found, m.visible, erased, m.max_error_px, det->rejected_shape,
        det->rejected_lattice, det->rejected_fit);
  }
}

TEST(PatternSim, FloatImagesGiveTheSameFeatures) {
  Scene s{"fine", 3.0, "circles", 100, 50};
  auto w = makeWorld(s, 8);
  ASSERT_TRUE(w);
  cv::Mat img = w->renderNow(s.camera, true), f;
  img.convertTo(f, CV_32F, 1.0 / 255.0);
  auto a = detectCircleGrid(img, options(s));
  auto b = detectCircleGrid(f, options(s));
  ASSERT_TRUE(a && b);
  ASSERT_EQ(a->features.size(), b->features.size());
  for (std::size_t k = 0; k < a->features.size(); ++k) {
    EXPECT_EQ(a->features[k].i, b->features[k].i);
    EXPECT_NEAR((a->features[k].image_px - b->features[k].image_px).norm(), 0.0, 1e-3);
  }
}

TEST(PatternSim, BadInputsAreRefusedWithTheReason) {
  Scene s{"fine", 3.0, "circles", 100, 50};
  const PatternOptions o = options(s);
  auto e = detectCircleGrid(cv::Mat(), o);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("empty"), std::string::npos) << e.error().message();
  e = detectSquareGrid(cv::Mat(64, 64, CV_16UC1, cv::Scalar(100)), o);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("CV_16UC1"), std::string::npos) << e.error().message();
  PatternOptions bad = o;
  bad.feature_um = 120;
  e = detectCircleGrid(cv::Mat(64, 64, CV_8UC1, cv::Scalar(200)), bad);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("feature_um=120"), std::string::npos) << e.error().message();
  bad = o;
  bad.pitch_um = std::nan("");
  e = detectCircleGrid(cv::Mat(64, 64, CV_8UC1, cv::Scalar(200)), bad);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("pitch_um"), std::string::npos) << e.error().message();
  e = detectCircleGrid(cv::Mat(64, 64, CV_8UC1, cv::Scalar(200)), o);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("contrast"), std::string::npos) << e.error().message();

  // Too few: a crop with a couple of discs.
  auto w = makeWorld(s, 2);
  ASSERT_TRUE(w);
  cv::Mat img = w->renderNow("fine", true);
  const double pitch_px = s.pitch_um / w->cameraTruth("fine").um_per_px;
  const int side = static_cast<int>(1.8 * pitch_px);
  e = detectCircleGrid(
      img(cv::Rect(img.cols / 2 - side / 2, img.rows / 2 - side / 2, side, side)).clone(), o);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("min_features=6"), std::string::npos) << e.error().message();

  // Irregular: discs at random places.
  cv::Mat random(600, 800, CV_8UC1, cv::Scalar(230));
  std::mt19937_64 rng(3);
  std::uniform_int_distribution<int> x(30, 770), y(30, 570);
  for (int k = 0; k < 60; ++k) {
    cv::circle(random, cv::Point(x(rng), y(rng)), 10, cv::Scalar(30), cv::FILLED, cv::LINE_AA);
  }
  e = detectCircleGrid(random, o);
  ASSERT_FALSE(e);
  EXPECT_NE(e.error().message().find("irregular lattice"), std::string::npos)
      << e.error().message();
}

}  // namespace
}  // namespace umanip::calib
