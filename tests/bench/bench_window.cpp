// SPDX-License-Identifier: GPL-3.0-or-later
// The operator window on the simulated workstation (issue 15, "a window that keeps up"):
//   BM_ViewPaint/<camera>/<zoom>: the wall time of one repaint of a camera view (the frame through
//     the display contrast, the overlays, the cursor and the scale bar), at zoom 1 and 4, the
//     engine stepped in lockstep between paints so each paint shows a new frame.
//   BM_EngineJitter/<window>: the engine's real-time thread servoing a circle for 20 s, with the
//     window closed (0) or open (1) on the same process and its event loop running (the bridge
//     polling at 30 Hz, every view repainting each new frame); counters: period jitter (RMS and
//     max, ms), overruns, the worst tick (ms).
// Runs on the offscreen platform unless QT_QPA_PLATFORM says otherwise.
#include <chrono>

#include <benchmark/benchmark.h>

#include <QApplication>
#include <QElapsedTimer>
#include <QStandardPaths>

#include "app/DefaultConfig.h"
#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"
#include "ui/CameraWidget.h"
#include "ui/EngineBridge.h"
#include "ui/MainWindow.h"

namespace umanip {
namespace {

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

StartTaskCommand circle(SimBench& r, double duration_s) {
  auto t = r.session->tasks().make(
      "trajectory",
      {{"path", "circle"}, {"size_px", 40.0}, {"period_s", 8.0}, {"duration_s", duration_s}});
  return StartTaskCommand{t ? *t : nullptr};
}

MainWindow::SessionInfo info(SimBench& rig) {
  return {QStringLiteral("bench"), true, QString(), describeStages(rig.session->devices())};
}

const char* const kCameras[] = {"fine", "coarse", "side"};

void BM_ViewPaint(benchmark::State& state) {
  auto rig = makeRig();
  if (!rig) {
    state.SkipWithError("rig could not be built");
    return;
  }
  EngineBridge bridge(rig->engine(), rig->session->tasks());
  MainWindow window(info(*rig), &bridge);
  window.resize(1400, 900);
  window.show();
  rig->engine().pushCommand(circle(*rig, 1e6));
  CameraWidget* view = window.view(QString::fromLatin1(kCameras[state.range(0)]));
  const double zoom = static_cast<double>(state.range(1));
  (void)rig->engine().runTicks(2);
  bridge.poll();
  QApplication::processEvents();
  view->zoomAt(QPointF(view->width() / 2.0, view->height() / 2.0), zoom);
  double paint_s = 0.0;
  std::int64_t n = 0;
  for (auto _ : state) {
    state.PauseTiming();
    (void)rig->engine().runTicks(1);
    bridge.poll();  // the window takes the new snapshot (contrast, overlays)
    state.ResumeTiming();
    QElapsedTimer t;
    t.start();
    view->repaint();  // synchronous paintEvent
    paint_s += t.nsecsElapsed() * 1e-9;
    ++n;
  }
  state.counters["paint_ms"] = n ? 1e3 * paint_s / double(n) : 0.0;
  state.counters["widget_w"] = view->width();
  state.counters["widget_h"] = view->height();
}
BENCHMARK(BM_ViewPaint)
    ->ArgsProduct({{0, 1, 2}, {1, 4}})
    ->ArgNames({"camera", "zoom"})
    ->Unit(benchmark::kMillisecond);

void BM_EngineJitter(benchmark::State& state) {
  const bool with_window = state.range(0) != 0;
  for (auto _ : state) {
    auto rig = makeRig();
    if (!rig) {
      state.SkipWithError("rig could not be built");
      return;
    }
    EngineBridge bridge(rig->engine(), rig->session->tasks());
    std::unique_ptr<MainWindow> window;
    if (with_window) {
      window = std::make_unique<MainWindow>(info(*rig), &bridge);
      window->resize(1400, 900);
      window->show();
    }
    rig->engine().pushCommand(circle(*rig, 1e6));
    const std::uint64_t first = rig->engine().latestSnapshot()->timing.ticks;
    if (Status s = rig->engine().start(); !s) {
      state.SkipWithError(s.toString().c_str());
      return;
    }
    // The GUI thread runs its event loop (the bridge's timer, the repaints) for 20 s of wall time.
    QElapsedTimer wall;
    wall.start();
    while (wall.elapsed() < 20000) {
      QApplication::processEvents(QEventLoop::AllEvents, 5);
    }
    rig->engine().stop();
    const TickTiming t = rig->engine().latestSnapshot()->timing;
    state.counters["jitter_rms_ms"] = 1e3 * t.jitter_rms_s;
    state.counters["jitter_max_ms"] = 1e3 * t.jitter_max_s;
    state.counters["overruns"] = double(t.overruns);
    state.counters["worst_tick_ms"] = 1e3 * t.max_tick_duration_s;
    state.counters["ticks"] = double(t.ticks - first);
    window.reset();
  }
}
BENCHMARK(BM_EngineJitter)
    ->Arg(0)
    ->Arg(1)
    ->ArgNames({"window"})
    ->Iterations(1)
    ->Unit(benchmark::kSecond)
    ->UseRealTime();

}  // namespace
}  // namespace umanip

int main(int argc, char** argv) {
  if (qEnvironmentVariableIsEmpty("QT_QPA_PLATFORM")) {
    qputenv("QT_QPA_PLATFORM", "offscreen");
  }
  QApplication app(argc, argv);
  QStandardPaths::setTestModeEnabled(true);  // the user's window layout is not touched
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) {
    return 1;
  }
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
