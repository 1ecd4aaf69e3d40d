// SPDX-License-Identifier: GPL-3.0-or-later
// Vision benchmarks (issues 4 and 17), one thread.
//
// Spheres, on the simulator's full fine frame (1024x768, zoom 4, 20 um spheres: radius 10.3 px,
// noise and optics on, dust, touching clusters; the tools out of the view), scored against the
// simulator's truth:
//  - BM_DetectSpheresFullFrame: our detector (core/vision/Spheres.h) with the expected radius.
//  - BM_HoughCirclesTuned: its peer, OpenCV's HoughCircles, given the same radius range our
//    detector accepts (expected radius +- radius_tolerance), its other parameters (method, dp,
//    param1, param2, minDist, a smoothing pass) chosen by a grid search over the benchmark's own
//    frames that maximises recall, then precision, then speed (the least of five timed passes;
//    tunedHough below; the winner is the benchmark's label).
//  - both report recall (isolated spheres found), precision (detections on a sphere) and the
//    centre rmse against the truth, over the same frames.
//  - BM_DetectSpheresCrowd/N, BM_TrackSpheresCrowd/N: cost as the work grows, 10, 100 and 500
//    spheres in the view (placed at random, none touching), full-frame detection and one tracking
//    step of every sphere (ROI detection per track).
// The probe tip, the side template and the focus measures run on a synthetic 1024x768 frame with
// 20 spheres, touching pairs and dust. Run with --benchmark_format=json.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <benchmark/benchmark.h>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>

#include "core/vision/Focus.h"
#include "core/vision/Probe.h"
#include "core/vision/Spheres.h"
#include "core/vision/Tracking.h"
#include "devices/sim/SimWorld.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace {

using namespace umanip::vision;  // NOLINT
using umanip::sim::SimWorld;
using umanip::vision::testing::SynthCanvas;
using umanip::vision::testing::SynthSphere;

// ---- the simulator's fine frames ---------------------------------------------------------------

constexpr double kZoom = 4.0;
constexpr double kSphereUm = 20.0;
constexpr int kFrames = 4;  // frames (seeds) every sphere benchmark is scored on

struct TruthSphere {
  double u = 0.0, v = 0.0, r = 0.0;
  bool scored = false;  ///< isolated, wholly inside the frame, rim 3 px from any other rim
};

struct SimFrame {
  cv::Mat image;
  std::vector<TruthSphere> truth;
  double r_px = 0.0;  ///< the radius the detector is given: diameter * M / pixel / 2
};

nlohmann::json simConfig(int spheres) {
  return {{"zoom_focus", {{"zoom", kZoom}, {"focus_um", 0.5 * kSphereUm}}},
          {"scene", {{"sphere_diameter_um", kSphereUm}, {"sphere_count", spheres}}}};
}

std::vector<TruthSphere> truthOf(const SimWorld& w, int width, int height) {
  const nlohmann::json truth = w.truthJson("fine");
  std::vector<TruthSphere> out;
  for (const auto& t : truth["spheres"]) {
    out.push_back({t["u_px"].get<double>(), t["v_px"].get<double>(), t["radius_px"].get<double>(),
                   !t["in_cluster"].get<bool>()});
  }
  for (TruthSphere& s : out) {
    const double reach = 1.15 * s.r + 3.0;
    s.scored = s.scored && s.u - reach >= 0 && s.v - reach >= 0 && s.u + reach <= width - 1 &&
               s.v + reach <= height - 1;
    for (const TruthSphere& o : out) {
      if (&o != &s && std::hypot(o.u - s.u, o.v - s.v) > 0.0 &&
          std::hypot(o.u - s.u, o.v - s.v) < s.r + o.r + 3.0) {
        s.scored = false;
      }
    }
  }
  return out;
}

