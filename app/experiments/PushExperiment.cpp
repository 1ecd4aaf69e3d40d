// SPDX-License-Identifier: GPL-3.0-or-later
// The scene, in the fine image around the probe tip (placed by the servo rig, which also gives
// the image-to-stage Jacobian): the sphere to push ahead of the tip, the target `distance_um`
// away across the probe's axis (so the probe's body never hides the sphere), an obstacle sphere
// half-way (unless obstacle=false) and a bystander beside the target. The metrics come from the
// simulator's truth: final_error_um (sphere centre to target, in the sample plane), max_force_uN
// (the true probe force), collisions (other spheres moved by more than 1 um), time_s (the task).
#include "app/experiments/PushExperiment.h"

#include <cmath>
#include <optional>
#include <string>

#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"
#include "core/tasks/PushTask.h"
#include "devices/api/Checks.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

namespace {

double simNumber(const nlohmann::json& config, const char* section, const char* key,
                 double fallback) {
  const auto& s = config.value("sim", nlohmann::json::object());
  if (s.contains(section) && s[section].contains(key) && s[section][key].is_number()) {
    return s[section][key].get<double>();
  }
  return fallback;
}

Expected<ExperimentOutcome> runPush(ExperimentContext& ctx) {
  const double zoom = ctx.params.number("zoom");
  const double distance_um = ctx.params.number("distance_um");
  const bool obstacle = ctx.params.flag("obstacle");
  const double tolerance_um = ctx.params.number("tolerance_um");
  const double diameter = 70.0;
  const double z_c = 0.5 * diameter;  // sphere centres, resting on the glass
  Eigen::Vector2d sphere_w, target_w;
  std::vector<sim::SphereSpec> specs;
  double um_per_px = 0.0;
  // The scene, set before the session opens: the probe tip at the view's centre in focus, the
  // sphere ahead of it, the target across, an obstacle half-way, a bystander; no dust.
  SimBenchOptions bo;
  bo.zoom = zoom;
  bo.run = ctx.run;
  bo.scene = [&](sim::SimWorld& w) -> Status {
    const sim::CameraTruth cam = w.cameraTruth("fine");
    um_per_px = cam.um_per_px;
    w.setSpheres({});
    w.clearDust();
    auto placed =
        placeProbeTipClear(w, {0.5 * (cam.width - 1), 0.5 * (cam.height - 1)}, 0.0, {}, zoom);
    if (!placed) {
      return placed.error();
    }
    auto angle = w.probeAxisImageAngle("fine");
    auto tip_px = w.probeTipApex("fine");
    if (!angle || !tip_px) {
      return makeError(ErrorCode::Internal, "push: the fine camera does not see the probe");
    }
    // Ahead of the tip along its axis (image), and across it, in the sample plane.
    const Eigen::Vector2d tip(tip_px->u_px, tip_px->v_px);
    const Eigen::Vector2d ahead(std::cos(*angle), std::sin(*angle));
    const Eigen::Vector2d across(-ahead.y(), ahead.x());
    auto toWorld = [&](const Eigen::Vector2d& q) -> Eigen::Vector2d {
      auto p = w.worldAtPixel("fine", q.x(), q.y(), z_c);
      return p ? Eigen::Vector2d(p->x(), p->y()) : Eigen::Vector2d(NAN, NAN);
    };
    const Eigen::Vector2d tip_w = toWorld(tip);
    const Eigen::Vector2d ahead_w = (toWorld(tip + ahead) - tip_w).normalized();
    const Eigen::Vector2d across_w = (toWorld(tip + across) - tip_w).normalized();
    sphere_w = tip_w + 150.0 * ahead_w - 0.5 * distance_um * across_w;
    target_w = sphere_w + distance_um * across_w;
    specs = {{sphere_w.x(), sphere_w.y(), diameter}};
    if (obstacle) {
      const Eigen::Vector2d o = sphere_w + 0.5 * distance_um * across_w;
      specs.push_back({o.x(), o.y(), diameter});
    }
    const Eigen::Vector2d bystander = target_w + 110.0 * ahead_w;
    specs.push_back({bystander.x(), bystander.y(), diameter});
    for (const auto& sp : specs) {
      auto q = w.projectUnbounded("fine", {sp.x_um, sp.y_um, z_c});
      const double margin = diameter / cam.um_per_px;
      if (!q || q->u_px < margin || q->v_px < margin || q->u_px > cam.width - margin ||
          q->v_px > cam.height - margin) {
        return makeError(ErrorCode::InvalidArgument,
                         "push: distance_um=" + formatNumber(distance_um) +
                             " puts a sphere outside the fine view at zoom=" + formatNumber(zoom));
      }
    }
    w.setSpheres(specs);
    return {};
  };
  auto bench = openSimBench(ctx.config, ctx.seed, bo);
  if (!bench) {
    return bench.error();
  }
  SimBench& bn = *bench;
  sim::SimWorld& world = *bn.world;
  const std::vector<sim::SphereTruth> before = world.spheres();
  if (auto j = bn.session->ensureJacobian("fine", "probe"); !j) {
    return j.error().withContext("push: the session's Jacobian");
  }
  auto sphere_px = world.projectUnbounded("fine", {sphere_w.x(), sphere_w.y(), z_c});
  auto target_px = world.projectUnbounded("fine", {target_w.x(), target_w.y(), z_c});
  if (!sphere_px || !target_px) {
    return makeError(ErrorCode::Internal, "push: the fine camera does not project");
  }
  nlohmann::json params = {
      {"sphere_u_px", sphere_px->u_px},
      {"sphere_v_px", sphere_px->v_px},
      {"target_u_px", target_px->u_px},
      {"target_v_px", target_px->v_px},
      {"sphere_diameter_um", diameter},
      {"probe_radius_um", simNumber(ctx.config, "probe", "contact_radius_um", 3.0)},
      {"tolerance_um", tolerance_um},
      {"force_limit_uN", ctx.params.number("force_limit_uN")},
      {"push_v_um_s", ctx.params.number("push_v_um_s")}};
  const double t0 = bn.engine().latestSnapshot()->t_s;
  double max_force = 0.0;
  // zoom_to > 0: the zoom is commanded zoom_at_s into the first push (the sphere in contact), and
  // the push must carry on through it (issue 14: the task follows the engine's Jacobian).
  const double zoom_to = ctx.params.number("zoom_to");
  const double zoom_at_s = ctx.params.number("zoom_at_s");
  std::optional<double> t_push0;
  std::optional<double> t_zoom;
  std::string zoom_during;
  RunToEndOptions ro;
  ro.on_tick = [&](const Snapshot& snap) -> Status {
    max_force = std::max(max_force, std::abs(world.contact().probe_force_uN));
    if (zoom_to > 0.0 && !t_zoom && snap.task.phase == TaskPhase::Running) {
      if (!t_push0 && snap.task.message.rfind("pushing", 0) == 0) {
        t_push0 = snap.t_s;
      }
      if (t_push0 && snap.t_s - *t_push0 >= zoom_at_s - 1e-9) {
        bn.engine().pushCommand(SetZoomCommand{zoom_to});
        t_zoom = snap.t_s;
        zoom_during = snap.task.message;
      }
    }
    return {};
  };
  ro.progress = [&ctx](double f, const std::string& m) { ctx.progress(f, m); };
  auto state_or = bn.session->run("push", params, ro);
  if (!state_or) {
    return state_or.error();
  }
  if (Status s = safetyStatus(*bn.engine().latestSnapshot()); !s) {
    return s;
  }
  const TaskState state = *state_or;
  const double t_end = bn.engine().latestSnapshot()->t_s;
  const std::vector<sim::SphereTruth> after = world.spheres();
  double final_error = std::nan("");
  int collisions = 0;
  nlohmann::json truth_spheres = nlohmann::json::array();
  for (const auto& b : before) {
    for (const auto& f : after) {
      if (f.id != b.id) {
        continue;
      }
      const double moved = std::hypot(f.x_um - b.x_um, f.y_um - b.y_um);
      if (b.id == before.front().id) {
        final_error = std::hypot(f.x_um - target_w.x(), f.y_um - target_w.y());
      } else if (moved > 1.0) {
        ++collisions;
      }
      truth_spheres.push_back(
          {{"id", b.id}, {"from_um", {b.x_um, b.y_um}}, {"to_um", {f.x_um, f.y_um}}});
    }
  }
  ExperimentOutcome out;
  out.metrics = {{"final_error_um", final_error},
                 {"max_force_uN", max_force},
                 {"collisions", collisions},
                 {"time_s", t_end - t0}};
  out.metrics["task"] = state.result;
  if (zoom_to > 0.0) {
    out.metrics["zoom_commanded_at_s"] = t_zoom ? *t_zoom - t0 : -1.0;
    out.metrics["zoom_commanded_during"] = zoom_during;
    out.metrics["zoom_end"] = world.zoomNow();
  }
  // A push that failed (sphere lost, force limit, no path) is a result, not a crash: reported
  // with the task's reason, and not passed.
  if (state.phase != TaskPhase::Succeeded) {
    out.metrics["task_failure"] = std::string(taskPhaseName(state.phase)) + ": " + state.message;
  }
  out.ground_truth = {{"target_um", {target_w.x(), target_w.y()}},
                      {"spheres", truth_spheres},
                      {"um_per_px", um_per_px}};
  out.passed =
      state.phase == TaskPhase::Succeeded && final_error <= 2.0 * tolerance_um && collisions == 0;
  return out;
}

}  // namespace

