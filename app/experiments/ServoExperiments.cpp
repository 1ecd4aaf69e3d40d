// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/experiments/ServoExperiments.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>

#include "core/control/Trajectory.h"
#include "core/tasks/JacobianBootstrap.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

Eigen::Vector2d toVec(const sim::ImagePoint& p) {
  return {p.u_px, p.v_px};
}

/// A number of a simulated stage from the workstation config (the stage's own entry, else the
/// stage defaults), e.g. its rated acceleration; 0 when the config does not say. For the
/// experiment's physical bound only.
double simStageNumber(const nlohmann::json& config, const std::string& stage,
                      const std::string& key) {
  const auto sim = config.find("sim");
  if (sim == config.end() || !sim->is_object()) {
    return 0.0;
  }
  for (const nlohmann::json* o :
       {sim->contains("stages") && (*sim)["stages"].contains(stage) ? &(*sim)["stages"][stage]
                                                                    : nullptr,
        sim->contains("stage_defaults") ? &(*sim)["stage_defaults"] : nullptr}) {
    if (o && o->is_object() && o->contains(key) && (*o)[key].is_number()) {
      return (*o)[key].get<double>();
    }
  }
  return 0.0;
}

/// A camera's image size from the config (the view the experiment plans in).
std::pair<double, double> viewPx(const nlohmann::json& config, const std::string& camera) {
  const nlohmann::json::json_pointer base("/sim/cameras/" + camera);
  const bool fine = camera == "fine";
  return {config.value(base / "width", fine ? 1024.0 : 656.0),
          config.value(base / "height", fine ? 768.0 : 491.0)};
}

}  // namespace

namespace {

/// How far the servo experiments keep the probe tip from the fine view's border: the tracking
/// window's half size and 10 px (the window, which holds the tip and the stretch of the probe
/// behind it that the detector fits, stays in the view). The other experiments keep two windows.
double probeEdgeMarginPx(double zoom) {
  return probeRoiHalfPx(zoom) + 10.0;
}

/// The pixel of a camera nearest want_px whose surroundings are clear (see placeProbeTipClear),
/// kept edge px from the image's border.
Expected<Eigen::Vector2d> clearPixel(const sim::SimWorld& world, const std::string& camera,
                                     PointPx want_px, double clear_px,
                                     const std::vector<PointPx>& path_px, double edge) {
  const sim::CameraTruth cam = world.cameraTruth(camera);
  Eigen::Vector2d want(want_px.u_px, want_px.v_px);
  if (clear_px > 0.0) {
    std::vector<std::pair<Eigen::Vector2d, double>> discs;  // sphere centre (px), keep-out (px)
    for (const sim::SphereTruth& sp : world.spheres()) {
      if (auto c = world.projectUnbounded(camera, {sp.x_um, sp.y_um, sp.z_um})) {
        discs.push_back({toVec(*c), 0.5 * sp.diameter_um / cam.um_per_px + clear_px});
      }
    }
    auto pointClear = [&](const Eigen::Vector2d& p) {
      return p.x() > edge && p.y() > edge && p.x() < cam.width - edge &&
             p.y() < cam.height - edge &&
             std::all_of(discs.begin(), discs.end(),
                         [&](const auto& d) { return (p - d.first).norm() > d.second; });
    };
    auto clear = [&](const Eigen::Vector2d& p) {
      return pointClear(p) && std::all_of(path_px.begin(), path_px.end(), [&](const PointPx& o) {
               return pointClear(p + Eigen::Vector2d(o.u_px, o.v_px));
             });
    };
    bool found = clear(want);
    for (double r = 5.0; !found && r < 0.5 * cam.height; r += 5.0) {
      const int n = std::max(8, static_cast<int>(2.0 * M_PI * r / 5.0));
      for (int k = 0; k < n && !found; ++k) {
        Eigen::Vector2d c =
            want + r * Eigen::Vector2d(std::cos(2 * M_PI * k / n), std::sin(2 * M_PI * k / n));
        if (clear(c)) {
          want = c;
          found = true;
        }
      }
    }
    if (!found) {
      int in_view = 0;
      for (const auto& d : discs) {
        in_view += d.first.x() > -d.second && d.first.y() > -d.second &&
                   d.first.x() < cam.width + d.second && d.first.y() < cam.height + d.second;
      }
      return makeError(ErrorCode::InvalidArgument,
                       "no start point in the " + camera + " view is clear of spheres by " +
                           formatNumber(clear_px) + " px along the whole path (" +
                           std::to_string(in_view) + " spheres in the view, the tool kept " +
                           formatNumber(std::round(edge)) +
                           " px from its border): a shorter path or a lower zoom would fit, or "
                           "the sample moved to a freer part of the slide");
    }
  }
  return want;
}

/// Moves the gripper so that its opening's centre is in focus at the camera's pixel nearest
/// want_px that is clear (as placeProbeTipClear), and the probe out of the top views (2.5 mm back
/// along +y and 0.5 mm up), as in 5.1.1 where the gripper servoes alone.
Expected<PointPx> placeGripperClear(sim::SimWorld& world, const std::string& camera,
                                    PointPx want_px, double clear_px,
                                    const std::vector<PointPx>& path_px, double edge) {
  {
    std::vector<double> pr = world.stageTruthUm("probe");
    pr[1] += 2500.0;
    pr[2] += 500.0;
    if (Status st = world.placeStageUm("probe", pr); !st) {
      return st.withContext("moving the probe aside");
    }
  }
  auto want = clearPixel(world, camera, want_px, clear_px, path_px, edge);
  if (!want) {
    return want.error();
  }
  const sim::CameraTruth cam = world.cameraTruth(camera);
  auto p = world.worldAtPixel(camera, want->x(), want->y(), cam.focus_z_um);
  if (!p) {
    return makeError(ErrorCode::Internal, "no world point under the " + camera + " pixel");
  }
  const Eigen::Vector3d move = *p - world.gripperCentreUm();
  std::vector<double> g = world.stageTruthUm("gripper");
  for (std::size_t i = 0; i < 3 && i < g.size(); ++i) {
    g[i] += move(static_cast<Eigen::Index>(i));
  }
  if (Status st = world.placeStageUm("gripper", g); !st) {
    return st.withContext("placing the gripper");
  }
  return PointPx{want->x(), want->y()};
}

/// Places the probe's tip in focus at the fine camera's pixel nearest want_px that is clear, kept
/// edge px from the border.
Expected<PointPx> placeProbeTipClearWithin(sim::SimWorld& world, PointPx want_px, double clear_px,
                                           const std::vector<PointPx>& path_px, double edge) {
  auto w = clearPixel(world, "fine", want_px, clear_px, path_px, edge);
  if (!w) {
    return w.error();
  }
  const Eigen::Vector2d want = *w;
  const sim::CameraTruth cam = world.cameraTruth("fine");
  auto p = world.worldAtPixel("fine", want.x(), want.y(), cam.focus_z_um);
  if (!p) {
    return makeError(ErrorCode::Internal, "no world point under the fine camera's pixel");
  }
  if (Status s = world.placeProbeTipUm(*p); !s) {
    return s.withContext("placing the probe tip");
  }
  return PointPx{want.x(), want.y()};
}

}  // namespace