/// A fine frame of the default scene at kZoom (20 spheres, clusters, dust), seeded.
SimFrame defaultFrame(std::uint64_t seed) {
  auto w = SimWorld::create(simConfig(20), seed);
  if (!w) {
    std::fprintf(stderr, "SimWorld::create: %s\n", w.error().toString().c_str());
    std::abort();
  }
  (*w)->setToolsVisible(false);
  SimFrame f;
  f.image = (*w)->renderNow("fine", true);
  f.truth = truthOf(**w, f.image.cols, f.image.rows);
  f.r_px = 0.5 * kSphereUm / (*w)->cameraTruth("fine").um_per_px;
  return f;
}

/// A fine frame with n spheres at random in the view, none touching (rims 4 px apart), seeded.
SimFrame crowdFrame(int n, std::uint64_t seed) {
  auto w = SimWorld::create(simConfig(0), seed);
  if (!w) {
    std::abort();
  }
  SimWorld& world = **w;
  world.setToolsVisible(false);
  const auto ct = world.cameraTruth("fine");
  const double r_px = 0.5 * kSphereUm / ct.um_per_px;
  std::mt19937_64 rng(seed);
  const double m = 1.15 * r_px + 4.0;
  std::uniform_real_distribution<double> uu(m, ct.width - 1 - m);
  std::uniform_real_distribution<double> vv(m, ct.height - 1 - m);
  std::vector<std::pair<double, double>> px;
  for (int tries = 0; static_cast<int>(px.size()) < n && tries < 200000; ++tries) {
    const double u = uu(rng);
    const double v = vv(rng);
    bool ok = true;
    for (const auto& [a, b] : px) {
      ok = ok && std::hypot(a - u, b - v) >= 2.3 * r_px + 4.0;
    }
    if (ok) {
      px.emplace_back(u, v);
    }
  }
  std::vector<umanip::sim::SphereSpec> specs;
  for (const auto& [u, v] : px) {
    if (auto p = world.worldAtPixel("fine", u, v, 0.5 * kSphereUm)) {
      specs.push_back({p->x(), p->y(), kSphereUm});
    }
  }
  world.setSpheres(specs);
  SimFrame f;
  f.image = world.renderNow("fine", true);
  f.truth = truthOf(world, f.image.cols, f.image.rows);
  f.r_px = r_px;
  return f;
}

const std::vector<SimFrame>& frames() {
  static const std::vector<SimFrame> f = [] {
    cv::setNumThreads(1);
    std::vector<SimFrame> out;
    for (int i = 0; i < kFrames; ++i) {
      out.push_back(defaultFrame(101 + static_cast<std::uint64_t>(i)));
    }
    return out;
  }();
  return f;
}

SphereDetectorParams detectorParams(double r_px) {
  SphereDetectorParams p;
  p.expected_radius_px = r_px;
  return p;
}

/// Recall, precision and centre error of detected centres against a frame's truth. A detection
/// within r/2 of a sphere is on it; recall counts the scored spheres with a detection on them.
struct Score {
  int scored = 0, found = 0, detections = 0, on_sphere = 0;
  double se = 0.0;
  int n_err = 0;
  void add(const SimFrame& f, const std::vector<cv::Point2d>& det) {
    detections += static_cast<int>(det.size());
    for (const cv::Point2d& d : det) {
      const bool on = std::any_of(f.truth.begin(), f.truth.end(), [&](const TruthSphere& t) {
        return std::hypot(d.x - t.u, d.y - t.v) < 0.5 * t.r;
      });
      on_sphere += on ? 1 : 0;
    }
    for (const TruthSphere& t : f.truth) {
      if (!t.scored) {
        continue;
      }
      ++scored;
      double best = 1e9;
      for (const cv::Point2d& d : det) {
        best = std::min(best, std::hypot(d.x - t.u, d.y - t.v));
      }
      if (best < 0.5 * t.r) {
        ++found;
        se += best * best;
        ++n_err;
      }
    }
  }
  double recall() const { return scored > 0 ? double(found) / scored : 0.0; }
  double precision() const { return detections > 0 ? double(on_sphere) / detections : 1.0; }
  double rmse() const { return n_err > 0 ? std::sqrt(se / n_err) : 0.0; }
};

