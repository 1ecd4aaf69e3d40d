// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/experiments/CalibrationExperiment.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Dense>

#include "app/experiments/ErrorAccum.h"
#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"
#include "core/calibration/PatternFeatures.h"
#include "core/calibration/Rotation.h"
#include "core/calibration/WeakPerspective.h"
#include "core/engine/Commands.h"
#include "core/tasks/VirtualPatternTask.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

constexpr double kDeg = M_PI / 180.0;

double wrapDeg(double d) {
  return std::remainder(d, 360.0);
}

/// Recovered against true parameters. For a coplanar pattern the tilt's sign is not observed: the
/// angles are compared with the nearer of the two solutions.
nlohmann::json compareWithTruth(const calib::CalibrationResult& cal, const sim::CameraTruth& t,
                                nlohmann::json& ground_truth) {
  const Eigen::Matrix3d R_true =
      calib::rotationFromAngles(t.alpha_deg * kDeg, t.beta_deg * kDeg, t.gamma_deg * kDeg);
  Eigen::Matrix3d R = cal.model.R;
  bool mirrored = false;
  if (cal.coplanar) {
    const Eigen::Matrix3d other = calib::mirrorTilt(R);
    if ((other - R_true).norm() < (R - R_true).norm()) {
      R = other;
      mirrored = true;
    }
  }
  const Eigen::Vector3d a = calib::anglesFromRotation(R) / kDeg;
  ground_truth["camera"] = {{"M", t.M},
                            {"kappa1_per_um2", t.kappa1_per_um2},
                            {"alpha_deg", t.alpha_deg},
                            {"beta_deg", t.beta_deg},
                            {"gamma_deg", t.gamma_deg},
                            {"um_per_px", t.um_per_px},
                            {"dof_um", t.dof_um}};
  ground_truth["tilt_sign_observed"] = !cal.coplanar;
  ground_truth["compared_with_mirrored_tilt"] = mirrored;
  return {{"M", cal.model.M},
          {"M_error_pct", 100.0 * (cal.model.M - t.M) / t.M},
          {"kappa1_per_um2", cal.model.kappa1_per_um2},
          {"kappa1_error_per_um2", cal.model.kappa1_per_um2 - t.kappa1_per_um2},
          {"alpha_deg", a(0)},
          {"beta_deg", a(1)},
          {"gamma_deg", a(2)},
          {"alpha_error_deg", wrapDeg(a(0) - t.alpha_deg)},
          {"beta_error_deg", wrapDeg(a(1) - t.beta_deg)},
          {"gamma_error_deg", wrapDeg(a(2) - t.gamma_deg)},
          {"reprojection_mean_px", cal.reprojection.mean_px},
          {"reprojection_std_px", cal.reprojection.std_px},
          {"reprojection_max_px", cal.reprojection.max_px},
          {"reprojection_mean_um", cal.reprojection.mean_px * t.um_per_px},
          {"reprojection_std_um", cal.reprojection.std_px * t.um_per_px},
          {"reprojection_max_um", cal.reprojection.max_px * t.um_per_px}};
}

/// The tool's feature in the world now (the simulator's truth): the probe's tip, the gripper
/// opening's centre, or the sphere the sample-stage pattern follows (the one placed at the view's
/// centre: id 0).
std::optional<Eigen::Vector3d> toolWorldUm(const sim::SimWorld& w, const std::string& tool) {
  if (tool == "probe") {
    return w.probeTipUm();
  }
  if (tool == "gripper") {
    return w.gripperCentreUm();
  }
  for (const sim::SphereTruth& sp : w.spheres()) {
    if (sp.id == 0) {
      return Eigen::Vector3d(sp.x_um, sp.y_um, sp.z_um);
    }
  }
  return std::nullopt;
}

/// Where the camera sees the tool's feature (truth): the probe's visible apex, the others'
/// projection.
std::optional<Eigen::Vector2d> toolTruthPx(const sim::SimWorld& w, const std::string& camera,
                                           const std::string& tool) {
  if (tool == "probe") {
    if (auto a = w.probeTipApex(camera)) {
      return Eigen::Vector2d(a->u_px, a->v_px);
    }
    return std::nullopt;
  }
  auto p = toolWorldUm(w, tool);
  if (!p) {
    return std::nullopt;
  }
  if (auto q = w.projectUnbounded(camera, *p)) {
    return Eigen::Vector2d(q->u_px, q->v_px);
  }
  return std::nullopt;
}

