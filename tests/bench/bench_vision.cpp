// SPDX-License-Identifier: GPL-3.0-or-later
// Vision benchmarks (issue 4) on 1024x768 synthetic frames with 20 spheres, touching pairs and
// dust, one thread: full-frame sphere detection against OpenCV's full-frame HoughCircles as the
// baseline (same program, same frame; both report their centre RMSE as a counter), ROI tracking
// per feature, probe tip detection, each focus measure. Run with --benchmark_format=json.
#include <cmath>
#include <vector>

#include <benchmark/benchmark.h>
#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>

#include "core/vision/Focus.h"
#include "core/vision/Probe.h"
#include "core/vision/Spheres.h"
#include "core/vision/Tracking.h"
#include "tests/unit/vision/SyntheticScene.h"

namespace {

using namespace umanip::vision;  // NOLINT
using umanip::vision::testing::SynthCanvas;
using umanip::vision::testing::SynthSphere;

constexpr double kRadiusPx = 10.0;

struct Scene {
  cv::Mat image;
  std::vector<SynthSphere> truth;
};

const Scene& scene() {
  static const Scene s = [] {
    cv::setNumThreads(1);
    SynthCanvas c(1024, 768);
    Scene out;
    out.truth = umanip::vision::testing::clutteredScene(c, 20, kRadiusPx, 42);
    c.probe(900.3, 600.6, 0.25, 16.0, 300.0, 0.0);
    out.image = c.finish(0.8, 2.0, 7);
    return out;
  }();
  return s;
}

template <typename Centres>
double rmse(const Centres& found) {
  double se = 0.0;
  int n = 0;
  for (const auto& t : scene().truth) {
    double bd = 1e9;
    for (const auto& f : found) {
      bd = std::min(bd, std::hypot(f.x - t.u_px, f.y - t.v_px));
    }
    if (bd < kRadiusPx / 2) {
      se += bd * bd;
      ++n;
    }
  }
  return n > 0 ? std::sqrt(se / n) : 1e9;
}

SphereDetectorParams params() {
  SphereDetectorParams p;
  p.expected_radius_px = kRadiusPx;
  return p;
}

void BM_DetectSpheresFullFrame(benchmark::State& state) {
  const cv::Mat& img = scene().image;
  const SphereDetectorParams p = params();
  std::size_t found = 0;
  std::vector<cv::Point2d> centres;
  for (auto _ : state) {
    auto d = detectSpheres(img, p);
    found = d ? d->spheres.size() : 0;
    if (d && centres.empty()) {
      for (const auto& s : d->spheres) {
        centres.emplace_back(s.u_px, s.v_px);
      }
    }
    benchmark::DoNotOptimize(found);
  }
  state.counters["spheres"] = static_cast<double>(found);
  state.counters["truth"] = static_cast<double>(scene().truth.size());
  state.counters["center_rmse_px"] = rmse(centres);
}
BENCHMARK(BM_DetectSpheresFullFrame)->Unit(benchmark::kMillisecond);

// Baseline: what the thesis says is too slow (Hough on the entire frame with a minimum distance).
void BM_HoughCirclesFullFrame(benchmark::State& state) {
  const cv::Mat& img = scene().image;
  std::vector<cv::Vec3f> circles;
  for (auto _ : state) {
    cv::Mat sm;
    cv::GaussianBlur(img, sm, cv::Size(5, 5), 1.0);
    cv::HoughCircles(sm, circles, cv::HOUGH_GRADIENT, 1.0, 2.0 * kRadiusPx, 100, 15,
                     static_cast<int>(kRadiusPx - 3), static_cast<int>(kRadiusPx + 3));
    benchmark::DoNotOptimize(circles.data());
  }
  std::vector<cv::Point2d> centres;
  for (const auto& c : circles) {
    centres.emplace_back(c[0], c[1]);
  }
  state.counters["spheres"] = static_cast<double>(circles.size());
  state.counters["center_rmse_px"] = rmse(centres);
}
BENCHMARK(BM_HoughCirclesFullFrame)->Unit(benchmark::kMillisecond);

// Steady-state tracking of all spheres: one step per iteration (ROI detection per track);
// the reported time per item is the cost per feature.
void BM_TrackSpheresRoiPerFeature(benchmark::State& state) {
  const cv::Mat& img = scene().image;
  TrackerConfig tc;
  SphereTracker tracker(params(), tc);
  (void)tracker.step(img, 1.0 / 30.0, Eigen::Vector3d::Zero());  // full-frame acquisition
  const auto n = static_cast<std::int64_t>(tracker.tracks().size());
  int scans = 0;
  for (auto _ : state) {
    auto t = tracker.step(img, 1.0 / 30.0, Eigen::Vector3d::Zero());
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
BENCHMARK(BM_TrackSpheresRoiPerFeature)->Unit(benchmark::kMicrosecond);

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
