// SPDX-License-Identifier: GPL-3.0-or-later
// The metrics come from the simulator's truth alone:
//  - placement_error_{mean,max}_um (and _px): each target to the nearest true sphere centre;
//  - placed: targets with a true sphere within hold_um (2 tolerances);
//  - collisions: two spheres coming into contact (centres closer than a diameter plus 0.5 um,
//    counted once per pair and onset; pairs touching at the start excluded), and the probe
//    touching a sphere that was already pushed to another target (the task's "target"
//    telemetry) or a sphere that ends at no target (a spare);
//  - max_force_uN: the true probe force; time_s simulated, from the task's start;
//  - the task's own record: pushes, repushes, path length, the time split.
#include "app/experiments/PatternExperiment.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <optional>
#include <random>
#include <set>

#include <Eigen/LU>

#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

double simProbeRadius(const nlohmann::json& config) {
  const auto& s = config.value("sim", nlohmann::json::object());
  if (s.contains("probe") && s["probe"].contains("contact_radius_um") &&
      s["probe"]["contact_radius_um"].is_number()) {
    return s["probe"]["contact_radius_um"].get<double>();
  }
  return 3.0;
}

}  // namespace

Expected<std::vector<Eigen::Vector2d>> patternOffsetsUm(const std::string& pattern,
                                                        double spacing_um) {
  std::vector<Eigen::Vector2d> out;
  const double s = spacing_um;
  if (pattern == "line3") {
    out = {{-s, 0.0}, {0.0, 0.0}, {s, 0.0}};
  } else if (pattern == "square4") {
    out = {{-s / 2, -s / 2}, {s / 2, -s / 2}, {s / 2, s / 2}, {-s / 2, s / 2}};
  } else if (pattern == "circle8") {
    const double r = s / (2.0 * std::sin(M_PI / 8.0));  // neighbours a chord of s apart
    for (int k = 0; k < 8; ++k) {
      out.push_back({r * std::cos(k * M_PI / 4.0), r * std::sin(k * M_PI / 4.0)});
    }
  } else if (pattern == "grid9") {
    for (int i = -1; i <= 1; ++i) {
      for (int j = -1; j <= 1; ++j) {
        out.push_back({i * s, j * s});
      }
    }
  } else {
    return makeError(ErrorCode::InvalidArgument,
                     "pattern='" + pattern + "' is not one of line3, square4, circle8, grid9");
  }
  return out;
}