/// The true image-to-stage Jacobian of (camera, tool's stage) at the feature now: the stages move
/// their tools rigidly (x, y, z; the sample stage's x, y), by finite differences of the projection.
ImageJacobian trueToolJacobian(const sim::SimWorld& w, const std::string& camera,
                               const std::string& tool) {
  ImageJacobian j = ImageJacobian::Zero(2, 3);
  auto p = toolWorldUm(w, tool);
  if (!p) {
    return j;
  }
  auto p0 = w.projectUnbounded(camera, *p);
  for (int i = 0; i < (tool == "sample" ? 2 : 3) && p0; ++i) {
    Eigen::Vector3d d = Eigen::Vector3d::Zero();
    d(i) = 5.0;
    if (auto p1 = w.projectUnbounded(camera, *p + d)) {
      j.col(i) = Eigen::Vector2d(p1->u_px - p0->u_px, p1->v_px - p0->v_px) / 5.0;
    }
  }
  return j;
}

/// The scene of a virtual pattern: the tool's feature at the camera's view centre, in focus, the
/// view clear (no spheres or dust, as in the thesis) unless scene=configured; the other tools moved
/// out of the way.
std::function<Status(sim::SimWorld&)> virtualScene(const std::string& camera,
                                                   const std::string& tool, double zoom,
                                                   bool clear) {
  return [=](sim::SimWorld& w) -> Status {
    if (clear || tool == "sample") {
      w.setSpheres({});
      w.clearDust();
    }
    const sim::CameraTruth fine = w.cameraTruth("fine");
    const sim::CameraTruth cam = w.cameraTruth(camera);
    const Eigen::Vector2d centre(0.5 * (cam.width - 1), 0.5 * (cam.height - 1));
    if (tool == "probe") {
      if (camera == "side") {
        // At the side view's centre: the x-z point there on the side camera's focal plane (y).
        auto p = w.worldAtPixel("side", centre.x(), centre.y(), cam.focus_z_um);
        if (!p) {
          return makeError(ErrorCode::Internal,
                           "calibrate: no world point at the side view's centre");
        }
        // High enough above the glass that the grid (60 % of the view's height, centred on the
        // tip) stays clear of it.
        const double half_grid_um = 0.5 * 0.6 * cam.height * cam.um_per_px;
        p->z() = std::max(p->z(), half_grid_um + 100.0);
        return w.placeProbeTipUm(*p);
      }
      return probeAtViewCentre(zoom, 0.0, clear)(w);
    }
    // The probe out of the top views (2 mm back along +y and up), the tool at the view's centre.
    {
      std::vector<double> pr = w.stageTruthUm("probe");
      pr[1] += 2500.0;
      pr[2] += 500.0;
      if (Status st = w.placeStageUm("probe", pr); !st) {
        return st.withContext("calibrate: moving the probe aside");
      }
    }
    auto p = w.worldAtPixel(camera, centre.x(), centre.y(), fine.focus_z_um);
    if (!p) {
      return makeError(ErrorCode::Internal, "calibrate: no world point at the view's centre");
    }
    if (tool == "gripper") {
      const Eigen::Vector3d move = *p - w.gripperCentreUm();
      std::vector<double> g = w.stageTruthUm("gripper");
      for (int i = 0; i < 3; ++i) {
        g[static_cast<std::size_t>(i)] += move(i);
      }
      return w.placeStageUm("gripper", g).withContext("calibrate: placing the gripper");
    }
    // The sample stage at its start: the sample frame is the world's (plus its offset), so a
    // sphere placed at the view centre's world point.
    w.setSpheres({sim::SphereSpec{p->x(), p->y(), 70.0}});
    return {};
  };
}

