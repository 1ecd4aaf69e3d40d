// SPDX-License-Identifier: GPL-3.0-or-later
// The engine on the simulated workstation (issue 5): one tick with three cameras streaming
// (perception: the probe-tip tracker on the fine view; control: the predictive servo law) and the
// loop's timing over one minute of simulated time in real time (the GUI's mode).
//   BM_EngineTick: wall time of runTicks(1) in lockstep, including the simulator's rendering of
//     the three cameras; the counter engine_tick_us is the engine's own work per tick (perception,
//     task, safety, actuation, snapshot), read from the snapshot's tick timing.
//   BM_LoopJitterOneMinute: the real-time thread paced at the frame rate for 60 s of simulated
//     time; counters: period jitter (RMS and max, ms), overruns, worst tick (ms).
#include <chrono>
#include <thread>

#include <benchmark/benchmark.h>

#include "app/DefaultConfig.h"
#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"

namespace umanip {
namespace {

/// The servo experiments' bench at zoom 1: the tip at the view's centre, the session's Jacobian
/// measured by its bootstrap.
std::unique_ptr<SimBench> makeRig() {
  SimBenchOptions o;
  o.zoom = 1.0;
  o.scene = probeAtViewCentre(1.0, 30.0, false);
  auto b = openSimBench(nlohmann::json::parse(kDefaultWorkstationConfigJson), 1, o);
  if (!b) {
    return nullptr;
  }
  auto r = std::make_unique<SimBench>(std::move(*b));
  if (!r->session->ensureJacobian("fine", "probe")) {
    return nullptr;
  }
  return r;
}

/// A circle around the start: the servo task runs for the whole benchmark.
StartTaskCommand circle(SimBench& r, double duration_s) {
  auto t = r.session->tasks().make(
      "trajectory",
      {{"path", "circle"}, {"size_px", 40.0}, {"period_s", 8.0}, {"duration_s", duration_s}});
  return StartTaskCommand{t ? *t : nullptr};
}

void BM_EngineTick(benchmark::State& state) {
  auto rig = makeRig();
  if (!rig) {
    state.SkipWithError("servo rig could not be built");
    return;
  }
  rig->engine().pushCommand(circle(*rig, 1e6));
  double engine_s = 0.0;
  std::int64_t n = 0;
  for (auto _ : state) {
    if (Status s = rig->engine().runTicks(1); !s) {
      state.SkipWithError(s.toString().c_str());
      return;
    }
    engine_s += rig->engine().latestSnapshot()->timing.last_tick_duration_s;
    ++n;
  }
  state.counters["engine_tick_us"] = n ? 1e6 * engine_s / double(n) : 0.0;
  state.counters["task_running"] =
      rig->engine().latestSnapshot()->task.phase == TaskPhase::Running ? 1.0 : 0.0;
}
BENCHMARK(BM_EngineTick)->Unit(benchmark::kMillisecond);

void BM_LoopJitterOneMinute(benchmark::State& state) {
  for (auto _ : state) {
    auto rig = makeRig();
    if (!rig) {
      state.SkipWithError("servo rig could not be built");
      return;
    }
    rig->engine().pushCommand(circle(*rig, 1e6));
    const double minute_s = 60.0;
    const auto ticks = static_cast<std::uint64_t>(minute_s / rig->engine().periodS());
    const std::uint64_t first = rig->engine().latestSnapshot()->timing.ticks;
    if (Status s = rig->engine().start(); !s) {
      state.SkipWithError(s.toString().c_str());
      return;
    }
    // The engine thread paces itself; this thread only polls its snapshots (as the UI does).
    while (rig->engine().latestSnapshot()->timing.ticks - first < ticks) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    rig->engine().stop();
    const TickTiming t = rig->engine().latestSnapshot()->timing;
    state.counters["jitter_rms_ms"] = 1e3 * t.jitter_rms_s;
    state.counters["jitter_max_ms"] = 1e3 * t.jitter_max_s;
    state.counters["overruns"] = double(t.overruns);
    state.counters["worst_tick_ms"] = 1e3 * t.max_tick_duration_s;
    state.counters["ticks"] = double(t.ticks - first);
  }
}
BENCHMARK(BM_LoopJitterOneMinute)->Iterations(1)->Unit(benchmark::kSecond)->UseRealTime();

}  // namespace
}  // namespace umanip

BENCHMARK_MAIN();
