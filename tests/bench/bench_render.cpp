// SPDX-License-Identifier: GPL-3.0-or-later
// Rendering cost of the simulator (issue 3: a 1024x768 frame in a few milliseconds, so three
// cameras at 30 fps cost a fraction of one core), and the cost of simulated time in lockstep.
#include <memory>

#include <benchmark/benchmark.h>

#include "devices/sim/SimWorld.h"

namespace {

using umanip::ManualClock;
using umanip::sim::makeSimWorkstation;

std::shared_ptr<umanip::sim::SimWorld> defaultWorld(const nlohmann::json& sim = {}) {
  auto clock = std::make_shared<ManualClock>();
  auto ws = makeSimWorkstation({{"sim", sim.is_null() ? nlohmann::json::object() : sim}}, 1, clock);
  return ws ? ws->world : nullptr;
}

void renderCamera(benchmark::State& state, const char* camera, bool noise,
                  const nlohmann::json& sim = {}) {
  auto world = defaultWorld(sim);
  if (!world) {
    state.SkipWithError("makeSimWorkstation failed");
    return;
  }
  for (auto _ : state) {
    cv::Mat m = world->renderNow(camera, noise);
    benchmark::DoNotOptimize(m.data);
  }
  auto t = world->cameraTruth(camera);
  state.counters["px"] = t.width * t.height;
}

void BM_RenderFine(benchmark::State& s) {
  renderCamera(s, "fine", true);
}
void BM_RenderFineNoNoise(benchmark::State& s) {
  renderCamera(s, "fine", false);
}
void BM_RenderCoarse(benchmark::State& s) {
  renderCamera(s, "coarse", true);
}
void BM_RenderSide(benchmark::State& s) {
  renderCamera(s, "side", true);
}
void BM_RenderFineDefocused(benchmark::State& s) {
  renderCamera(s, "fine", true, {{"zoom_focus", {{"focus_um", 400.0}}}});
}
void BM_RenderFineEmbryoZoom075(benchmark::State& s) {
  renderCamera(s, "fine", true,
               {{"zoom_focus", {{"zoom", 0.75}, {"focus_um", 700.0}}},
                {"scene", {{"embryo", {{"enabled", true}, {"x_um", 0.0}, {"y_um", 0.0}}}}}});
}
void BM_RenderFineCalibrationGrid(benchmark::State& s) {
  renderCamera(s, "fine", true, {{"scene", {{"calibration_glass", "circles"}}}});
}

/// One simulated second in lockstep at a 30 Hz tick: physics at 1 kHz, 3 cameras at 30 fps.
void BM_SimulatedSecond(benchmark::State& state) {
  auto clock = std::make_shared<ManualClock>();
  auto ws = makeSimWorkstation(nlohmann::json::object(), 1, clock);
  if (!ws) {
    state.SkipWithError("makeSimWorkstation failed");
    return;
  }
  for (auto _ : state) {
    for (int i = 0; i < 30; ++i) {
      (void)clock->advanceSeconds(1.0 / 30.0);
      (void)ws->devices.advanceTo(clock->now());
      for (auto& [name, c] : ws->devices.cameras) {
        (void)name;
        benchmark::DoNotOptimize(c->latestFrame());
      }
    }
  }
}

}  // namespace

BENCHMARK(BM_RenderFine)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_RenderFineNoNoise)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_RenderCoarse)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_RenderSide)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_RenderFineDefocused)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_RenderFineEmbryoZoom075)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_RenderFineCalibrationGrid)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_SimulatedSecond)->Unit(benchmark::kMillisecond);
BENCHMARK_MAIN();