/// correspondences.csv of the run folder: world x, y, z (um; the stage's encoders), image u, v
/// (px), and whether the point was used in the fit, held out, or dropped as an outlier; a grid
/// point whose feature was not found (`missed`: the tip hidden) has no image position (empty u, v).
Status writeCorrespondences(RunFolder* run, const nlohmann::json& corr,
                            const nlohmann::json& missed = nlohmann::json::array()) {
  if (!run) {
    return {};
  }
  const std::filesystem::path path = run->dir() / "correspondences.csv";
  std::ofstream f(path);
  if (!f) {
    return makeError(ErrorCode::Io, "calibrate: cannot write " + path.string());
  }
  f << "x_um,y_um,z_um,u_px,v_px,role\n";
  for (const auto& c : corr) {
    f << formatNumber(c["world_um"][0].get<double>()) << ','
      << formatNumber(c["world_um"][1].get<double>()) << ','
      << formatNumber(c["world_um"][2].get<double>()) << ','
      << formatNumber(c["image_px"][0].get<double>()) << ','
      << formatNumber(c["image_px"][1].get<double>()) << ',' << c["role"].get<std::string>()
      << '\n';
  }
  for (const auto& m : missed) {
    f << formatNumber(m["world_um"][0].get<double>()) << ','
      << formatNumber(m["world_um"][1].get<double>()) << ','
      << formatNumber(m["world_um"][2].get<double>()) << ",,,missed\n";
  }
  f.flush();
  if (!f) {
    return makeError(ErrorCode::Io, "calibrate: writing " + path.string() + " failed");
  }
  return {};
}