std::vector<cv::Point2d> ours(const cv::Mat& img, const SphereDetectorParams& p) {
  std::vector<cv::Point2d> c;
  if (auto d = detectSpheres(img, p)) {
    for (const auto& s : d->spheres) {
      c.emplace_back(s.u_px, s.v_px);
    }
  }
  return c;
}

// ---- the peer: HoughCircles with the same radius range, tuned on the frames --------------------

struct HoughParams {
  int method = cv::HOUGH_GRADIENT;
  double dp = 1.0, param1 = 100.0, param2 = 20.0, min_dist = 20.0;
  double blur_sigma = 0.0;  ///< a Gaussian (5x5) first, or none
  int min_r = 0, max_r = 0;
  std::string text() const {
    char b[200];
    std::snprintf(b, sizeof b,
                  "%s dp=%.1f param1=%.0f param2=%.2f minDist=%.1f blur=%.1f r=[%d,%d]",
                  method == cv::HOUGH_GRADIENT ? "GRADIENT" : "GRADIENT_ALT", dp, param1, param2,
                  min_dist, blur_sigma, min_r, max_r);
    return b;
  }
};

std::vector<cv::Point2d> hough(const cv::Mat& img, const HoughParams& h, cv::Mat& scratch) {
  const cv::Mat* in = &img;
  if (h.blur_sigma > 0.0) {
    cv::GaussianBlur(img, scratch, cv::Size(5, 5), h.blur_sigma);
    in = &scratch;
  }
  std::vector<cv::Vec3f> circles;
  cv::HoughCircles(*in, circles, h.method, h.dp, h.min_dist, h.param1, h.param2, h.min_r, h.max_r);
  std::vector<cv::Point2d> c;
  for (const auto& v : circles) {
    c.emplace_back(v[0], v[1]);
  }
  return c;
}

struct Tuned {
  HoughParams params;
  Score score;
  int candidates = 0;
};

/// The grid search: every combination on every frame, the best by recall, then precision, then
/// time (the frames' total, the least of five passes).
const Tuned& tunedHough() {
  static const Tuned t = [] {
    const auto& fs = frames();
    const double r = fs.front().r_px;
    const SphereDetectorParams dp = detectorParams(r);
    const double tol = dp.radius_tolerance * r + 0.15;
    HoughParams base;
    base.min_r = static_cast<int>(std::floor(r - tol));
    base.max_r = static_cast<int>(std::ceil(r + tol));
    std::vector<HoughParams> grid;
    for (double blur : {0.0, 1.0}) {
      for (double md : {1.5 * r, 2.0 * r}) {
        for (double dpv : {1.0, 1.5, 2.0}) {
          for (double p1 : {50.0, 100.0, 150.0, 200.0}) {
            for (double p2 : {8.0, 10.0, 12.0, 15.0, 18.0, 22.0, 27.0, 33.0, 40.0}) {
              HoughParams h = base;
              h.blur_sigma = blur;
              h.min_dist = md;
              h.dp = dpv;
              h.param1 = p1;
              h.param2 = p2;
              grid.push_back(h);
            }
          }
          for (double p1 : {100.0, 200.0, 300.0}) {
            for (double p2 : {0.5, 0.6, 0.7, 0.8, 0.9}) {
              HoughParams h = base;
              h.method = cv::HOUGH_GRADIENT_ALT;
              h.blur_sigma = blur;
              h.min_dist = md;
              h.dp = dpv;
              h.param1 = p1;
              h.param2 = p2;
              grid.push_back(h);
            }
          }
        }
      }
    }
    // Recall and precision of every combination (they do not depend on the machine's load),
    // then the time of those tied best: the least of five timed passes over the frames each (one
    // pass, on a loaded machine, could crown a slower combination).
    std::vector<Score> scores(grid.size());
    cv::Mat scratch;
    for (std::size_t g = 0; g < grid.size(); ++g) {
      for (const SimFrame& f : fs) {
        scores[g].add(f, hough(f.image, grid[g], scratch));
      }
    }
    Tuned best;
    best.candidates = static_cast<int>(grid.size());
    double best_r = -1.0;
    double best_p = -1.0;
    for (const Score& s : scores) {
      if (s.recall() > best_r + 1e-9 ||
          (std::abs(s.recall() - best_r) <= 1e-9 && s.precision() > best_p + 1e-9)) {
        best_r = s.recall();
        best_p = s.precision();
      }
    }
    double best_time = 1e18;
    for (std::size_t g = 0; g < grid.size(); ++g) {
      if (std::abs(scores[g].recall() - best_r) > 1e-9 ||
          std::abs(scores[g].precision() - best_p) > 1e-9) {
        continue;
      }
      double time = 1e18;
      for (int rep = 0; rep < 5; ++rep) {
        const auto t0 = cv::getTickCount();
        for (const SimFrame& f : fs) {
          benchmark::DoNotOptimize(hough(f.image, grid[g], scratch));
        }
        time = std::min(time, static_cast<double>(cv::getTickCount() - t0));
      }
      if (time < best_time) {
        best_time = time;
        best.params = grid[g];
        best.score = scores[g];
      }
    }
    return best;
  }();
  return t;
}