Expected<PointPx> placeProbeTipClear(sim::SimWorld& world, PointPx want_px, double clear_px,
                                     const std::vector<PointPx>& path_px, double zoom) {
  return placeProbeTipClearWithin(world, want_px, clear_px, path_px, 2.0 * probeRoiHalfPx(zoom));
}

ImageJacobian trueProbeJacobian(const sim::SimWorld& world, const std::string& camera) {
  const Eigen::Vector3d tip = world.probeTipUm();
  ImageJacobian j = ImageJacobian::Zero(2, 3);
  auto p0 = world.projectUnbounded(camera, tip);
  for (int i = 0; i < 3 && p0; ++i) {
    Eigen::Vector3d d = Eigen::Vector3d::Zero();
    d(i) = 5.0;
    if (auto p1 = world.projectUnbounded(camera, tip + d)) {
      j.col(i) = (toVec(*p1) - toVec(*p0)) / 5.0;
    }
  }
  return j;
}

namespace {

/// What a servo experiment moves and where it looks: the probe's tip or the gripper opening's
/// centre (5.1.1), in a camera.
struct ServoView {
  std::string camera = "fine";
  std::string tool = "probe";
  std::string stage() const { return tool == "gripper" ? "gripper" : "probe"; }
};

ServoView servoView(ExperimentContext& ctx) {
  return {ctx.params.text("camera"), ctx.params.text("tool")};
}

/// The truth of the servoed feature in the view's camera: the probe's visible apex, or the
/// visible centre of the gripper's opening (the midpoint of the jaws' silhouette corners, which
/// the opening detector measures; the projection of the opening's centre at mid-height lies about
/// 0.6 um from it under the tilted camera); unbounded by the image.
std::optional<Eigen::Vector2d> toolTruthPx(const sim::SimWorld& w, const ServoView& view) {
  std::optional<sim::ImagePoint> p =
      view.tool == "gripper" ? w.gripperVisibleCentre(view.camera) : w.probeTipApex(view.camera);
  if (!p) {
    return std::nullopt;
  }
  return toVec(*p);
}

/// The true Jacobian of the view's camera and tool's stage at the feature now (score only).
ImageJacobian trueToolJacobian(const sim::SimWorld& w, const ServoView& view) {
  if (view.tool != "gripper") {
    return trueProbeJacobian(w, view.camera);
  }
  ImageJacobian j = ImageJacobian::Zero(2, 3);
  const Eigen::Vector3d c = w.gripperCentreUm();
  auto p0 = w.projectUnbounded(view.camera, c);
  for (int i = 0; i < 3 && p0; ++i) {
    Eigen::Vector3d d = Eigen::Vector3d::Zero();
    d(i) = 5.0;
    if (auto p1 = w.projectUnbounded(view.camera, c + d)) {
      j.col(i) = (toVec(*p1) - toVec(*p0)) / 5.0;
    }
  }
  return j;
}

struct Stats {
  double mean = 0, stddev = 0, rms = 0, max = 0;
};
Stats stats(const std::vector<double>& v) {
  Stats s;
  if (v.empty()) {
    return s;
  }
  for (double x : v) {
    s.mean += x;
    s.rms += x * x;
    s.max = std::max(s.max, x);
  }
  s.mean /= double(v.size());
  s.rms = std::sqrt(s.rms / double(v.size()));
  double var = 0;
  for (double x : v) {
    var += (x - s.mean) * (x - s.mean);
  }
  s.stddev = std::sqrt(var / double(v.size()));
  return s;
}

struct TruthSample {
  double t_s;
  Eigen::Vector2d truth_px;
  Eigen::Vector2d target_px;
  double v_max_um_s;
};

double telemetry(const Snapshot& s, const std::string& key, double fallback = 0.0) {
  auto it = s.task.telemetry.find(key);
  return it == s.task.telemetry.end() ? fallback : it->second;
}

/// Runs a servo task of the session to its end, recording the true tip every tick and, with
/// truth_dt_s > 0, between ticks every truth_dt_s of simulated time (on the simulator's physics
/// grid) with the tick's target: a settling time measured at frame times only would be quantised
/// to a frame period (33 ms at 30 Hz). not_settled_is_result: a point task that times out
/// unsettled is a measured result (servo-step reports it), not an error.
Expected<std::vector<TruthSample>> runRecorded(SimBench& b, const ServoView& view,
                                               const std::string& task,
                                               const nlohmann::json& params,
                                               const std::function<void(double)>& progress,
                                               bool not_settled_is_result,
                                               double truth_dt_s = 0.0) {
  std::vector<TruthSample> out;
  RunToEndOptions ro;
  ro.progress = [&progress](double f, const std::string&) {
    if (progress) {
      progress(f);
    }
  };
  ro.on_tick = [&](const Snapshot& snap) -> Status {
    if (snap.task.name != "servo" && snap.task.name != "trajectory") {
      return {};
    }
    // The bootstrap (when the engine has no Jacobian) has no target yet.
    if (!snap.task.telemetry.count("target_u_px") || snap.task.phase != TaskPhase::Running) {
      return {};
    }
    const Eigen::Vector2d target(telemetry(snap, "target_u_px"), telemetry(snap, "target_v_px"));
    const double vmax = telemetry(snap, "v_max_um_s");
    if (auto t = toolTruthPx(*b.world, view)) {
      out.push_back({snap.t_s, *t, target, vmax});
    }
    if (truth_dt_s > 0.0) {
      const double next_tick = snap.t_s + b.engine().periodS();
      for (double ts = (std::floor(snap.t_s / truth_dt_s) + 1.0) * truth_dt_s;
           ts < next_tick - 1e-6; ts += truth_dt_s) {
        if (Status s = b.advanceTo(fromSeconds(ts)); !s) {
          return s.withContext("servo experiment: simulator");
        }
        if (auto tt = toolTruthPx(*b.world, view)) {
          out.push_back({ts, *tt, target, vmax});
        }
      }
    }
    return {};
  };
  auto st = b.session->run(task, params, ro);
  if (!st) {
    return st.error();
  }
  if (Status s = safetyStatus(*b.engine().latestSnapshot()); !s) {
    return s;
  }
  if (st->phase == TaskPhase::Failed &&
      !(not_settled_is_result && st->message.rfind("not settled", 0) == 0)) {
    return makeError(ErrorCode::Internal, task + " task failed: " + st->message);
  }
  return out;
}

std::vector<ParamSpec> controllerParam() {
  return {
      {"tool",
       ParamType::Text,
       "probe",
       0,
       0,
       {"probe", "gripper"},
       "",
       "what is servoed: the probe's tip, or the centre of the gripper's opening (thesis 5.1.1)"},
      {"camera",
       ParamType::Text,
       "fine",
       0,
       0,
       {"fine", "coarse"},
       "",
       "the servo camera (the probe tip is tracked in the fine view only; the gripper in its "
       "pipeline's camera, perception.gripper.camera)"},
      {"controller",
       ParamType::Text,
       "predictive",
       0,
       0,
       {"predictive", "optimal", "proportional"},
       "",
       "servo law: predictive (ours: latency compensation + feed-forward), optimal (3.7, "
       "thesis Q/L), proportional (3.4)"},
      {"q1",
       ParamType::Number,
       0.9,
       1e-6,
       1e6,
       {},
       "",
       "optimal law: Q's first diagonal entry (thesis 0.9)"},
      {"q2",
       ParamType::Number,
       0.9,
       1e-6,
       1e6,
       {},
       "",
       "optimal law: Q's second diagonal entry (thesis 0.9)"},
      {"l1",
       ParamType::Number,
       0.025,
       1e-9,
       1e6,
       {},
       "px^2/um^2",
       "optimal law: L's entry for the stage's x axis (thesis 0.025)"},
      {"l2",
       ParamType::Number,
       0.05,
       1e-9,
       1e6,
       {},
       "px^2/um^2",
       "optimal law: L's entry for the y axis and beyond (thesis 0.05)"}};
}

/// The law's parameters for the session's servo and trajectory tasks. servo_px (k) is the size of
/// one pixel of the image the law was designed in, in fine-camera pixels: (3.7) in that image's
/// pixels (s' = s / k, J' = J / k) is (3.7) in ours with Q / k^2, the same command for the same
/// error. The other laws work in our pixels.
nlohmann::json lawParams(ExperimentContext& ctx, ServoLawKind law) {
  const double k = ctx.params.number("servo_px");
  return {{"law", std::string(servoLawName(law))},
          {"camera", ctx.params.text("camera")},
          {"tool", ctx.params.text("tool")},
          {"q1", ctx.params.number("q1") / (k * k)},
          {"q2", ctx.params.number("q2") / (k * k)},
          {"l1", ctx.params.number("l1")},
          {"l2", ctx.params.number("l2")}};
}

ParamSpec servoPxParam() {
  return {"servo_px",
          ParamType::Number,
          1.0,
          0.1,
          20.0,
          {},
          "px",
          "one pixel of the servo image in fine-camera pixels: the step, the path, the 1 px "
          "settling band and (3.7)'s Q are in those pixels (the thesis's image scale, identified "
          "by identify-plant; 1 = ours)"};
}

ParamSpec zoomParam() {
  return {"zoom", ParamType::Number, 1.0, 0.75, 11.25, {}, "", "total zoom of the fine camera"};
}

/// The least time in which one stage axis can bring a point `distance_um` away to within band_um
/// of it and keep it there: accelerate at accel to at most v_max, and enter the band with no more
/// speed than can be stopped inside it (v^2 <= 2 accel * 2 band). No controller on this stage can
/// settle faster; one that stops at the target (no overshoot) needs a little more.
double leastSettlingS(double distance_um, double band_um, double accel, double v_max) {
  const double dist = distance_um - band_um;
  if (dist <= 0.0) {
    return 0.0;
  }
  const double v_in = std::min(std::sqrt(4.0 * accel * band_um), v_max);
  if (2.0 * accel * dist <= v_in * v_in) {
    return std::sqrt(2.0 * dist / accel);  // the band is reached while still accelerating
  }
  const double v_peak = std::sqrt(accel * dist + 0.5 * v_in * v_in);
  if (v_peak <= v_max) {
    return (2.0 * v_peak - v_in) / accel;
  }
  const double ramps = (2.0 * v_max * v_max - v_in * v_in) / (2.0 * accel);
  return (2.0 * v_max - v_in) / accel + (dist - ramps) / v_max;
}

/// The bench of a servo experiment: the tip placed clear of spheres at start_px (with the path's
/// offsets clear too), the session's Jacobian measured by its bootstrap (reported).
/// Candidates are tried in order (a step and its mirror image): the first whose start and path are
/// clear is used, its index in *chosen.
struct StartCandidate {
  PointPx start_px;
  std::vector<PointPx> path_px;
};

Expected<SimBench> servoBench(ExperimentContext& ctx, double zoom, const ServoView& view,
                              std::vector<StartCandidate> candidates, nlohmann::json& ground_truth,
                              std::size_t* chosen = nullptr) {
  SimBenchOptions bo;
  bo.zoom = zoom;
  bo.run = ctx.run;
  bo.find_probe_tip = view.tool == "probe";
  bo.extra_truth = [view](const Snapshot&,
                          const sim::SimWorld& w) -> std::map<std::string, double> {
    auto t = toolTruthPx(w, view);
    if (!t) {
      return {};
    }
    return {{"truth.tip_u_px", t->x()}, {"truth.tip_v_px", t->y()}};
  };
  // The session's bootstrap moves the tip about 20 px each way around the start: clear too.
  for (auto& c : candidates) {
    for (double du : {-25.0, 0.0, 25.0}) {
      for (double dv : {-25.0, 0.0, 25.0}) {
        c.path_px.push_back({du, dv});
      }
    }
  }
  bo.scene = [&](sim::SimWorld& w) -> Status {
    if (view.tool == "gripper") {
      // The gripper and its jaws span several hundred um: at 4x no start leaves them clear of
      // every sphere, so the glass is cleared (5.1.1 servoes before any object is touched); the
      // dust stays.
      w.setSpheres({});
    } else if (view.camera != "fine") {
      return makeError(ErrorCode::InvalidArgument,
                       "servo experiment: the probe tip is tracked in "
                       "the fine view only (camera=" +
                           view.camera + ")");
    }
    Status first;
    for (std::size_t i = 0; i < candidates.size(); ++i) {
      auto placed = view.tool == "gripper"
                        ? placeGripperClear(w, view.camera, candidates[i].start_px, 30.0,
                                            candidates[i].path_px, 2.0 * probeRoiHalfPx(zoom))
                        : placeProbeTipClearWithin(w, candidates[i].start_px, 30.0,
                                                   candidates[i].path_px, probeEdgeMarginPx(zoom));
      if (placed) {
        if (chosen) {
          *chosen = i;
        }
        return {};
      }
      if (i == 0) {
        first = placed.error();
      }
    }
    return candidates.empty() ? makeError(ErrorCode::InvalidArgument, "no start to try") : first;
  };
  auto b = openSimBench(ctx.config, ctx.seed, bo);
  if (!b) {
    return b.error();
  }
  if (view.tool == "gripper") {
    if (Status s = b->session->waitForFeature("gripper_centre", 5.0); !s) {
      return s.withContext("servo experiment: the gripper in camera '" + view.camera + "'");
    }
  }
  auto j = b->session->ensureJacobian(view.camera, view.stage());
  if (!j) {
    return j.error().withContext("servo experiment: the session's Jacobian");
  }
  if (view.tool == "gripper") {
    // The pipeline re-acquires its offset after a new Jacobian (EncoderFusion): wait for it.
    if (Status s = b->session->waitForFeature("gripper_centre", 5.0); !s) {
      return s.withContext("servo experiment: the gripper after its Jacobian");
    }
  }
  const ImageJacobian jt = trueToolJacobian(*b->world, view);
  ground_truth["jacobian_session_px_per_um"] = jacobianToJson(*j);
  ground_truth["jacobian_true_px_per_um"] = jacobianToJson(jt);
  ground_truth["jacobian_error_pct"] =
      100.0 * (j->leftCols(2) - jt.leftCols(2)).norm() / jt.leftCols(2).norm();
  return b;
}

Expected<ExperimentOutcome> runServoStep(ExperimentContext& ctx) {
  const double zoom = ctx.params.number("zoom");
  // Step and settling band in the servo image's pixels, converted to ours.
  const double servo_px = ctx.params.number("servo_px");
  const double step = ctx.params.number("step_px") * servo_px;
  const double band_px = ctx.params.number("band_px") * servo_px;
  const std::string axis = ctx.params.text("axis");
  const ServoView view = servoView(ctx);
  auto law = parseServoLaw(ctx.params.text("controller"));
  if (!law) {
    return law.error();
  }
  Eigen::Vector2d dir = axis == "x"   ? Eigen::Vector2d(1, 0)
                        : axis == "y" ? Eigen::Vector2d(0, 1)
                                      : Eigen::Vector2d(1, 1).normalized();
  const auto [w, h] = viewPx(ctx.config, view.camera);
  // Both ends of the step must lie in the view with the tracking window around the tip (it holds
  // the stretch of the probe behind the tip that the detector fits): a margin of a window's half
  // size and a little on each side (placeProbeTipClear). The gripper keeps two windows, as the
  // thesis's bench (table 5.1) was identified with.
  const double margin =
      view.tool == "gripper" ? 4.0 * probeRoiHalfPx(zoom) : 2.0 * probeEdgeMarginPx(zoom);
  if (std::abs(step * dir.x()) > w - margin || std::abs(step * dir.y()) > h - margin) {
    return makeError(
        ErrorCode::InvalidArgument,
        "step_px=" + formatNumber(step) + " (axis=" + axis +
            ") is larger than the fine field of view allows at zoom=" + formatNumber(zoom) +
            ": at most " +
            formatNumber(
                std::floor(std::min(dir.x() != 0 ? (w - margin) / std::abs(dir.x()) : 1e9,
                                    dir.y() != 0 ? (h - margin) / std::abs(dir.y()) : 1e9))) +
            " px in a " + std::to_string(int(w)) + "x" + std::to_string(int(h)) + " px view");
  }
  // Start half a step before the centre, so the step is centred in the view; the step's path
  // must be clear of spheres too.
  // must be clear of spheres too. In a crowded view the same step the other way (its mirror image,
  // the same response) may find room where this one does not: it is tried second.
  const Eigen::Vector2d centre((w - 1) / 2.0, (h - 1) / 2.0);
  std::vector<StartCandidate> candidates;
  for (double sign : {1.0, -1.0}) {
    StartCandidate c;
    const Eigen::Vector2d start = centre - 0.5 * step * sign * dir;
    c.start_px = {start.x(), start.y()};
    for (double d = 0.0; d <= step; d += 5.0) {
      c.path_px.push_back({d * sign * dir.x(), d * sign * dir.y()});
    }
    candidates.push_back(std::move(c));
  }
  nlohmann::json gt;
  std::size_t chosen = 0;
  auto bench = servoBench(ctx, zoom, view, candidates, gt, &chosen);
  if (!bench) {
    return bench.error();
  }
  if (chosen == 1) {
    dir = -dir;
  }
  gt["step_direction"] = chosen == 0 ? "as given" : "reversed (no room for it as given)";
  SimBench& b = *bench;
  auto t0 = toolTruthPx(*b.world, view);
  if (!t0) {
    return makeError(ErrorCode::Internal,
                     "servo-step: the " + view.tool + " is not in the " + view.camera + " view");
  }
  const Eigen::Vector2d target = *t0 + step * dir;
  // The truth between frames, on the simulator's 1 ms physics grid.
  constexpr double kTruthDtS = 0.001;
  auto samples = runRecorded(
      b, view, "servo",
      [&] {
        nlohmann::json p = lawParams(ctx, *law);
        p.update({{"u_px", target.x()},
                  {"v_px", target.y()},
                  {"finish_when_settled", false},
                  {"timeout_s", 3.0}});
        return p;
      }(),
      [&](double f) { ctx.progress(f, "servoing"); }, true, kTruthDtS);
  if (!samples) {
    return samples.error();
  }
  if (samples->empty()) {
    return makeError(ErrorCode::Internal, "servo-step: no samples recorded");
  }
  // The reference steps at the first tick of the servo (the first sample): time zero.
  const double ts0 = samples->front().t_s;
  // Settling: the first time after which the true error stays within 1 px (of the servo image).
  std::size_t settled_at = samples->size();
  for (std::size_t i = samples->size(); i-- > 0;) {
    if (((*samples)[i].truth_px - target).norm() > band_px) {
      break;
    }
    settled_at = i;
  }
  const bool settled = settled_at < samples->size();
  const double settling = settled ? (*samples)[settled_at].t_s - ts0 : std::nan("");
  // The rms distance of the errors from their mean (a precision); 0 without any.
  auto spreadPx = [](const std::vector<Eigen::Vector2d>& v) {
    if (v.empty()) {
      return 0.0;
    }
    Eigen::Vector2d mean = Eigen::Vector2d::Zero();
    for (const auto& e : v) {
      mean += e;
    }
    mean /= double(v.size());
    double ss = 0.0;
    for (const auto& e : v) {
      ss += (e - mean).squaredNorm();
    }
    return std::sqrt(ss / double(v.size()));
  };
  std::vector<double> errs;
  std::vector<Eigen::Vector2d> evec;
  double overshoot = 0, vmax = 0;
  for (std::size_t i = 0; i < samples->size(); ++i) {
    const Eigen::Vector2d e = (*samples)[i].truth_px - target;
    overshoot = std::max(overshoot, e.dot(dir));
    vmax = std::max(vmax, (*samples)[i].v_max_um_s);
    if (settled && i >= settled_at) {
      errs.push_back(e.norm());
      evec.push_back(e);
    }
  }
  const double prec_px = spreadPx(evec);
  const Stats es = stats(errs);
  // The steady state: the last steady_s of the run, when the run settled before it began. The
  // settled part above starts at the band's edge, so with a 5 % band its spread is mostly the
  // approach inside the band (about band / 2 over the time it takes), not the positioning's
  // repeatability; the steady window measures what stays once the approach has ended.
  const double steady_s = ctx.params.number("steady_s");
  const double t_end = samples->back().t_s;
  const bool steady_ok = settled && (*samples)[settled_at].t_s <= t_end - steady_s;
  std::vector<double> steady_errs;
  std::vector<Eigen::Vector2d> steady_vec;
  for (std::size_t i = 0; steady_ok && i < samples->size(); ++i) {
    if ((*samples)[i].t_s >= t_end - steady_s) {
      const Eigen::Vector2d e = (*samples)[i].truth_px - target;
      steady_errs.push_back(e.norm());
      steady_vec.push_back(e);
    }
  }
  const double steady_prec_px = spreadPx(steady_vec);
  const Stats ss = stats(steady_errs);
  const double upx = b.world->cameraTruth(view.camera).um_per_px;
  // The physical bound: each probe axis moves its share of the step (J^+, as the servo does) and
  // its share of the 1 px band, at the stage's rated acceleration and velocity.
  double least_s = 0.0;
  {
    const double accel = simStageNumber(ctx.config, view.stage(), "acceleration_um_s2");
    const double v_max = simStageNumber(ctx.config, view.stage(), "max_velocity_um_s");
    const Eigen::VectorXd d_um = pseudoInverse(trueToolJacobian(*b.world, view)) * (step * dir);
    for (Eigen::Index i = 0; accel > 0.0 && v_max > 0.0 && i < d_um.size(); ++i) {
      const double d = std::abs(d_um(i));
      least_s = std::max(least_s, leastSettlingS(d, d * band_px / step, accel, v_max));
    }
  }
  ExperimentOutcome out;
  // Not settled: there is no settled part to measure accuracy and precision over (null).
  auto ifSettled = [settled](double x) { return settled ? nlohmann::json(x) : nlohmann::json(); };
  auto ifSteady = [&steady_vec](double x) {
    return steady_vec.empty() ? nlohmann::json() : nlohmann::json(x);
  };
  out.metrics = {{"settling_time_s", ifSettled(settling)},
                 {"accuracy_um", ifSettled(es.mean * upx)},
                 {"precision_um", ifSettled(prec_px * upx)},
                 {"accuracy_px", ifSettled(es.mean)},
                 {"accuracy_servo_px", ifSettled(es.mean / servo_px)},
                 {"precision_servo_px", ifSettled(prec_px / servo_px)},
                 {"steady_accuracy_px", ifSteady(ss.mean)},
                 {"steady_precision_px", ifSteady(steady_prec_px)},
                 {"steady_accuracy_um", ifSteady(ss.mean * upx)},
                 {"steady_precision_um", ifSteady(steady_prec_px * upx)},
                 {"overshoot_px", overshoot},
                 {"max_velocity_um_s", vmax},
                 {"least_settling_time_s", least_s > 0.0 ? nlohmann::json(least_s) : nullptr}};
  out.ground_truth = gt;
  out.ground_truth.update(
      {{"um_per_px", upx},
       {"zoom", zoom},
       {"start_px", {t0->x(), t0->y()}},
       {"tool", view.tool},
       {"camera", view.camera},
       {"target_px", {target.x(), target.y()}},
       {"final_truth_px", {samples->back().truth_px.x(), samples->back().truth_px.y()}},
       {"precision_px", prec_px},
       {"step_fine_px", step},
       {"settle_band_fine_px", band_px},
       {"servo_px", servo_px},
       {"frame_period_s", b.engine().periodS()}});
  const double goal = zoom >= 4.0 ? 0.12 : 0.25;
  out.passed = settled && settling <= goal && es.mean <= 0.5 && prec_px <= 0.1;
  ctx.progress(1.0, "done");
  return out;
}

Expected<ExperimentOutcome> runServoTrack(ExperimentContext& ctx) {
  const double zoom = ctx.params.number("zoom");
  auto kind = parsePathKind(ctx.params.text("path"));
  if (!kind) {
    return kind.error();
  }
  auto law = parseServoLaw(ctx.params.text("controller"));
  if (!law) {
    return law.error();
  }
  const ServoView view = servoView(ctx);
  // Paths of 5.1.1 (figs 5.4-5.6), sized to the view: circle radius / square side / sine amplitude.
  TrajectorySpec spec;
  spec.kind = *kind;
  const double servo_px = ctx.params.number("servo_px");
  spec.size_px = (*kind == PathKind::Square ? 80.0 : 40.0) * servo_px;
  spec.period_s = 8.0;
  spec.length_px = 120.0 * servo_px;
  spec.direction_px = {1, 0};
  const double duration_s = 8.0;
  const auto [w, h] = viewPx(ctx.config, view.camera);
  // Start so that the path stays centred: circle centre one radius to the left of the start.
  Eigen::Vector2d start((w - 1) / 2.0, (h - 1) / 2.0);
  if (*kind == PathKind::Circle) {
    start.x() += spec.size_px;
  } else if (*kind == PathKind::Square) {
    start -= Eigen::Vector2d(spec.size_px / 2, spec.size_px / 2);
  } else if (*kind == PathKind::Sine) {
    start.x() -= spec.length_px / 2;
  }
  std::vector<PointPx> path;
  if (auto traj = Trajectory::create(spec); traj) {
    for (double t = 0.0; t <= duration_s; t += spec.period_s / 64.0) {
      const Eigen::Vector2d p = traj->positionPx(t);
      path.push_back({p.x(), p.y()});  // the path the tip will travel
    }
  }
  nlohmann::json gt;
  auto bench = servoBench(ctx, zoom, view, {StartCandidate{{start.x(), start.y()}, path}}, gt);
  if (!bench) {
    return bench.error();
  }
  SimBench& b = *bench;
  auto samples = runRecorded(
      b, view, "trajectory",
      [&] {
        nlohmann::json p = lawParams(ctx, *law);
        p.update({{"path", std::string(pathKindName(*kind))},
                  {"size_px", spec.size_px},
                  {"period_s", spec.period_s},
                  {"length_px", spec.length_px},
                  {"duration_s", duration_s}});
        return p;
      }(),
      [&](double f) { ctx.progress(f, "tracking"); }, false);
  if (!samples) {
    return samples.error();
  }
  std::vector<double> errs;
  for (const auto& s : *samples) {
    errs.push_back((s.truth_px - s.target_px).norm());
  }
  const Stats es = stats(errs);
  const double upx = b.world->cameraTruth(view.camera).um_per_px;
  ExperimentOutcome out;
  out.metrics = {{"accuracy_um", es.mean * upx},
                 {"precision_um", es.stddev * upx},
                 {"rms_error_px", es.rms},
                 {"rms_error_servo_px", es.rms / servo_px},
                 {"max_error_px", es.max}};
  out.ground_truth = gt;
  out.ground_truth.update({{"um_per_px", upx},
                           {"zoom", zoom},
                           {"path", std::string(pathKindName(*kind))},
                           {"tool", view.tool},
                           {"camera", view.camera},
                           {"size_px", spec.size_px},
                           {"period_s", spec.period_s},
                           {"samples", samples->size()}});
  out.passed = !errs.empty() && es.rms <= 0.5;
  ctx.progress(1.0, "done");
  return out;
}

}  // namespace