Expected<ExperimentOutcome> runVirtual(ExperimentContext& ctx) {
  const double zoom = ctx.params.number("zoom");
  const std::string camera = ctx.params.text("camera");
  const std::string tool = ctx.params.text("tool");
  // The thesis calibrates the probe in free space: no spheres or dust under the grid (scene=clear,
  // the default); scene=configured keeps the config's spheres and dust, as an operator would have.
  const bool clear = ctx.params.text("scene") == "clear";
  SimBenchOptions bo;
  bo.zoom = zoom;
  bo.run = ctx.run;
  bo.scene = virtualScene(camera, tool, zoom, clear);
  bo.find_probe_tip = tool == "probe" && camera == "fine";
  auto bench = openSimBench(ctx.config, ctx.seed, bo);
  if (!bench) {
    return bench.error();
  }
  SimBench& b = *bench;
  sim::SimWorld& world = *b.world;
  // The tool's pipeline finds it first (the side view's template, the gripper's opening).
  const std::string feature = tool == "gripper"                     ? "gripper_centre"
                              : tool == "probe" && camera == "side" ? "probe_tip_side"
                                                                    : "";
  if (!feature.empty()) {
    if (Status s = b.session->waitForFeature(feature, 5.0); !s) {
      return s.withContext("calibrate: " + tool + " in camera '" + camera + "'");
    }
  } else if (!bo.find_probe_tip) {
    if (Status s = b.session->tick(3); !s) {
      return s;
    }
  }

  const int grid_n = static_cast<int>(ctx.params.integer("grid"));
  nlohmann::json params = {{"camera", camera},
                           {"tool", tool},
                           {"grid", grid_n},
                           {"span_fraction", ctx.params.number("span_fraction")},
                           {"frames_per_point", ctx.params.integer("frames_per_point")},
                           {"layers", ctx.params.integer("layers")},
                           {"layer_step_um", ctx.params.number("layer_step_um")},
                           {"heldout", ctx.params.integer("heldout")}};
  auto made = b.session->tasks().make("calibrate", params);
  if (!made) {
    return made.error();
  }
  auto task = std::dynamic_pointer_cast<VirtualPatternTask>(*made);
  if (!task) {
    return makeError(ErrorCode::Internal,
                     "calibrate: the session's calibrate task is not a "
                     "virtual pattern");
  }
  RunToEndOptions ro;
  ro.progress = [&ctx](double f, const std::string& m) { ctx.progress(f, m); };
  auto state = b.session->run(task, ro);
  if (!state) {
    return state.error();
  }
  if (Status s = safetyStatus(*b.engine().latestSnapshot()); !s) {
    return s;
  }
  if (state->phase != TaskPhase::Succeeded || !task->calibration()) {
    return makeError(ErrorCode::Internal,
                     "calibrate: the virtual pattern did not succeed: " + state->message);
  }
  const calib::CalibrationResult& cal = *task->calibration();
  const nlohmann::json& res = state->result;
  if (Status s =
          writeCorrespondences(ctx.run, res.value("correspondences", nlohmann::json::array()),
                               res.value("missed", nlohmann::json::array()));
      !s) {
    return s;
  }
  ExperimentOutcome out;
  out.metrics = compareWithTruth(cal, world.cameraTruth(camera), out.ground_truth);
  out.metrics["points"] = res.value("points", 0);
  out.metrics["dropped"] = res.value("dropped", 0);
  out.metrics["missed"] = res.value("missed", nlohmann::json::array()).size();
  out.metrics["time_s"] = res.value("time_s", 0.0);
  out.metrics["heldout_task_rms_px"] = res.value("heldout_rms_px", nlohmann::json());
  if (cal.uncertainty) {
    out.metrics["uncertainty"] = cal.uncertainty->toJson();
  }

  // The calibrated Jacobian against the simulator's (finite differences of the true optics), on
  // the two plane axes (the normal axis of a coplanar pattern is not observed: zero).
  const ImageJacobian j_true = trueToolJacobian(world, camera, tool);
  const ImageJacobian& j_cal = task->jacobian();
  const int a0 = 0, a1 = camera == "side" ? 2 : 1;
  Eigen::Matrix2d jc, jt;
  jc << j_cal.col(a0), j_cal.col(a1);
  jt << j_true.col(a0), j_true.col(a1);
  out.metrics["jacobian_error_pct"] = 100.0 * (jc - jt).norm() / jt.norm();

  // With the calibrated Jacobian (the engine installed it): a 50 px step, accuracy vs truth (the
  // probe in the fine view: the one the servo tracks).
  if (tool == "probe" && camera == "fine") {
    auto t0 = b.truthTipPx();
    const PointPx target{t0->u_px + 50.0, t0->v_px};
    auto sn =
        b.session->run("servo", {{"u_px", target.u_px}, {"v_px", target.v_px}, {"timeout_s", 3.0}});
    if (!sn) {
      return sn.error();
    }
    auto t1 = b.truthTipPx();
    out.metrics["servo_settled"] = sn->phase == TaskPhase::Succeeded;
    out.metrics["servo_error_px"] = std::hypot(t1->u_px - target.u_px, t1->v_px - target.v_px);
  }

  // Predictions at points the model was not calibrated on: the stage placed between the grid's
  // points (half a cell off), the true feature against the model's projection of the encoders.
  ErrorAccum held;
  std::vector<Eigen::Vector2d> held_vec;  // prediction - truth
  {
    const std::string stage = tool == "probe" ? "probe" : tool;
    const auto s0 = world.stageTruthUm(stage);
    const std::vector<calib::Correspondence>& grid = task->points();
    Eigen::Vector3d lo = grid.front().world_um, hi = lo;
    for (const auto& c : grid) {
      lo = lo.cwiseMin(c.world_um);
      hi = hi.cwiseMax(c.world_um);
    }
    const int n = grid_n - 1;
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        std::vector<double> s = s0;
        s[static_cast<std::size_t>(a0)] = lo(a0) + (i + 0.5) * (hi(a0) - lo(a0)) / n;
        s[static_cast<std::size_t>(a1)] = lo(a1) + (j + 0.5) * (hi(a1) - lo(a1)) / n;
        const int normal = camera == "side" ? 1 : 2;
        if (tool != "sample") {
          s[static_cast<std::size_t>(normal)] = lo(normal);
        }
        // Each slide pressed as the task left it at its points (VirtualPatternConfig::approach_um:
        // x and y reached from below, z from above), so the stage's play is the same offset the
        // calibration absorbed; a slide centred in its play would put the tool 1 um off.
        std::vector<int> pressed(s.size(), 0);
        pressed[static_cast<std::size_t>(a0)] = approachSide(a0);
        pressed[static_cast<std::size_t>(a1)] = approachSide(a1);
        if (Status st = world.placeStageUm(stage, s, pressed); !st) {
          return st.withContext("calibrate: held-out point");
        }
        auto truth = toolTruthPx(world, camera, tool);
        if (!truth) {
          continue;
        }
        const Eigen::Vector3d enc(s[0], s[1], s.size() > 2 ? s[2] : 0.0);
        const Eigen::Vector2d pred = cal.model.projectPx(enc);
        held.add((pred - *truth).norm());
        held_vec.push_back(pred - *truth);
      }
    }
  }
  out.metrics["heldout_rms_px"] = held.rmse();
  out.metrics["heldout_max_px"] = held.max;
  // The same without their mean: the gripper's and a sphere's truth (the opening's centre, the
  // sphere's centre) is a point of the tool the detector does not see exactly (the jaws' silhouette
  // at their height, the sphere's rim; the side view's template point, cut where its search found
  // the probe's end), a constant offset in the image that is the tool's definition, not the
  // calibration's error; the top views' probe truth is its visible apex, what the detector finds.
  {
    Eigen::Vector2d mean = Eigen::Vector2d::Zero();
    for (const auto& v : held_vec) {
      mean += v / static_cast<double>(held_vec.size());
    }
    double ss = 0.0;
    for (const auto& v : held_vec) {
      ss += (v - mean).squaredNorm();
    }
    out.metrics["heldout_centred_rms_px"] =
        held_vec.empty() ? 0.0 : std::sqrt(ss / static_cast<double>(held_vec.size()));
    out.ground_truth["heldout_mean_offset_px"] = {mean.x(), mean.y()};
  }
  out.ground_truth["heldout_points"] = held.n;
  out.ground_truth["calibration"] = cal.toJson();
  out.ground_truth["um_per_px"] = world.cameraTruth(camera).um_per_px;
  out.ground_truth["zoom"] = zoom;
  out.ground_truth["camera"]["name"] = camera;
  out.ground_truth["tool"] = tool;
  out.ground_truth["jacobian_true_px_per_um"] = {{j_true(0, 0), j_true(0, 1), j_true(0, 2)},
                                                 {j_true(1, 0), j_true(1, 1), j_true(1, 2)}};
  // Goals: the thesis's virtual-pattern reprojection at 3x was 0.67 um mean (table 5.7); ours
  // must predict unseen points to 0.2 px and the magnification to 0.5 %.
  const bool apex_truth = tool == "probe" && camera != "side";
  const double held_score =
      apex_truth ? held.rmse() : out.metrics["heldout_centred_rms_px"].get<double>();
  out.passed = held_score <= 0.2 && std::abs(out.metrics["M_error_pct"].get<double>()) <= 0.5 &&
               out.metrics.value("servo_settled", true);
  ctx.progress(1.0, "done");
  return out;
}