void BM_DetectSpheresFullFrame(benchmark::State& state) {
  const auto& fs = frames();
  const SphereDetectorParams p = detectorParams(fs.front().r_px);
  std::size_t i = 0;
  for (auto _ : state) {
    auto d = detectSpheres(fs[i++ % fs.size()].image, p);
    benchmark::DoNotOptimize(d);
  }
  Score s;
  for (const SimFrame& f : fs) {
    s.add(f, ours(f.image, p));
  }
  state.counters["recall"] = s.recall();
  state.counters["precision"] = s.precision();
  state.counters["center_rmse_px"] = s.rmse();
  state.counters["scored_spheres"] = s.scored;
  state.counters["radius_px"] = fs.front().r_px;
}
BENCHMARK(BM_DetectSpheresFullFrame)->Unit(benchmark::kMillisecond);

void BM_HoughCirclesTuned(benchmark::State& state) {
  const auto& fs = frames();
  const Tuned& t = tunedHough();
  cv::Mat scratch;
  std::size_t i = 0;
  for (auto _ : state) {
    auto c = hough(fs[i++ % fs.size()].image, t.params, scratch);
    benchmark::DoNotOptimize(c.data());
  }
  state.counters["recall"] = t.score.recall();
  state.counters["precision"] = t.score.precision();
  state.counters["center_rmse_px"] = t.score.rmse();
  state.counters["scored_spheres"] = t.score.scored;
  state.counters["grid_size"] = t.candidates;
  state.SetLabel(t.params.text());
}
BENCHMARK(BM_HoughCirclesTuned)->Unit(benchmark::kMillisecond);

// ---- cost as the work grows
// ----------------------------------------------------------------------

const SimFrame& crowd(int n) {
  static std::vector<std::pair<int, std::unique_ptr<SimFrame>>> cache;
  for (const auto& [k, f] : cache) {
    if (k == n) {
      return *f;
    }
  }
  cv::setNumThreads(1);
  cache.emplace_back(n, std::make_unique<SimFrame>(crowdFrame(n, 7 + static_cast<unsigned>(n))));
  return *cache.back().second;
}

