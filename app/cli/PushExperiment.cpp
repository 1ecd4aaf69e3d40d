// SPDX-License-Identifier: GPL-3.0-or-later
// The scene, in the fine image around the probe tip (placed by the servo rig, which also gives
// the image-to-stage Jacobian): the sphere to push ahead of the tip, the target `distance_um`
// away across the probe's axis (so the probe's body never hides the sphere), an obstacle sphere
// half-way (unless obstacle=false) and a bystander beside the target. The metrics come from the
// simulator's truth: final_error_um (sphere centre to target, in the sample plane), max_force_uN
// (the true probe force), collisions (other spheres moved by more than 1 um), time_s (the task).
#include "app/cli/PushExperiment.h"

#include <cmath>

#include "app/cli/ServoExperiments.h"
#include "core/engine/PushTask.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

namespace {

Eigen::Vector2d toVec(const sim::ImagePoint& p) {
  return {p.u_px, p.v_px};
}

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
  ServoRigOptions opt;
  opt.zoom = zoom;
  opt.run = ctx.run;
  auto rig = makeServoRig(ctx.config, ctx.seed, opt);
  if (!rig) {
    return rig.error();
  }
  ServoRig& r = **rig;
  sim::SimWorld& world = *r.sim.world;
  const double diameter = 70.0;
  const double z_c = 0.5 * diameter;  // sphere centres, resting on the glass
  // Image <-> sample plane at the spheres' centre height (the projection is affine there).
  auto p0 = world.projectUnbounded("fine", {0, 0, z_c});
  auto px = world.projectUnbounded("fine", {100, 0, z_c});
  auto py = world.projectUnbounded("fine", {0, 100, z_c});
  auto tip = r.truthTipPx();
  if (!p0 || !px || !py || !tip) {
    return makeError(ErrorCode::Internal, "push: the fine camera does not project");
  }
  Eigen::Matrix2d a;
  a.col(0) = (toVec(*px) - toVec(*p0)) / 100.0;
  a.col(1) = (toVec(*py) - toVec(*p0)) / 100.0;
  const auto toWorld = [&](const Eigen::Vector2d& q) -> Eigen::Vector2d {
    return a.inverse() * (q - toVec(*p0));
  };
  const auto toImage = [&](const Eigen::Vector2d& w) -> Eigen::Vector2d {
    return toVec(*p0) + a * w;
  };
  // Ahead of the tip along its axis (image), and across it.
  const Eigen::Vector2d ahead(std::cos(r.tip_params.axis_angle_rad),
                              std::sin(r.tip_params.axis_angle_rad));
  const Eigen::Vector2d across(-ahead.y(), ahead.x());
  const Eigen::Vector2d tip_w = toWorld({tip->u_px, tip->v_px});
  const Eigen::Vector2d ahead_w =
      (toWorld(Eigen::Vector2d(tip->u_px, tip->v_px) + ahead) - tip_w).normalized();
  const Eigen::Vector2d across_w =
      (toWorld(Eigen::Vector2d(tip->u_px, tip->v_px) + across) - tip_w).normalized();
  const Eigen::Vector2d sphere_w = tip_w + 150.0 * ahead_w - 0.5 * distance_um * across_w;
  const Eigen::Vector2d target_w = sphere_w + distance_um * across_w;
  std::vector<sim::SphereSpec> specs{{sphere_w.x(), sphere_w.y(), diameter}};
  if (obstacle) {
    const Eigen::Vector2d o = sphere_w + 0.5 * distance_um * across_w;
    specs.push_back({o.x(), o.y(), diameter});
  }
  const Eigen::Vector2d bystander = target_w + 110.0 * ahead_w;
  specs.push_back({bystander.x(), bystander.y(), diameter});
  for (const auto& s : specs) {
    const Eigen::Vector2d q = toImage({s.x_um, s.y_um});
    const double margin = diameter / r.um_per_px;
    if (q.x() < margin || q.y() < margin || q.x() > r.width_px - margin ||
        q.y() > r.height_px - margin) {
      return makeError(ErrorCode::InvalidArgument,
                       "push: distance_um=" + std::to_string(distance_um) +
                           " puts a sphere outside the fine view at zoom=" + std::to_string(zoom));
    }
  }
  world.clearDust();
  world.setSpheres(specs);
  const std::vector<sim::SphereTruth> before = world.spheres();
  // Frames exposed before the scene changed are still in flight.
  if (Status s = r.engine->runTicks(5); !s) {
    return s;
  }

  PushTaskConfig pc;
  const Eigen::Vector2d sphere_px = toImage(sphere_w), target_px = toImage(target_w);
  pc.sphere_px = {sphere_px.x(), sphere_px.y()};
  pc.target_px = {target_px.x(), target_px.y()};
  pc.sphere_diameter_um = diameter;
  pc.planner.probe_radius_um = simNumber(ctx.config, "probe", "contact_radius_um", 3.0);
  pc.tolerance_um = tolerance_um;
  pc.force_limit_uN = ctx.params.number("force_limit_uN");
  pc.push_v_um_s = ctx.params.number("push_v_um_s");
  auto task = PushTask::create(pc);
  if (!task) {
    return task.error();
  }
  r.engine->pushCommand(StartTaskCommand{*task});
  const double t0 = r.engine->latestSnapshot()->t_s;
  double max_force = 0.0;
  double t_end = t0;
  TaskState state;
  const auto max_ticks = static_cast<std::size_t>(pc.timeout_s / r.engine->periodS()) + 30;
  for (std::size_t i = 0; i < max_ticks; ++i) {
    if (Status s = r.engine->runTicks(1); !s) {
      return s;
    }
    auto snap = r.engine->latestSnapshot();
    if (Status s = safetyStatus(*snap); !s) {
      return s;
    }
    max_force = std::max(max_force, std::abs(world.contact().probe_force_uN));
    state = snap->task;
    t_end = snap->t_s;
    if (i > 0 && state.phase != TaskPhase::Running) {
      break;
    }
    ctx.progress(state.progress, state.message);
  }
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
  // A push that failed (sphere lost, force limit, no path) is a result, not a crash: reported
  // with the task's reason, and not passed.
  if (state.phase != TaskPhase::Succeeded) {
    out.metrics["task_failure"] = std::string(taskPhaseName(state.phase)) + ": " + state.message;
  }
  out.ground_truth = {{"target_um", {target_w.x(), target_w.y()}},
                      {"spheres", truth_spheres},
                      {"um_per_px", r.um_per_px}};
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
      {"push_v_um_s", ParamType::Number, 20.0, 1.0, 200.0, {}, "um/s", "pushing speed"}};
  e.run = runPush;
  (void)registry.add(std::move(e));
}

}  // namespace umanip