/// A lithographic glass (4.2.1) under the fine camera, focused on it, the tools out of the view:
/// one frame, its features detected, the model solved in the glass's frame (origin: the feature
/// nearest the image centre).
Expected<ExperimentOutcome> runGlass(ExperimentContext& ctx, const std::string& kind) {
  const double zoom = ctx.params.number("zoom");
  nlohmann::json simc = ctx.config.contains("sim") ? ctx.config["sim"] : nlohmann::json::object();
  simc["zoom_focus"]["zoom"] = zoom;
  auto w0 = sim::SimWorld::create(simc, ctx.seed);
  if (!w0) {
    return w0.error().withContext("calibrate");
  }
  // In focus on the glass (z = 0) at the image centre: the drive position comes from the world.
  const auto focus = (*w0)->focusForUm("fine", {0, 0, 0});
  if (!focus) {
    return makeError(ErrorCode::Internal, "calibrate: no in-focus position for the fine camera");
  }
  simc["zoom_focus"]["focus_um"] = *focus;
  auto w = sim::SimWorld::create(simc, ctx.seed);
  if (!w) {
    return w.error().withContext("calibrate");
  }
  sim::SimWorld& world = **w;
  const sim::CameraTruth truth = world.cameraTruth("fine");
  // The glass: the operator picks the one whose pitch suits the zoom (4.2.1: each magnification
  // needs its own); by default the coarsest of the usual pitches with 10 features across the view.
  double pitch = ctx.params.number("pitch_um");
  if (pitch == 0.0) {
    const double view_um = truth.width * truth.um_per_px;
    pitch = 20.0;
    for (double p : {500.0, 200.0, 100.0, 50.0, 20.0}) {
      if (view_um / p >= 10.0) {
        pitch = p;
        break;
      }
    }
  }
  const double feature = 0.5 * pitch;
  world.setSpheres({});
  world.clearDust();
  world.setToolsVisible(false);
  if (Status st = world.setCalibrationGlass(kind, pitch, feature); !st) {
    return st.withContext("calibrate");
  }
  ctx.progress(0.2, "detecting the " + kind);
  const cv::Mat img = world.renderNow("fine", true);
  calib::PatternOptions po;
  po.pitch_um = pitch;
  po.feature_um = feature;
  auto det =
      kind == "circles" ? calib::detectCircleGrid(img, po) : calib::detectSquareGrid(img, po);
  if (!det) {
    return det.error().withContext("calibrate: " + kind);
  }
  const std::vector<calib::Correspondence> pts = calib::toCorrespondences(*det);
  calib::CalibrationOptions o;
  o.pixel_um = truth.pixel_um;
  o.cx_px = 0.5 * (truth.width - 1);
  o.cy_px = 0.5 * (truth.height - 1);
  ctx.progress(0.6, "solving");
  auto cal = calib::calibrateWeakPerspective(pts, o);
  if (!cal) {
    return cal.error().withContext("calibrate: " + kind);
  }
  ExperimentOutcome out;
  out.metrics = compareWithTruth(*cal, truth, out.ground_truth);
  out.metrics["points"] = pts.size();
  // The glass frame's origin is the feature nearest the image centre: which site of the glass it is
  // (features at (i, j) * pitch in the world while the sample stage is at its start).
  // (the disc, or the centre of the square whose corners are indexed (0, 0)).
  Eigen::Vector2d origin_px = Eigen::Vector2d::Zero();
  int in_origin = 0;
  for (const auto& f : det->features) {
    if (f.i == 0 && f.j == 0) {
      origin_px += f.image_px;
      ++in_origin;
    }
  }
  origin_px /= std::max(1, in_origin);
  Eigen::Vector3d site = Eigen::Vector3d::Zero();
  double best = 1e300;
  const long n_sites = static_cast<long>(std::ceil(0.6 * truth.width * truth.um_per_px / pitch));
  for (long i = -n_sites; i <= n_sites; ++i) {
    for (long j = -n_sites; j <= n_sites; ++j) {
      // The glass's feature (i, j) where the sample stage's slide truly carries it.
      const Eigen::Vector2d g = world.sampleToWorldUm({double(i) * pitch, double(j) * pitch});
      const Eigen::Vector3d c(g.x(), g.y(), 0.0);
      if (auto p = world.projectUnbounded("fine", c)) {
        const double d = std::hypot(p->u_px - origin_px.x(), p->v_px - origin_px.y());
        if (d < best) {
          best = d;
          site = c;
        }
      }
    }
  }
  // Predictions over the whole view (the glass frame mapped back to the world through the origin
  // site) against the simulator's projection: the map error, on points between the features too.
  ErrorAccum held;
  for (double fu = 0.05; fu < 1.0; fu += 0.1) {
    for (double fv = 0.05; fv < 1.0; fv += 0.1) {
      const Eigen::Vector2d px(fu * (truth.width - 1), fv * (truth.height - 1));
      // The world point there, by the model's own inverse at z = 0 of the glass frame.
      const Eigen::Vector2d und = cal->model.undistortUm(px) / cal->model.M;
      const Eigen::Matrix2d a = cal->model.R.topLeftCorner<2, 2>();
      const Eigen::Vector2d q =
          a.inverse() * (und - Eigen::Vector2d(cal->model.tx_um, cal->model.ty_um));
      auto p = world.projectUnbounded("fine", site + Eigen::Vector3d(q.x(), q.y(), 0));
      if (p) {
        held.add(std::hypot(p->u_px - px.x(), p->v_px - px.y()));
      }
    }
  }
  out.metrics["heldout_rms_px"] = held.rmse();
  out.metrics["heldout_max_px"] = held.max;
  out.ground_truth["heldout_points"] = held.n;
  out.ground_truth["pitch_um"] = pitch;
  out.ground_truth["feature_um"] = feature;
  out.ground_truth["origin_site_um"] = {site.x(), site.y()};
  out.ground_truth["lattice_rms_px"] = det->lattice_rms_px;
  out.ground_truth["calibration"] = cal->toJson();
  out.ground_truth["zoom"] = zoom;
  out.passed = held.rmse() <= 0.2 && std::abs(out.metrics["M_error_pct"].get<double>()) <= 0.5;
  ctx.progress(1.0, "done");
  return out;
}