void registerPushExperiment(ExperimentRegistry& registry) {
  Experiment e;
  e.name = "push";
  e.summary = "push a microsphere round an obstacle to a target in the fine view (5.1.2)";
  e.params = {
      {"zoom", ParamType::Number, 2.0, 0.75, 11.25, {}, "", "total zoom of the fine camera"},
      {"distance_um", ParamType::Number, 300.0, 50.0, 2000.0, {}, "um", "sphere to target"},
      {"obstacle", ParamType::Bool, true, 0, 0, {}, "", "a sphere half-way on the push line"},
      {"tolerance_um", ParamType::Number, 1.0, 0.2, 20.0, {}, "um", "done within this"},
      {"force_limit_uN",
       ParamType::Number,
       400.0,
       1.0,
       1500.0,
       {},
       "uN",
       "stop above (below the supervisor's stop threshold)"},
      {"push_v_um_s", ParamType::Number, 20.0, 1.0, 200.0, {}, "um/s", "pushing speed"},
      {"zoom_to",
       ParamType::Number,
       0.0,
       0.0,
       11.25,
       {},
       "",
       "0: none; else the zoom commanded during the first push"},
      {"zoom_at_s", ParamType::Number, 1.0, 0.0, 60.0, {}, "s", "into the first push"}};
  e.run = runPush;
  (void)registry.add(std::move(e));
}

}  // namespace umanip