void BM_DetectSpheresCrowd(benchmark::State& state) {
  const SimFrame& f = crowd(static_cast<int>(state.range(0)));
  const SphereDetectorParams p = detectorParams(f.r_px);
  for (auto _ : state) {
    auto d = detectSpheres(f.image, p);
    benchmark::DoNotOptimize(d);
  }
  Score s;
  s.add(f, ours(f.image, p));
  state.counters["spheres"] = static_cast<double>(f.truth.size());
  state.counters["recall"] = s.recall();
  state.counters["precision"] = s.precision();
  state.counters["us_per_sphere"] =
      benchmark::Counter(static_cast<double>(f.truth.size()) * state.iterations(),
                         benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}
BENCHMARK(BM_DetectSpheresCrowd)->Arg(10)->Arg(100)->Arg(500)->Unit(benchmark::kMillisecond);

/// One tracking step of every sphere (ROI detection per track) after a full-frame acquisition.
void BM_TrackSpheresCrowd(benchmark::State& state) {
  const SimFrame& f = crowd(static_cast<int>(state.range(0)));
  SphereTracker tracker(detectorParams(f.r_px), TrackerConfig{});
  (void)tracker.step(f.image, 1.0 / 30.0, Eigen::Vector3d::Zero());
  const auto n = static_cast<std::int64_t>(tracker.tracks().size());
  int scans = 0;
  for (auto _ : state) {
    auto t = tracker.step(f.image, 1.0 / 30.0, Eigen::Vector3d::Zero());
    scans += tracker.fullFrameScans();
    benchmark::DoNotOptimize(t);
  }
  state.SetItemsProcessed(state.iterations() * n);
  state.counters["tracks"] = static_cast<double>(n);
  state.counters["full_scans"] = scans;
  state.counters["us_per_feature"] =
      benchmark::Counter(static_cast<double>(n) * static_cast<double>(state.iterations()),
                         benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}
BENCHMARK(BM_TrackSpheresCrowd)->Arg(10)->Arg(100)->Arg(500)->Unit(benchmark::kMicrosecond);

// ---- probe, template, focus on a synthetic frame ---------------------------------------------

struct Scene {
  cv::Mat image;
  std::vector<SynthSphere> truth;
};

const Scene& scene() {
  static const Scene s = [] {
    cv::setNumThreads(1);
    SynthCanvas c(1024, 768);
    Scene out;
    out.truth = umanip::vision::testing::clutteredScene(c, 20, 10.0, 42);
    c.probe(900.3, 600.6, 0.25, 16.0, 300.0, 0.0);
    out.image = c.finish(0.8, 2.0, 7);
    return out;
  }();
  return s;
}

void BM_ProbeTipTopRoi(benchmark::State& state) {
  const cv::Mat& img = scene().image;
  ProbeTopParams p;
  p.axis_angle_rad = 0.25;
  p.min_width_px = 10;
  p.max_width_px = 24;
  const cv::Rect roi(840, 540, 100, 100);
  for (auto _ : state) {
    auto tip = detectProbeTipTop(img, p, roi);
    benchmark::DoNotOptimize(tip);
  }
}
BENCHMARK(BM_ProbeTipTopRoi)->Unit(benchmark::kMicrosecond);

void BM_ProbeTipTopFullFrame(benchmark::State& state) {
  const cv::Mat& img = scene().image;
  ProbeTopParams p;
  p.axis_angle_rad = 0.25;
  p.min_width_px = 10;
  p.max_width_px = 24;
  for (auto _ : state) {
    auto tip = detectProbeTipTop(img, p);
    benchmark::DoNotOptimize(tip);
  }
}
BENCHMARK(BM_ProbeTipTopFullFrame)->Unit(benchmark::kMillisecond);

void BM_SideTemplateMatch(benchmark::State& state) {
  const cv::Mat& img = scene().image;
  auto tmpl = makeProbeTemplate(img, cv::Rect(850, 570, 60, 50), 900.3, 600.6);
  const cv::Rect search(800, 520, 160, 140);
  for (auto _ : state) {
    auto m = matchProbeTemplate(img, *tmpl, search);
    benchmark::DoNotOptimize(m);
  }
}
BENCHMARK(BM_SideTemplateMatch)->Unit(benchmark::kMicrosecond);

void BM_Focus(benchmark::State& state) {
  const cv::Mat& img = scene().image;
  const auto m = static_cast<FocusMeasure>(state.range(0));
  const cv::Rect roi(400, 300, 200, 200);
  for (auto _ : state) {
    auto v = focusMeasure(img, m, roi);
    benchmark::DoNotOptimize(v);
  }
  state.SetLabel(m == FocusMeasure::Tenengrad           ? "tenengrad"
                 : m == FocusMeasure::EnergyOfLaplacian ? "energy_of_laplacian"
                                                        : "normalized_variance");
}
BENCHMARK(BM_Focus)->Arg(0)->Arg(1)->Arg(2)->Unit(benchmark::kMicrosecond);

}  // namespace

BENCHMARK_MAIN();