std::vector<ParamSpec> servoStepParams() {
  std::vector<ParamSpec> params = {
      zoomParam(),
      {"step_px", ParamType::Number, 50.0, 1.0, 2000.0, {}, "px", "step size in the servo image"},
      {"axis", ParamType::Text, "x", 0, 0, {"x", "y", "xy"}, "", "step direction (xy: diagonal)"}};
  for (auto& p : controllerParam()) {
    params.push_back(p);
  }
  params.push_back(servoPxParam());
  params.push_back({"band_px",
                    ParamType::Number,
                    1.0,
                    0.01,
                    100.0,
                    {},
                    "px",
                    "settling band in servo-image pixels: settled once the true error stays "
                    "within it (1 = 2 % of a 50 px step; 2.5 = 5 %)"});
  params.push_back({"steady_s",
                    ParamType::Number,
                    1.0,
                    0.05,
                    10.0,
                    {},
                    "s",
                    "the steady_* accuracy and precision are measured over the run's last "
                    "steady_s (null when the run settled later than that window's start)"});
  return params;
}

Expected<ExperimentOutcome> runServoStepExperiment(ExperimentContext& ctx) {
  return runServoStep(ctx);
}

void registerServoExperiments(ExperimentRegistry& registry) {
  Experiment step;
  step.name = "servo-step";
  step.summary =
      "visual servoing step response of the probe tip or the gripper opening (table 5.1)";
  step.params = servoStepParams();
  step.run = runServoStep;
  (void)registry.add(std::move(step));

  Experiment track;
  track.name = "servo-track";
  track.summary =
      "visual servoing trajectory following of the probe tip or the gripper opening (table 5.2)";
  track.params = {
      {"path", ParamType::Text, "circle", 0, 0, {"circle", "square", "sine"}, "", "trajectory"},
      zoomParam()};
  for (auto& p : controllerParam()) {
    track.params.push_back(p);
  }
  track.params.push_back(servoPxParam());
  track.run = runServoTrack;
  (void)registry.add(std::move(track));
  registerIdentifyExperiment(registry);
}

}  // namespace umanip