Status setUpPatternScene(sim::SimWorld& w, const PatternSceneOptions& o, PatternScene& scene) {
  const double d = o.sphere_um;
  const double spacing = o.spacing_um > 0.0 ? o.spacing_um : 2.0 * d;
  auto offsets = patternOffsetsUm(o.pattern, spacing);
  if (!offsets) {
    return offsets.error();
  }
  const sim::CameraTruth cam = w.cameraTruth("fine");
  scene.um_per_px = cam.um_per_px;
  scene.z_c_um = 0.5 * d;
  w.setSpheres({});
  w.clearDust();
  auto placed =
      placeProbeTipClear(w, {0.5 * (cam.width - 1), 0.5 * (cam.height - 1)}, 0.0, {}, o.zoom);
  if (!placed) {
    return placed.error();
  }
  auto angle = w.probeAxisImageAngle("fine");
  auto tip_px = w.probeTipApex("fine");
  if (!angle || !tip_px) {
    return makeError(ErrorCode::Internal, "push-pattern: the fine camera does not see the probe");
  }
  const Eigen::Vector2d tip(tip_px->u_px, tip_px->v_px);
  const Eigen::Vector2d ahead(std::cos(*angle), std::sin(*angle));
  const Eigen::Vector2d across(-ahead.y(), ahead.x());
  auto toWorld = [&](const Eigen::Vector2d& q) -> Eigen::Vector2d {
    auto p = w.worldAtPixel("fine", q.x(), q.y(), scene.z_c_um);
    return p ? Eigen::Vector2d(p->x(), p->y()) : Eigen::Vector2d(NAN, NAN);
  };
  const Eigen::Vector2d tip_w = toWorld(tip);
  const Eigen::Vector2d ahead_w = (toWorld(tip + ahead) - tip_w).normalized();
  const Eigen::Vector2d across_w = (toWorld(tip + across) - tip_w).normalized();
  double radius = 0.0;
  for (const Eigen::Vector2d& q : *offsets) {
    radius = std::max(radius, q.norm());
  }
  // The pattern ahead of the tip, its nearest target three diameters from it.
  const Eigen::Vector2d centre = tip_w + (radius + 3.0 * d) * ahead_w;
  const auto inView = [&](const Eigen::Vector2d& p, double margin_um) {
    auto q = w.projectUnbounded("fine", {p.x(), p.y(), scene.z_c_um});
    const double m = margin_um / cam.um_per_px;
    return q && q->u_px >= m && q->v_px >= m && q->u_px <= cam.width - 1 - m &&
           q->v_px <= cam.height - 1 - m;
  };
  scene.targets_w.clear();
  scene.targets_px.clear();
  for (const Eigen::Vector2d& q : *offsets) {
    const Eigen::Vector2d t = centre + q.x() * ahead_w + q.y() * across_w;
    if (!inView(t, 2.0 * d)) {
      return makeError(ErrorCode::InvalidArgument, "push-pattern: pattern=" + o.pattern +
                                                       " with spacing " + formatNumber(spacing) +
                                                       " um does not fit the fine view at zoom " +
                                                       formatNumber(o.zoom));
    }
    auto px = w.projectUnbounded("fine", {t.x(), t.y(), scene.z_c_um});
    scene.targets_w.push_back(t);
    scene.targets_px.push_back({px->u_px, px->v_px});
  }
  // The spheres: uniform in a disc round the pattern (its radius plus 8 diameters), inside the
  // view, apart from each other, the targets and the probe (its body lies behind the tip).
  std::mt19937_64 rng(o.seed * 0x9E3779B97F4A7C15ULL + 17);
  std::uniform_real_distribution<double> uni(-1.0, 1.0);
  const double reach = radius + 8.0 * d;
  const std::size_t want =
      static_cast<std::size_t>(std::max(0, static_cast<int>(offsets->size()) + o.spares));
  std::vector<Eigen::Vector2d> spheres;
  // Draws from draw() until there are n spheres: each where where() says, apart from each other,
  // the targets and the probe (its body lies behind the tip).
  const auto scatter = [&](std::size_t n, const auto& draw, const auto& where) {
    for (int attempt = 0; attempt < 20000 && spheres.size() < n; ++attempt) {
      const Eigen::Vector2d p = draw();
      if (!where(p)) {
        continue;
      }
      const Eigen::Vector2d r = p - tip_w;
      bool ok = !(r.dot(ahead_w) < 2.0 * d && std::abs(r.dot(across_w)) < 3.0 * d);
      for (const Eigen::Vector2d& t : scene.targets_w) {
        ok = ok && (p - t).norm() >= 2.0 * d;
      }
      for (const Eigen::Vector2d& q : spheres) {
        ok = ok && (p - q).norm() >= 2.5 * d;
      }
      if (ok) {
        spheres.push_back(p);
      }
    }
  };
  scatter(
      want, [&] { return Eigen::Vector2d(centre + reach * Eigen::Vector2d(uni(rng), uni(rng))); },
      [&](const Eigen::Vector2d& p) { return (p - centre).norm() <= reach && inView(p, 2.0 * d); });
  if (spheres.size() < want) {
    return makeError(ErrorCode::InvalidArgument,
                     "push-pattern: room for only " + std::to_string(spheres.size()) + " of " +
                         std::to_string(want) + " spheres round the pattern at zoom " +
                         formatNumber(o.zoom));
  }
  if (o.outside > 0) {
    const sim::CameraTruth coarse = w.cameraTruth("coarse");
    const auto inCoarse = [&](const Eigen::Vector2d& p) {
      auto q = w.projectUnbounded("coarse", {p.x(), p.y(), scene.z_c_um});
      const double m = 2.0 * d / coarse.um_per_px;
      return q && q->u_px >= m && q->v_px >= m && q->u_px <= coarse.width - 1 - m &&
             q->v_px <= coarse.height - 1 - m;
    };
    // The coarse view's spheres seen from the fine view's centre: uniform in the coarse view's
    // extent, then kept when outside the fine view (and its edge) and clear of the probe's body.
    const double span = std::max(coarse.width, coarse.height) * coarse.um_per_px;
    const std::size_t all = want + static_cast<std::size_t>(o.outside);
    scatter(
        all,
        [&] { return Eigen::Vector2d(tip_w + 0.5 * span * Eigen::Vector2d(uni(rng), uni(rng))); },
        [&](const Eigen::Vector2d& p) { return inCoarse(p) && !inView(p, -d); });
    if (spheres.size() < all) {
      return makeError(ErrorCode::InvalidArgument,
                       "push-pattern: room for only " + std::to_string(spheres.size() - want) +
                           " of " + std::to_string(o.outside) +
                           " spheres outside the fine view in the coarse view");
    }
  }
  std::vector<sim::SphereSpec> specs;
  for (const Eigen::Vector2d& s : spheres) {
    specs.push_back({s.x(), s.y(), d});
  }
  w.setSpheres(specs);
  if (o.start_lift_um > 0.0) {
    if (Status s = w.placeProbeTipUm(w.probeTipUm() + Eigen::Vector3d(0.0, 0.0, o.start_lift_um));
        !s) {
      return s.withContext("push-pattern: lifting the probe");
    }
  }
  return {};
}