Expected<ExperimentOutcome> runCalibrate(ExperimentContext& ctx) {
  const std::string pattern = ctx.params.text("pattern");
  const std::string camera = ctx.params.text("camera");
  const std::string tool = ctx.params.text("tool");
  if (pattern != "virtual" && tool != "probe") {
    return makeError(ErrorCode::InvalidArgument,
                     "calibrate: tool=" + tool + " is for pattern=virtual (a glass needs no tool)");
  }
  if (pattern != "virtual" && camera != "fine") {
    return makeError(ErrorCode::InvalidArgument,
                     "calibrate: pattern=" + pattern +
                         " is measured under the fine camera (camera=" + camera +
                         "): the glass lies in x-y, which the side view sees edge-on");
  }
  if (pattern == "virtual") {
    return runVirtual(ctx);
  }
  return runGlass(ctx, pattern);
}

}  // namespace

void registerCalibrationExperiment(ExperimentRegistry& registry) {
  Experiment e;
  e.name = "calibrate";
  e.summary = "optical calibration (5.2.1): weak-perspective model from a virtual or glass pattern";
  e.params = {
      {"pattern",
       ParamType::Text,
       "virtual",
       0,
       0,
       {"virtual", "circles", "squares"},
       "",
       "calibration pattern: the probe's virtual grid, or a glass of circles or squares"},
      {"pitch_um",
       ParamType::Number,
       0.0,
       0.0,
       2000.0,
       {},
       "um",
       "glass: feature pitch (0: the coarsest of 500/200/100/50/20 um with 10 across the view)"},
      {"zoom", ParamType::Number, 3.0, 0.75, 11.25, {}, "", "total zoom of the fine camera"},
      {"scene",
       ParamType::Text,
       "clear",
       0,
       0,
       {"clear", "configured"},
       "",
       "virtual pattern: clear (no spheres or dust, as in the thesis) or the config's scene"},
      {"camera",
       ParamType::Text,
       "fine",
       0,
       0,
       {"fine", "coarse", "side"},
       "",
       "the camera calibrated (virtual pattern; side: the x-z plane, table 5.5)"},
      {"tool",
       ParamType::Text,
       "probe",
       0,
       0,
       {"probe", "gripper", "sample"},
       "",
       "virtual pattern: the tool whose stage is calibrated (probe: coarse, fine, side; gripper: "
       "fine; sample: a sphere on the sample stage, fine or coarse)"},
      {"heldout",
       ParamType::Integer,
       4,
       0,
       50,
       {},
       "",
       "virtual pattern: points measured at cell centres and never used in the fit"},
      {"grid", ParamType::Integer, 5, 4, 15, {}, "", "virtual pattern: grid points per side"},
      {"span_fraction",
       ParamType::Number,
       0.6,
       0.1,
       0.9,
       {},
       "",
       "virtual pattern: fraction of the image the grid spans"},
      {"layers",
       ParamType::Integer,
       1,
       1,
       3,
       {},
       "",
       "virtual pattern: grid layers along z (2+: non-coplanar, the tilt's sign is observed)"},
      {"layer_step_um", ParamType::Number, 20.0, 0.0, 500.0, {}, "um", "virtual pattern: z step"},
      {"frames_per_point",
       ParamType::Integer,
       2,
       1,
       10,
       {},
       "",
       "virtual pattern: frames averaged per point"},
  };
  e.run = runCalibrate;
  (void)registry.add(std::move(e));
}

}  // namespace umanip