namespace {

/// The truth-side record of a run, updated every tick.
struct CollisionWatch {
  double diameter_um = 70.0;
  std::set<std::pair<int, int>> touching;  ///< sphere pairs in contact now
  std::map<int, int> pushed_to;            ///< sphere id -> the target it was pushed to
  std::set<int> touched;                   ///< every sphere the probe touched
  int collisions = 0;
  nlohmann::json log = nlohmann::json::array();

  void start(const std::vector<sim::SphereTruth>& s) {
    for (std::size_t i = 0; i < s.size(); ++i) {
      for (std::size_t j = i + 1; j < s.size(); ++j) {
        if (std::hypot(s[i].x_um - s[j].x_um, s[i].y_um - s[j].y_um) < diameter_um + 0.5) {
          touching.insert({s[i].id, s[j].id});
        }
      }
    }
  }
  void tick(double t_s, const std::vector<sim::SphereTruth>& s, const sim::ContactTruth& c,
            int target) {
    std::set<std::pair<int, int>> now;
    for (std::size_t i = 0; i < s.size(); ++i) {
      for (std::size_t j = i + 1; j < s.size(); ++j) {
        if (std::hypot(s[i].x_um - s[j].x_um, s[i].y_um - s[j].y_um) < diameter_um + 0.5) {
          now.insert({s[i].id, s[j].id});
          if (!touching.count({s[i].id, s[j].id})) {
            ++collisions;
            log.push_back({{"t_s", t_s}, {"spheres", {s[i].id, s[j].id}}});
          }
        }
      }
    }
    touching = std::move(now);
    if (c.sphere_id >= 0) {
      touched.insert(c.sphere_id);
      if (target >= 0) {
        auto it = pushed_to.find(c.sphere_id);
        if (it == pushed_to.end()) {
          pushed_to[c.sphere_id] = target;
        } else if (it->second != target) {
          ++collisions;
          log.push_back({{"t_s", t_s}, {"probe_touched", c.sphere_id}, {"placed_at", it->second}});
          it->second = target;
        }
      }
    }
  }
};

Expected<ExperimentOutcome> runPattern(ExperimentContext& ctx) {
  PatternSceneOptions so;
  so.pattern = ctx.params.text("pattern");
  so.sphere_um = ctx.params.number("sphere_um");
  so.spacing_um = ctx.params.number("spacing_um");
  so.spares = static_cast<int>(ctx.params.integer("spares"));
  so.zoom = ctx.params.number("zoom");
  so.seed = ctx.seed;
  so.outside = static_cast<int>(ctx.params.integer("outside"));
  const bool coarse = ctx.params.flag("coarse") && ctx.params.flag("explore");
  const double tolerance_um = ctx.params.number("tolerance_um");
  const bool z_from_side = ctx.params.text("height") == "side";
  if (z_from_side) {
    // Where an operator leaves the probe: above the spheres, by 20 to 80 um (seeded).
    std::mt19937_64 rng(ctx.seed * 0xD1B54A32D192ED03ULL + 5);
    so.start_lift_um =
        0.5 * so.sphere_um + 20.0 + 60.0 * std::uniform_real_distribution<double>(0.0, 1.0)(rng);
  }
  PatternScene scene;
  SimBenchOptions bo;
  bo.zoom = so.zoom;
  bo.run = ctx.run;
  bo.only_tick_camera = true;  // the task sees the fine view (and the side view for the height)
  if (z_from_side) {
    bo.also_streaming.push_back("side");
  }
  if (coarse) {
    bo.also_streaming.push_back("coarse");
  }
  bo.scene = [&](sim::SimWorld& w) { return setUpPatternScene(w, so, scene); };
  auto bench = openSimBench(ctx.config, ctx.seed, bo);
  if (!bench) {
    return bench.error();
  }
  SimBench& bn = *bench;
  sim::SimWorld& world = *bn.world;
  // The task anchors its mapping on the session's calibrated Jacobian (what the operator's window
  // has); tolerance_px goes through it there.
  if (auto jac = bn.session->ensureJacobian("fine", "probe"); !jac) {
    return jac.error().withContext("push-pattern: the session's Jacobian");
  }
  // The coarse view's, for its part of the exploration's map: calibrated as an operator does it,
  // by the probe's virtual pattern (4 x 4, one layer, over the spheres' tops), before the clock
  // starts.
  if (coarse) {
    auto cal = bn.session->run("calibrate", {{"camera", "coarse"}, {"grid", 4}, {"heldout", 2}});
    if (!cal) {
      return cal.error().withContext("push-pattern: calibrating the coarse view");
    }
    if (cal->phase != TaskPhase::Succeeded) {
      return makeError(ErrorCode::Internal,
                       "push-pattern: calibrating the coarse view: " + cal->message);
    }
  }
  nlohmann::json targets = nlohmann::json::array();
  for (const PointPx& q : scene.targets_px) {
    targets.push_back({q.u_px, q.v_px});
  }
  nlohmann::json params = {{"targets", targets},
                           {"sphere_diameter_um", so.sphere_um},
                           {"tolerance_um", tolerance_um},
                           {"tolerance_px", ctx.params.number("tolerance_px")},
                           {"planner", ctx.params.text("planner")},
                           {"probe_radius_um", simProbeRadius(ctx.config)},
                           {"push_v_um_s", ctx.params.number("push_v_um_s")},
                           {"long_push_v_um_s", ctx.params.number("long_push_v_um_s")},
                           {"travel_v_um_s", ctx.params.number("travel_v_um_s")},
                           {"force_limit_uN", ctx.params.number("force_limit_uN")},
                           {"z_from_side", z_from_side},
                           {"explore", ctx.params.flag("explore")},
                           {"coarse_camera", coarse ? "coarse" : ""}};
  CollisionWatch watch;
  watch.diameter_um = so.sphere_um;
  watch.start(world.spheres());
  const double t0 = bn.engine().latestSnapshot()->t_s;
  double max_force = 0.0;
  // The tip's true height above the glass when it first touches a sphere (the z movement's work).
  std::optional<double> contact_z_um;
  RunToEndOptions ro;
  ro.on_tick = [&](const Snapshot& s) -> Status {
    const sim::ContactTruth c = world.contact();
    if (c.sphere_id >= 0 && !contact_z_um) {
      contact_z_um = world.probeTipUm().z();
    }
    max_force = std::max(max_force, std::abs(c.probe_force_uN));
    int target = -1;
    if (auto it = s.task.telemetry.find("target"); it != s.task.telemetry.end()) {
      target = static_cast<int>(std::lround(it->second));
    }
    watch.tick(s.t_s, world.spheres(), c, target);
    return {};
  };
  ro.progress = [&ctx](double f, const std::string& m) { ctx.progress(f, m); };
  auto state_or = bn.session->run("pattern", params, ro);
  if (!state_or) {
    return state_or.error();
  }
  if (Status s = safetyStatus(*bn.engine().latestSnapshot()); !s) {
    return s;
  }
  const TaskState state = *state_or;
  const double time_s = bn.engine().latestSnapshot()->t_s - t0;
  const std::vector<sim::SphereTruth> after = world.spheres();
  const double hold_um = 2.0 * tolerance_um;
  int placed = 0;
  double sum = 0.0;
  double worst = 0.0;
  std::set<int> at_target;
  nlohmann::json per_target = nlohmann::json::array();
  for (std::size_t t = 0; t < scene.targets_w.size(); ++t) {
    double best = std::numeric_limits<double>::infinity();
    int id = -1;
    for (const auto& s : after) {
      const double e = std::hypot(s.x_um - scene.targets_w[t].x(), s.y_um - scene.targets_w[t].y());
      if (e < best) {
        best = e;
        id = s.id;
      }
    }
    placed += best <= hold_um ? 1 : 0;
    if (best <= hold_um) {
      at_target.insert(id);
    }
    sum += best;
    worst = std::max(worst, best);
    per_target.push_back({{"target_um", {scene.targets_w[t].x(), scene.targets_w[t].y()}},
                          {"sphere", id},
                          {"error_um", best}});
  }
  // A spare the probe touched is a collision too (it was in the way).
  for (int id : watch.touched) {
    if (!at_target.count(id)) {
      ++watch.collisions;
      watch.log.push_back({{"probe_touched_spare", id}});
    }
  }
  const std::size_t n = scene.targets_w.size();
  const double mean = sum / static_cast<double>(n);
  ExperimentOutcome out;
  const nlohmann::json& r = state.result;
  out.metrics = {{"placed", placed},
                 {"requested", n},
                 {"placement_error_mean_um", mean},
                 {"placement_error_max_um", worst},
                 {"placement_error_max_px", worst / scene.um_per_px},
                 {"time_s", time_s},
                 {"spheres_per_min", time_s > 0.0 ? 60.0 * placed / time_s : 0.0},
                 {"path_length_um", r.value("probe_travel_um", 0.0)},
                 {"pushes", r.value("pushes", 0)},
                 {"repushes", r.value("repushes", 0)},
                 {"line_corrections", r.value("line_corrections", 0)},
                 {"collisions", watch.collisions},
                 {"max_force_uN", max_force},
                 {"time_approach_s", r.value("time_approach_s", 0.0)},
                 {"time_push_s", r.value("time_push_s", 0.0)},
                 {"time_measure_s", r.value("time_measure_s", 0.0)},
                 {"time_home_s", r.value("time_home_s", 0.0)},
                 {"time_height_s", r.value("time_height_s", 0.0)},
                 {"time_explore_s", r.value("time_explore_s", 0.0)},
                 {"spheres_outside_view", r.value("spheres_outside_view", 0)}};
  if (contact_z_um) {
    // Against the task's target (the equator by default): what the side view got wrong.
    const double want = r.contains("height") ? r["height"].value("target_um", 0.5 * so.sphere_um)
                                             : 0.5 * so.sphere_um;
    out.metrics["contact_height_um"] = *contact_z_um;
    out.metrics["contact_height_error_um"] = *contact_z_um - want;
  }
  out.metrics["task"] = r;
  if (state.phase != TaskPhase::Succeeded) {
    out.metrics["task_failure"] = std::string(taskPhaseName(state.phase)) + ": " + state.message;
  }
  // Where everything ended (fine-camera pixels too), to read a failure against the task's map.
  nlohmann::json spheres_end = nlohmann::json::array();
  for (const auto& s : after) {
    nlohmann::json j = {{"id", s.id}, {"um", {s.x_um, s.y_um}}};
    if (auto q = world.projectUnbounded("fine", {s.x_um, s.y_um, scene.z_c_um})) {
      j["px"] = {q->u_px, q->v_px};
    }
    spheres_end.push_back(std::move(j));
  }
  nlohmann::json tip_end = nullptr;
  if (auto q = world.probeTipApex("fine")) {
    tip_end = {q->u_px, q->v_px};
  }
  // The side view's image px per um of world x, y and z at the tip (the camera's tilt and roll
  // that the z movement measures by its steps).
  nlohmann::json side_px_per_um = nullptr;
  if (z_from_side) {
    const Eigen::Vector3d tip = world.probeTipUm();
    if (auto q0 = world.projectUnbounded("side", tip)) {
      side_px_per_um = nlohmann::json::object();
      const std::pair<const char*, Eigen::Vector3d> axes[] = {{"x", Eigen::Vector3d::UnitX()},
                                                              {"y", Eigen::Vector3d::UnitY()},
                                                              {"z", Eigen::Vector3d::UnitZ()}};
      for (const auto& [name, e] : axes) {
        if (auto q = world.projectUnbounded("side", tip + 100.0 * e)) {
          side_px_per_um[name] = {(q->u_px - q0->u_px) / 100.0, (q->v_px - q0->v_px) / 100.0};
        }
      }
    }
  }
  out.ground_truth = {{"targets", per_target},
                      {"side_px_per_um", side_px_per_um},
                      {"spheres_outside_view", so.outside},
                      {"um_per_px", scene.um_per_px},
                      {"collision_log", watch.log},
                      {"spheres_end", spheres_end},
                      {"probe_tip_end_px", tip_end}};
  out.passed = state.phase == TaskPhase::Succeeded && placed == static_cast<int>(n) &&
               worst <= hold_um && watch.collisions == 0;
  return out;
}

}  // namespace

void registerPatternExperiment(ExperimentRegistry& registry) {
  Experiment e;
  e.name = "push-pattern";
  e.summary = "push spheres scattered in the fine view into a pattern (3.3.1, 5.1.2)";
  e.params = {
      {"pattern",
       ParamType::Text,
       "line3",
       0,
       0,
       {"line3", "square4", "circle8", "grid9"},
       "",
       "the targets' shape"},
      {"sphere_um", ParamType::Number, 70.0, 10.0, 200.0, {}, "um", "sphere diameter"},
      {"spacing_um",
       ParamType::Number,
       0.0,
       0.0,
       1000.0,
       {},
       "um",
       "between neighbouring targets (0: two diameters)"},
      {"spares",
       ParamType::Integer,
       2,
       -9,
       20,
       {},
       "",
       "spheres beyond the targets' count (negative: fewer spheres than targets)"},
      {"zoom", ParamType::Number, 2.0, 0.75, 11.25, {}, "", "total zoom of the fine camera"},
      {"height",
       ParamType::Text,
       "side",
       0,
       0,
       {"side", "rig"},
       "",
       "side: the probe starts 20-80 um above the spheres and the side view brings it to their "
       "equator (3.3.1's z movement); rig: placed at the equator"},
      {"explore",
       ParamType::Bool,
       true,
       0.0,
       0.0,
       {},
       "",
       "before mapping, the probe leaves the view so nothing hides a sphere (3.3.1's explore)"},
      {"coarse",
       ParamType::Bool,
       false,
       0.0,
       0.0,
       {},
       "",
       "the coarse view joins the exploration's map (calibrated first by the probe's virtual "
       "pattern)"},
      {"outside",
       ParamType::Integer,
       0,
       0,
       20,
       {},
       "",
       "spheres beyond the fine view in the coarse view (only the coarse view maps them)"},
      {"planner",
       ParamType::Text,
       "ours",
       0,
       0,
       {"ours", "thesis"},
       "",
       "assignment: minimum travel (ours) or closest sphere first (thesis)"},
      {"tolerance_um", ParamType::Number, 1.0, 0.2, 20.0, {}, "um", "each push done within this"},
      {"tolerance_px",
       ParamType::Number,
       0.2,
       0.0,
       5.0,
       {},
       "px",
       "and within this in the fine view (the session's Jacobian; 0: tolerance_um alone)"},
      {"force_limit_uN", ParamType::Number, 400.0, 1.0, 1500.0, {}, "uN", "stop above"},
      {"push_v_um_s",
       ParamType::Number,
       100.0,
       1.0,
       200.0,
       {},
       "um/s",
       "pushing speed of the push that ends at a target"},
      {"long_push_v_um_s",
       ParamType::Number,
       400.0,
       1.0,
       600.0,
       {},
       "um/s",
       "pushing speed of the others (round an obstacle, or stopping short of the target)"},
      {"travel_v_um_s",
       ParamType::Number,
       1000.0,
       10.0,
       1500.0,
       {},
       "um/s",
       "probe speed off the spheres"}};
  e.run = runPattern;
  (void)registry.add(std::move(e));
}

}  // namespace umanip
