// SPDX-License-Identifier: GPL-3.0-or-later
// Experiment "online-calibration" (thesis 5.2.2) on the simulated workstation in lockstep
// (ManualClock, 1 ms physics steps). The scene: three microspheres on the sample, no tools, no
// dust. One sphere starts at the image centre; the sample stage then moves on a circle of
// radius_um and period_s (velocity commands every millisecond: the circle's velocity, ramped up
// over 0.3 s, plus a proportional correction toward it; 0.6 s of lead-in before iteration 0), so
// that sphere's image circles the image centre. In every frame of the fine camera (its own rate, 30
// Hz by default) the sphere's centre is detected by core/vision's sphere detector in a window
// around its extrapolated position; the sample stage's encoders are interpolated to the frame's
// mid-exposure time; the pair (encoders x, y, z = 0; detected centre, absolute px) is one update of
// the online estimator. Frames without a detection are counted (missed_frames) and not used. After
// the update of iteration change_at the zoom is commanded from zoom_from to zoom_to (it turns at
// the drive's zoom_rate_per_s, 0.2 s for 0.9 -> 1.2 at 1.5/s); while it turns, and for hold_frames
// updates after (frames exposed while it turned are still arriving, and the estimate lags the
// moving M), the estimator forgets at lambda_moving. 0.5, a memory of about two frames, converged
// fastest in a sweep (0.4 converges later: the few frames in memory span too short an arc of the
// circle to pin P down). The focus drive follows the sphere (SimWorld::focusForUm, the truth
// standing in for an autofocus).
//
// Metrics: converge_steps (iterations after change_at until the estimated M stays within 1 % of
// the TRUE M of each frame to the end), converge_time_s (that many frame periods),
// final_prediction_error_px (mean a-priori prediction error (4.26) over the last 30 iterations),
// magnification_error_pct and alpha_error_deg (final estimate vs the last frame's truth), plus
// missed_frames, zoom_move_s, converge_frames_after_stop (frames exposed after the zoom motor
// stopped until the estimated M is within 0.5 % of the truth and stays there; 0: it already was).
// Angles in core/calibration/Rotation.h's convention. With --out, samples.csv holds one row per
// iteration.
//
// --set mode=servo-during-zoom: the engine's own online recalibration instead (see below): a servo
// step of the probe while the zoom turns, against the same step with a fixed calibration.
// Metrics: settle_after_stop_s (after the zoom stopped, until the TRUE tip stays within 1 px of
// the target), max_error_after_stop_px, final_error_px and their fixed_* twins,
// converge_frames_after_stop (of the online M), install_frames_after_stop and online_installs,
// M_final, M_sd_final, magnification_error_pct, jacobian_error_pct (the installed Jacobian's x-y
// block against the simulator's), jacobian_error_before_pct (the bootstrap's, at zoom_from),
// fixed_jacobian_error_pct, final_prediction_error_px (the estimator's a-priori error (4.26), mean
// over the last 30 ticks), zoom_move_s.
#include "app/experiments/OnlineCalibrationExperiment.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Dense>

#include "app/experiments/ServoExperiments.h"
#include "app/experiments/SimBench.h"
#include "app/workstation/WorkstationFactory.h"
#include "core/engine/Commands.h"
#include "core/engine/RunFolder.h"
#include "core/engine/Task.h"
#include "core/estimation/OnlineCalibration.h"
#include "core/tasks/JacobianBootstrap.h"
#include "core/vision/Spheres.h"
#include "devices/api/Checks.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

namespace {

constexpr const char* kCam = "fine";
constexpr const char* kStage = "sample";
constexpr double kPi = 3.14159265358979323846;
constexpr double kConvergeTolerance = 0.01;  // 1 % of the true M
constexpr int kFinalWindow = 30;             // iterations of the final prediction error
constexpr double kLeadInS = 0.6;             // on the circle before iteration 0
constexpr double kRampS = 0.3;               // the circle's speed ramps up over this
constexpr double kPositionGainPerS = 30.0;   // the circle's proportional correction
constexpr int kMaxMissedInRow = 5;

double configNumber(const nlohmann::json& config, const std::string& pointer, double fallback) {
  const nlohmann::json::json_pointer p(pointer);
  return config.contains(p) && config[p].is_number() ? config[p].get<double>() : fallback;
}

/// A sample-stage number from the config (its own entry, else the stage defaults).
double sampleStageNumber(const nlohmann::json& config, const std::string& key, double fallback) {
  return configNumber(config, "/sim/stages/sample/" + key,
                      configNumber(config, "/sim/stage_defaults/" + key, fallback));
}

struct FineNominal {
  int width = 1024, height = 768;
  double pixel_um = 4.65;
  double mag_per_zoom = 1.2;
  double fps = 30.0;
};

FineNominal fineNominal(const nlohmann::json& config) {
  FineNominal n;
  n.width = static_cast<int>(configNumber(config, "/sim/cameras/fine/width", n.width));
  n.height = static_cast<int>(configNumber(config, "/sim/cameras/fine/height", n.height));
  n.pixel_um = configNumber(config, "/sim/cameras/fine/pixel_um", n.pixel_um);
  n.mag_per_zoom = configNumber(config, "/sim/cameras/fine/magnification_per_zoom", n.mag_per_zoom);
  n.fps = configNumber(config, "/sim/cameras/fine/fps", n.fps);
  return n;
}

Status validateOnlineCalibration(const Params& p, const nlohmann::json& config) {
  const double zmin = configNumber(config, "/sim/zoom_focus/zoom_min", 0.75);
  const double zmax = configNumber(config, "/sim/zoom_focus/zoom_max", 11.25);
  for (const char* key : {"zoom_from", "zoom_to"}) {
    const double z = p.number(key);
    if (z < zmin || z > zmax) {
      return makeError(ErrorCode::OutOfRange, std::string(key) + "=" + formatNumber(z) +
                                                  " is outside the zoom drive's [" +
                                                  formatNumber(zmin) + ", " + formatNumber(zmax) +
                                                  "] (sim.zoom_focus.zoom_min/zoom_max)");
    }
  }
  if (p.text("mode") == "servo-during-zoom") {
    if (p.number("zoom_from") == p.number("zoom_to")) {
      return makeError(ErrorCode::InvalidArgument,
                       "zoom_to=" + formatNumber(p.number("zoom_to")) +
                           " equals zoom_from: there is no zoom change to servo through");
    }
    const FineNominal n = fineNominal(config);
    const double margin =
        4.0 * probeRoiHalfPx(std::max(p.number("zoom_from"), p.number("zoom_to")));
    if (p.number("step_px") > n.width - margin) {
      return makeError(ErrorCode::OutOfRange, "step_px=" + formatNumber(p.number("step_px")) +
                                                  " is larger than the fine view allows (" +
                                                  formatNumber(n.width - margin) + " px)");
    }
    return {};
  }
  if (p.number("zoom_from") == p.number("zoom_to")) {
    return makeError(ErrorCode::InvalidArgument,
                     "zoom_to=" + formatNumber(p.number("zoom_to")) +
                         " equals zoom_from: there is no magnification change to track");
  }
  const std::int64_t change_at = p.integer("change_at");
  const std::int64_t frames = p.integer("frames");
  if (frames < change_at + 2 * kFinalWindow) {
    return makeError(ErrorCode::OutOfRange, "frames=" + std::to_string(frames) +
                                                ": needs at least change_at + " +
                                                std::to_string(2 * kFinalWindow) + " = " +
                                                std::to_string(change_at + 2 * kFinalWindow) +
                                                " iterations (convergence, then the final window)");
  }
  const double r = p.number("radius_um");
  const double period = p.number("period_s");
  const double v = 2 * kPi * r / period;
  const double vmax = sampleStageNumber(config, "max_velocity_um_s", 1500.0);
  if (v > 0.9 * vmax) {
    return makeError(ErrorCode::OutOfRange,
                     "period_s=" + formatNumber(period) + " with radius_um=" + formatNumber(r) +
                         " needs " + formatNumber(v) + " um/s, over 90 % of the sample stage's " +
                         formatNumber(vmax) + " um/s");
  }
  const double amax = sampleStageNumber(config, "acceleration_um_s2", 10000.0);
  if (v * v / r > 0.9 * amax) {
    return makeError(ErrorCode::OutOfRange, "period_s=" + formatNumber(period) +
                                                " with radius_um=" + formatNumber(r) + " needs " +
                                                formatNumber(v * v / r) +
                                                " um/s^2, over 90 % of the sample stage's " +
                                                formatNumber(amax) + " um/s^2");
  }
  const FineNominal n = fineNominal(config);
  const double m_max = n.mag_per_zoom * std::max(p.number("zoom_from"), p.number("zoom_to"));
  const double reach_px = (r + 0.6 * p.number("sphere_um")) * m_max / n.pixel_um;
  const double room_px = 0.5 * std::min(n.width, n.height) - 10.0;
  if (reach_px > room_px) {
    return makeError(ErrorCode::OutOfRange,
                     "radius_um=" + formatNumber(r) + ": the sphere's image would reach " +
                         formatNumber(reach_px) +
                         " px from the image centre at M=" + formatNumber(m_max) +
                         ", beyond the fine view's " + formatNumber(room_px) + " px");
  }
  return {};
}

struct Iteration {
  double t_s = 0;
  bool after_stop = false;  ///< the frame was exposed after the zoom motor stopped
  Eigen::Vector2d stage_um = Eigen::Vector2d::Zero();
  Eigen::Vector2d detected_px = Eigen::Vector2d::Zero();
  Eigen::Vector2d predicted_px = Eigen::Vector2d::Zero();
  double prediction_error_px = 0;
  double lambda = 1;
  bool zoom_moving = false;
  double M_est = std::numeric_limits<double>::quiet_NaN();
  double alpha_est_deg = std::numeric_limits<double>::quiet_NaN();
  double M_true = 0;
  double alpha_true_deg = 0;
  Eigen::Matrix<double, 2, 4> P = Eigen::Matrix<double, 2, 4>::Zero();
};

nlohmann::json numberOrNull(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr);
}

constexpr double kStopBand = 0.005;  // converge_frames_after_stop: within 0.5 % of the true M

/// Frames exposed after the zoom motor stopped, up to and including the one from which the
/// estimated M stays within kStopBand of the true M to the end (0: it already was at the stop);
/// nullopt when it never settles there or the zoom never stopped.
template <class Rows>
std::optional<int> convergeFramesAfterStop(const Rows& rows) {
  const int n = static_cast<int>(rows.size());
  int first_after = n;
  for (int k = 0; k < n; ++k) {
    if (rows[static_cast<std::size_t>(k)].after_stop) {
      first_after = k;
      break;
    }
  }
  if (first_after == n) {
    return std::nullopt;
  }
  auto within = [](const auto& r) {
    return std::isfinite(r.M_est) && std::abs(r.M_est - r.M_true) <= kStopBand * r.M_true;
  };
  int first_ok = n;
  for (int k = n - 1; k >= 0 && within(rows[static_cast<std::size_t>(k)]); --k) {
    first_ok = k;
  }
  if (first_ok == n) {
    return std::nullopt;
  }
  return std::max(0, first_ok - first_after + 1);
}

Expected<ExperimentOutcome> runOnlineCalibration(ExperimentContext& ctx) {
  const double zoom_from = ctx.params.number("zoom_from");
  const double zoom_to = ctx.params.number("zoom_to");
  const int change_at = static_cast<int>(ctx.params.integer("change_at"));
  const int frames = static_cast<int>(ctx.params.integer("frames"));
  const double radius_um = ctx.params.number("radius_um");
  const double period_s = ctx.params.number("period_s");
  const double sphere_um = ctx.params.number("sphere_um");

  auto clock = std::make_shared<ManualClock>();
  nlohmann::json cfg = ctx.config;
  if (!cfg.contains("sim") || !cfg["sim"].is_object()) {
    cfg["sim"] = nlohmann::json::object();
  }
  cfg["sim"]["zoom_focus"]["zoom"] = zoom_from;
  auto sw = buildWorkstation(cfg, ctx.seed, clock);
  if (!sw) {
    return sw.error().withContext("online-calibration");
  }
  Workstation& ws = sw->devices;
  sim::SimWorld& w = *sw->world;
  if (!ws.zoomFocus || !ws.cameras.count(kCam) || !ws.stages.count(kStage)) {
    return makeError(
        ErrorCode::InvalidArgument,
        "online-calibration: the workstation has no fine camera, zoom or sample stage");
  }
  std::shared_ptr<Camera> cam = ws.cameras.at(kCam);
  std::shared_ptr<Stage> stage = ws.stages.at(kStage);
  for (const char* other : {"coarse", "side"}) {
    if (auto it = ws.cameras.find(other); it != ws.cameras.end() && it->second->isStreaming()) {
      (void)it->second->stopStream();  // only the fine camera takes part
    }
  }
  auto step = [&](double dt_s) -> Status {
    if (Status s = clock->advance(fromSeconds(dt_s)); !s) {
      return s;
    }
    return ws.advanceTo(clock->now());
  };

  // ---- the scene ------------------------------------------------------------------------------
  w.setToolsVisible(false);
  w.clearDust();
  const sim::CameraTruth ct0 = w.cameraTruth(kCam);
  const double z_um = 0.5 * sphere_um;  // sphere centres: resting on the glass
  const Eigen::Vector2d centre_px(0.5 * (ct0.width - 1), 0.5 * (ct0.height - 1));
  auto c_w = w.worldAtPixel(kCam, centre_px.x(), centre_px.y(), z_um);
  if (!c_w) {
    return makeError(ErrorCode::Internal, "online-calibration: the fine camera does not project");
  }
  const Eigen::Vector2d xy = c_w->head<2>();
  const double far_um = radius_um + 400.0;
  w.setSpheres({sim::SphereSpec{xy.x(), xy.y(), sphere_um},
                sim::SphereSpec{xy.x() + far_um, xy.y(), sphere_um},
                sim::SphereSpec{xy.x() - 0.6 * far_um, xy.y() + 0.8 * far_um, sphere_um}});

  // Focus on the tracked sphere's equator.
  auto focusOnSphere = [&]() -> Status {
    const std::vector<sim::SphereTruth> sp = w.spheres();
    if (sp.empty()) {
      return makeError(ErrorCode::Internal, "online-calibration: the spheres were not placed");
    }
    auto f = w.focusForUm(kCam, {sp[0].x_um, sp[0].y_um, sp[0].z_um});
    if (!f) {
      return makeError(ErrorCode::Internal, "online-calibration: no focus truth");
    }
    auto now = ws.zoomFocus->focusUm();
    if (now && std::abs(*now - *f) < 0.1 * w.cameraTruth(kCam).dof_um) {
      return {};
    }
    return ws.zoomFocus->setFocusUm(*f);
  };
  if (Status s = focusOnSphere(); !s) {
    return s.withContext("online-calibration: focus");
  }

  // ---- the circle: lead-in to its start, then velocity commands --------------------------------
  auto pos0 = stage->positionUm();
  if (!pos0 || pos0->size() < 2) {
    return makeError(ErrorCode::Internal, "online-calibration: no sample stage encoders");
  }
  const std::vector<double> stage0 = *pos0;
  {
    std::vector<double> start = stage0;
    start[0] += radius_um;
    if (Status s = stage->moveAbsoluteUm(start); !s) {
      return s.withContext("online-calibration: moving the sample stage to the circle");
    }
    for (int i = 0;; ++i) {
      if (i > 10000) {
        return makeError(ErrorCode::Timeout,
                         "online-calibration: the sample stage did not reach the circle in 10 s");
      }
      if (Status s = step(0.001); !s) {
        return s;
      }
      auto on = stage->onTarget();
      if (on && *on && !ws.zoomFocus->focusMoving()) {
        break;
      }
    }
  }
  const double omega = 2 * kPi / period_s;
  const Timestamp t_circle = clock->now();
  auto circleCommand = [&]() -> Status {
    // The angular speed ramps up over kRampS (the stage starts at rest), then stays omega.
    const double t = toSeconds(clock->now() - t_circle);
    const double phi = t < kRampS ? 0.5 * omega * t * t / kRampS : omega * (t - 0.5 * kRampS);
    const double w_now = omega * std::min(1.0, t / kRampS);
    auto pos = stage->positionUm();
    if (!pos) {
      return pos.error();
    }
    std::vector<double> v(stage->axisCount(), 0.0);
    const double want_x = stage0[0] + radius_um * std::cos(phi);
    const double want_y = stage0[1] + radius_um * std::sin(phi);
    v[0] = -radius_um * w_now * std::sin(phi) + kPositionGainPerS * (want_x - (*pos)[0]);
    v[1] = radius_um * w_now * std::cos(phi) + kPositionGainPerS * (want_y - (*pos)[1]);
    return stage->setVelocityUmS(v);
  };

  // ---- the estimator and the detector ---------------------------------------------------------
  est::OnlineCalibrationOptions oo;
  oo.pixel_um = cam->pixelSizeUm();
  oo.cx_px = 0.5 * (cam->widthPx() - 1);
  oo.cy_px = 0.5 * (cam->heightPx() - 1);
  oo.lambda = ctx.params.number("lambda");
  oo.lambda_moving = ctx.params.number("lambda_moving");
  oo.hold_updates = static_cast<int>(ctx.params.integer("hold_frames"));
  // The sample stage's play (issue 11) estimated with P from the directions its axes last moved.
  const bool estimate_play = ctx.params.flag("estimate_play");
  oo.play_axes = estimate_play ? 2 : 0;
  est::AxisDirections directions;
  auto oc_or = est::OnlineCalibration::create(oo);
  if (!oc_or) {
    return oc_or.error();
  }
  est::OnlineCalibration& oc = *oc_or;

  // Nominal sphere radius in the image (the config's magnification per zoom, not the truth).
  const FineNominal nominal = fineNominal(ctx.config);
  const double r_from_px = 0.5 * sphere_um * nominal.mag_per_zoom * zoom_from / nominal.pixel_um;
  const double r_to_px = 0.5 * sphere_um * nominal.mag_per_zoom * zoom_to / nominal.pixel_um;
  vision::SphereDetectorParams dp;
  dp.min_radius_px = 0.7 * std::min(r_from_px, r_to_px);
  dp.max_radius_px = 1.3 * std::max(r_from_px, r_to_px);
  const double r_max_px = dp.max_radius_px;
  const double s_nominal = nominal.mag_per_zoom * zoom_from / nominal.pixel_um;  // px per um

  if (ctx.run) {
    std::vector<std::string> cols = {"k",
                                     "t_s",
                                     "stage_x_um",
                                     "stage_y_um",
                                     "u_px",
                                     "v_px",
                                     "predicted_u_px",
                                     "predicted_v_px",
                                     "prediction_error_px",
                                     "lambda",
                                     "zoom_moving",
                                     "M_est",
                                     "M_true",
                                     "alpha_est_deg",
                                     "alpha_true_deg"};
    for (const char* p : {"p11", "p12", "p13", "p14", "p21", "p22", "p23", "p24"}) {
      cols.emplace_back(p);
    }
    if (Status s = ctx.run->startSamples(cols); !s) {
      return s;
    }
  }

  StageHistory history(256);
  std::vector<Iteration> its;
  its.reserve(static_cast<std::size_t>(frames));
  int missed = 0;
  int missed_in_row = 0;
  std::optional<Eigen::Vector2d> last_px;
  std::optional<Eigen::Vector2d> prev_px;
  Timestamp t_zoom_cmd{0};
  std::optional<Timestamp> t_zoom_done;
  bool zoom_commanded = false;
  const double fps = cam->frameRateHz();
  // A bound on the loop: every iteration is one frame period (plus misses).
  const auto max_steps = static_cast<std::int64_t>(
      std::ceil((kLeadInS + (frames + 4.0 * kMaxMissedInRow + 10.0) / fps) * 1000.0));
  for (std::int64_t ms = 0; static_cast<int>(its.size()) < frames; ++ms) {
    if (ms > max_steps) {
      // A camera that failed is why no frame came: name it (a device fault, exit 3).
      if (!cam->isActive()) {
        const Status last = cam->lastError();
        return makeError(last.ok() ? ErrorCode::NotConnected : last.code(),
                         "online-calibration: camera '" + cam->label() + "' failed (state " +
                             std::string(lifecycleStateName(cam->state())) + ")" +
                             (last.ok() ? std::string() : ": " + last.message()));
      }
      return makeError(ErrorCode::Timeout, "online-calibration: " + std::to_string(its.size()) +
                                               " of " + std::to_string(frames) +
                                               " iterations in the simulated time allowed");
    }
    if (Status s = circleCommand(); !s) {
      return s.withContext("online-calibration: circle command");
    }
    if (Status s = step(0.001); !s) {
      return s;
    }
    if (auto pos = stage->positionUm(); pos) {
      history.record(kStage, clock->now(), *pos);
    } else {
      return pos.error().withContext("online-calibration: sample stage encoders");
    }
    if (zoom_commanded && !t_zoom_done && !ws.zoomFocus->zoomMoving()) {
      t_zoom_done = clock->now();
    }
    FramePtr frame = cam->latestFrame();
    if (!frame || toSeconds(frame->timestamp - t_circle) < kLeadInS) {
      continue;
    }
    const int k = static_cast<int>(its.size());
    auto at = history.positionAt(kStage, frame->timestamp);
    if (!at || at->size() < 2) {
      return makeError(ErrorCode::Internal, "online-calibration: no encoders at the frame's time");
    }
    // Detection in a window around the extrapolated position. The first frame: the whole frame,
    // the sphere nearest to where the NOMINAL optics (the config's magnification per zoom, image
    // axes along the stage's) put the sphere that started at the image centre.
    Eigen::Vector2d predicted =
        centre_px + s_nominal * Eigen::Vector2d((*at)[0] - stage0[0], (*at)[1] - stage0[1]);
    cv::Rect roi;
    if (last_px) {
      predicted =
          *last_px + (prev_px ? Eigen::Vector2d(*last_px - *prev_px) : Eigen::Vector2d::Zero());
      const double motion = prev_px ? (*last_px - *prev_px).norm() : 0.0;
      const int half = static_cast<int>(std::ceil(1.5 * r_max_px + 30.0 + motion));
      roi = cv::Rect(static_cast<int>(std::lround(predicted.x())) - half,
                     static_cast<int>(std::lround(predicted.y())) - half, 2 * half + 1,
                     2 * half + 1) &
            cv::Rect(0, 0, frame->image.cols, frame->image.rows);
    }
    auto det = vision::detectSpheres(frame->image, dp, roi);
    if (!det) {
      return det.error().withContext("online-calibration: frame " +
                                     std::to_string(frame->sequence));
    }
    std::optional<Eigen::Vector2d> found;
    for (const vision::Sphere& s : det->spheres) {
      const Eigen::Vector2d c(s.u_px, s.v_px);
      if ((c - predicted).norm() <= (last_px ? 2.0 * r_max_px : 4.0 * r_max_px) &&
          (!found || (c - predicted).norm() < (*found - predicted).norm())) {
        found = c;
      }
    }
    if (!found) {
      ++missed;
      if (++missed_in_row > kMaxMissedInRow) {
        return makeError(ErrorCode::Internal,
                         "online-calibration: the sphere was not detected in " +
                             std::to_string(missed_in_row) + " frames in a row (iteration " +
                             std::to_string(k) + ")");
      }
      prev_px.reset();  // no velocity across a gap
      continue;
    }
    missed_in_row = 0;
    prev_px = last_px;
    last_px = found;
    oc.setZoomMoving(ws.zoomFocus->zoomMoving());
    const Eigen::Vector3d enc((*at)[0], (*at)[1], 0.0);
    auto st = oc.update(enc, *found, directions.update(enc, oo.play_axes));
    if (!st) {
      return st.error().withContext("online-calibration: iteration " + std::to_string(k));
    }
    Iteration it;
    it.t_s = toSeconds(frame->timestamp - t_circle) - kLeadInS;
    it.after_stop = t_zoom_done && frame->timestamp >= *t_zoom_done;
    it.stage_um = {(*at)[0], (*at)[1]};
    it.detected_px = *found;
    it.predicted_px = st->predicted_px;
    it.prediction_error_px = st->prediction_error_px;
    it.lambda = st->lambda;
    it.zoom_moving = oc.zoomMoving();
    it.P = oc.projection();
    if (auto d = oc.decompose(); d) {
      it.M_est = d->M;
      it.alpha_est_deg = d->alpha_deg;
    }
    const nlohmann::json truth = w.frameTruthJson(kCam, frame->sequence);
    if (truth.is_null()) {
      return makeError(ErrorCode::Internal,
                       "online-calibration: no truth for frame " + std::to_string(frame->sequence));
    }
    it.M_true = truth["camera"]["M"].get<double>();
    it.alpha_true_deg = truth["camera"]["alpha_deg"].get<double>();
    if (ctx.run) {
      std::vector<double> row = {double(k),
                                 it.t_s,
                                 it.stage_um.x(),
                                 it.stage_um.y(),
                                 it.detected_px.x(),
                                 it.detected_px.y(),
                                 it.predicted_px.x(),
                                 it.predicted_px.y(),
                                 it.prediction_error_px,
                                 it.lambda,
                                 it.zoom_moving ? 1.0 : 0.0,
                                 it.M_est,
                                 it.M_true,
                                 it.alpha_est_deg,
                                 it.alpha_true_deg};
      for (int i = 0; i < 8; ++i) {
        row.push_back(it.P(i / 4, i % 4));
      }
      if (Status s = ctx.run->appendSample(row); !s) {
        return s;
      }
    }
    its.push_back(it);
    if (k == change_at) {
      if (Status s = ws.zoomFocus->setZoom(zoom_to); !s) {
        return s.withContext("online-calibration: zoom");
      }
      zoom_commanded = true;
      t_zoom_cmd = clock->now();
      if (ctx.run) {
        (void)ctx.run->appendEvent({{"t_s", it.t_s},
                                    {"type", "zoom_command"},
                                    {"iteration", k},
                                    {"zoom_from", zoom_from},
                                    {"zoom_to", zoom_to}});
      }
    }
    if (Status s = focusOnSphere(); !s) {
      return s.withContext("online-calibration: focus");
    }
    if (ctx.progress) {
      ctx.progress(double(k + 1) / frames, "iteration " + std::to_string(k + 1));
    }
  }
  (void)stage->halt();

  // ---- metrics ----------------------------------------------------------------------------------
  const int n = static_cast<int>(its.size());
  auto within = [](const Iteration& it) {
    return std::isfinite(it.M_est) &&
           std::abs(it.M_est - it.M_true) <= kConvergeTolerance * it.M_true;
  };
  int first_ok = n;  // the first iteration from which every later one is within tolerance
  for (int k = n - 1; k > change_at && within(its[static_cast<std::size_t>(k)]); --k) {
    first_ok = k;
  }
  const bool converged = first_ok < n;
  const double converge_steps =
      converged ? double(first_ok - change_at) : std::numeric_limits<double>::quiet_NaN();
  const std::optional<int> after_stop = convergeFramesAfterStop(its);
  double final_err = 0.0;
  double final_max = 0.0;
  for (int k = n - kFinalWindow; k < n; ++k) {
    final_err += its[static_cast<std::size_t>(k)].prediction_error_px;
    final_max = std::max(final_max, its[static_cast<std::size_t>(k)].prediction_error_px);
  }
  final_err /= kFinalWindow;
  const Iteration& last = its.back();
  const double mag_err_pct = 100.0 * std::abs(last.M_est - last.M_true) / last.M_true;
  const double alpha_err =
      std::abs(std::remainder(last.alpha_est_deg - last.alpha_true_deg, 360.0));
  double after_max = 0.0;  // the largest M error once converged
  for (int k = first_ok; k < n; ++k) {
    const Iteration& it = its[static_cast<std::size_t>(k)];
    after_max = std::max(after_max, 100.0 * std::abs(it.M_est - it.M_true) / it.M_true);
  }

  ExperimentOutcome out;
  out.metrics = {
      {"converge_steps", numberOrNull(converge_steps)},
      {"converge_time_s", numberOrNull(converge_steps / fps)},
      {"converge_frames_after_stop", after_stop ? nlohmann::json(*after_stop) : nullptr},
      {"final_prediction_error_px", final_err},
      {"final_prediction_error_max_px", final_max},
      {"magnification_error_pct", numberOrNull(mag_err_pct)},
      {"magnification_error_max_after_converge_pct", numberOrNull(after_max)},
      {"alpha_error_deg", numberOrNull(alpha_err)},
      {"M_final", numberOrNull(last.M_est)},
      {"zoom_move_s", t_zoom_done ? numberOrNull(toSeconds(*t_zoom_done - t_zoom_cmd)) : nullptr},
      {"missed_frames", missed},
      {"iterations", n}};
  if (estimate_play) {
    const Eigen::VectorXd b = oc.playUm();
    out.metrics["play_um"] = {b(0), b(1)};
  }
  const sim::CameraTruth ct = w.cameraTruth(kCam);
  out.ground_truth = {
      {"M_before", its[static_cast<std::size_t>(change_at)].M_true},
      {"M_after", last.M_true},
      {"pixel_um", ct.pixel_um},
      {"alpha_deg", ct.alpha_deg},
      {"beta_deg", ct.beta_deg},
      {"gamma_deg", ct.gamma_deg},
      {"zoom_from", zoom_from},
      {"zoom_to", zoom_to},
      {"change_at", change_at},
      {"fps", fps},
      {"radius_um", radius_um},
      {"period_s", period_s},
      {"convention",
       "P maps sample-stage encoders (um) to px relative to the image centre ((w-1)/2, (h-1)/2); "
       "R = Rz(alpha) Ry(beta) Rx(gamma)"}};
  out.passed = converged && final_err <= 0.2;
  return out;
}

// ---- mode servo-during-zoom ---------------------------------------------------------------------
// The engine's online recalibration (app/session/OnlineRecalibration.h) on the session's own
// data: the probe tip (found by its image search) and the probe stage's encoders. The session's
// Jacobian is measured by its bootstrap at zoom_from; a servo step of step_px along x (centred in
// the view) starts, and zoom_at_s after its start the zoom is commanded to zoom_to. The calibration
// keeper's zoom-ratio scaling is off (session.zoomed_cameras = []) so that only the online
// estimate adapts the Jacobian; the same run with session.online_calibration = false is the fixed
// calibration it is compared with (same seed, same bootstrap).

struct ZoomServoRow {
  double t_s = 0;
  double error_px = 0;      ///< the TRUE tip's distance to the target
  bool after_stop = false;  ///< a new frame exposed after the zoom drive reported it stopped
  bool new_frame = false;
  bool zoom_moving = false;
  double M_est = std::numeric_limits<double>::quiet_NaN();  ///< online.M
  double M_sd = std::numeric_limits<double>::quiet_NaN();
  double M_true = 0;
  double prediction_error_px = std::numeric_limits<double>::quiet_NaN();
};

struct ZoomServoRun {
  std::vector<ZoomServoRow> rows;
  std::optional<double> t_zoom_cmd_s, t_stop_s;
  ImageJacobian j_before, j_before_true, j_after, j_after_true;
  int converged_events = 0;
  std::optional<int> converged_frames_event;
  std::string task_message;
};

double jacobianErrorPct(const ImageJacobian& j, const ImageJacobian& truth) {
  return 100.0 * (j.leftCols(2) - truth.leftCols(2)).norm() / truth.leftCols(2).norm();
}

Expected<ZoomServoRun> runZoomServo(ExperimentContext& ctx, bool online) {
  const double zoom_from = ctx.params.number("zoom_from");
  const double zoom_to = ctx.params.number("zoom_to");
  const double step = ctx.params.number("step_px");
  const double zoom_at = ctx.params.number("zoom_at_s");
  const double timeout = ctx.params.number("timeout_s");
  const FineNominal nominal = fineNominal(ctx.config);
  const Eigen::Vector2d centre(0.5 * (nominal.width - 1), 0.5 * (nominal.height - 1));
  const Eigen::Vector2d start = centre - Eigen::Vector2d(0.5 * step, 0.0);
  std::vector<PointPx> path;
  for (double d = 0.0; d <= step; d += 5.0) {
    path.push_back({d, 0.0});
  }
  const std::size_t n_step = path.size();  // then the bootstrap's, at zoom_from only
  for (double du : {-25.0, 0.0, 25.0}) {   // the bootstrap's small moves
    for (double dv : {-25.0, 0.0, 25.0}) {
      path.push_back({du, dv});
    }
  }
  SimBenchOptions bo;
  bo.zoom = zoom_from;
  bo.only_tick_camera = true;
  bo.run = online ? ctx.run : nullptr;
  bo.config_patch = {
      {"session", {{"zoomed_cameras", nlohmann::json::array()}, {"online_calibration", online}}}};
  // The start: the nearest to the wanted one from which the tracking window (and 10 px) stays in
  // the view and clear of spheres along the path, at both zooms (a sphere in the window can
  // corrupt the tip's edge fit; 30 px of clearance let the 4x window hold one). The zoom scales
  // the image about its centre by ratio, so a start shifted by D at zoom_from is shifted by ratio D
  // at zoom_to: each candidate is checked at both zooms as it is (the tip where the zoom takes it,
  // at every point of the path, and the same px path that the servo then drives it along), not the
  // wanted start's path translated.
  const double ratio = zoom_to / zoom_from;
  const std::size_t n_path = path.size();
  Eigen::Vector2d placed_start = start;
  const double clear_um = ctx.params.number("clear_um");
  bo.scene = [&](sim::SimWorld& w) -> Status {
    const sim::CameraTruth cam = w.cameraTruth("fine");
    // clear_um: the spheres whose edge lies within clear_um of the point the view's centre sees
    // on the slide are taken off it first (an operator clearing room round the tool; 0: the
    // slide as configured).
    if (clear_um > 0.0) {
      auto c = w.worldAtPixel("fine", centre.x(), centre.y(), cam.focus_z_um);
      if (!c) {
        return makeError(ErrorCode::Internal, "online-calibration: no slide point at the centre");
      }
      std::vector<sim::SphereSpec> keep;
      for (const sim::SphereTruth& sp : w.spheres()) {
        if (std::hypot(sp.x_um - c->x(), sp.y_um - c->y()) - 0.5 * sp.diameter_um > clear_um) {
          keep.push_back({sp.x_um, sp.y_um, sp.diameter_um});
        }
      }
      w.setSpheres(keep);
    }
    std::vector<std::pair<Eigen::Vector2d, double>> discs;  // at zoom_from: centre, radius (px)
    for (const sim::SphereTruth& sp : w.spheres()) {
      if (auto c = w.projectUnbounded("fine", {sp.x_um, sp.y_um, sp.z_um})) {
        discs.push_back({Eigen::Vector2d(c->u_px, c->v_px), 0.5 * sp.diameter_um / cam.um_per_px});
      }
    }
    // The tracking window inside the view, as servo-step keeps it, and clear of the spheres.
    const double edge_from = probeRoiHalfPx(zoom_from) + 10.0;
    const double edge_to = probeRoiHalfPx(zoom_to) + 10.0;
    // q: an image point at the zoom whose scale against zoom_from is r.
    auto inView = [&](const Eigen::Vector2d& q, double edge) {
      return q.x() > edge && q.y() > edge && q.x() < cam.width - edge && q.y() < cam.height - edge;
    };
    auto clearAt = [&](const Eigen::Vector2d& q, double r, double edge) {
      if (!inView(q, edge)) {
        return false;
      }
      return std::all_of(discs.begin(), discs.end(), [&](const auto& d) {
        return (q - (centre + r * (d.first - centre))).norm() > r * d.second + edge;
      });
    };
    auto fits = [&](const Eigen::Vector2d& c) {
      for (std::size_t i = 0; i < n_path; ++i) {
        const Eigen::Vector2d q = c + Eigen::Vector2d(path[i].u_px, path[i].v_px);
        if (!clearAt(q, 1.0, edge_from)) {
          return false;
        }
        if (i >= n_step) {
          continue;
        }
        const Eigen::Vector2d scaled = centre + ratio * (q - centre);
        // Where the zoom takes the tip: the spheres scale with it (a point clear of them at
        // zoom_from is ratio times as clear there), but the view does not.
        if (!inView(scaled, edge_to) || !clearAt(q, ratio, edge_to)) {
          return false;
        }
        for (double f : {0.25, 0.5, 0.75}) {  // from where the zoom put it back to the px path
          if (!clearAt(scaled + f * (q - scaled), ratio, edge_to)) {
            return false;
          }
        }
      }
      return true;
    };
    bool found = fits(start);
    for (double r = 5.0; !found && r < 0.5 * cam.height; r += 5.0) {
      const int n = std::max(8, static_cast<int>(2.0 * kPi * r / 5.0));
      for (int k = 0; k < n && !found; ++k) {
        const Eigen::Vector2d c =
            start + r * Eigen::Vector2d(std::cos(2 * kPi * k / n), std::sin(2 * kPi * k / n));
        if (fits(c)) {
          placed_start = c;
          found = true;
        }
      }
    }
    if (!found) {
      return makeError(ErrorCode::InvalidArgument,
                       "online-calibration: no start in the fine view from which the tracking "
                       "window (and 10 px: " +
                           formatNumber(edge_from) + " px at zoom " + formatNumber(zoom_from) +
                           ", " + formatNumber(edge_to) + " px at zoom " + formatNumber(zoom_to) +
                           ") stays in the view and clear of spheres along the step's path (" +
                           std::to_string(discs.size()) +
                           " spheres on the slide; --set clear_um clears room round the centre)");
    }
    auto placed = placeProbeTipClear(w, {placed_start.x(), placed_start.y()}, 0.0, {}, zoom_from);
    return placed ? Status() : placed.error();
  };
  auto bench = openSimBench(ctx.config, ctx.seed, bo);
  if (!bench) {
    return bench.error();
  }
  SimBench& b = *bench;
  auto j = b.session->ensureJacobian("fine", "probe");
  if (!j) {
    return j.error().withContext("online-calibration: the session's Jacobian");
  }
  ZoomServoRun r;
  r.j_before = *j;
  r.j_before_true = trueProbeJacobian(*b.world);
  auto t0 = b.truthTipPx();
  if (!t0) {
    return makeError(ErrorCode::Internal, "online-calibration: the tip is not in the fine view");
  }
  const Eigen::Vector2d target = Eigen::Vector2d(t0->u_px, t0->v_px) + Eigen::Vector2d(step, 0.0);
  // Half a second with the tip still after the bootstrap (the online estimate anchors on it), in
  // both variants alike.
  if (Status s = b.session->tick(15); !s) {
    return s;
  }
  std::optional<double> t_servo0;
  bool zoom_sent = false;
  bool seen_moving = false;
  double prev_state = -1.0;
  RunToEndOptions ro;
  ro.progress = [&](double f, const std::string&) {
    if (ctx.progress) {
      ctx.progress(0.5 * f + (online ? 0.0 : 0.5), online ? "servo, online" : "servo, fixed");
    }
  };
  ro.on_tick = [&](const Snapshot& snap) -> Status {
    if (snap.task.phase != TaskPhase::Running || !snap.task.telemetry.count("target_u_px")) {
      return {};
    }
    if (!t_servo0) {
      t_servo0 = snap.t_s;
    }
    if (!zoom_sent && snap.t_s - *t_servo0 >= zoom_at - 1e-9) {
      b.engine().pushCommand(SetZoomCommand{zoom_to});
      zoom_sent = true;
      r.t_zoom_cmd_s = snap.t_s;
    }
    ZoomServoRow row;
    row.t_s = snap.t_s;
    auto tip = b.truthTipPx();
    row.error_px = tip ? (Eigen::Vector2d(tip->u_px, tip->v_px) - target).norm() : 1e9;
    row.zoom_moving = snap.optics && snap.optics->zoom_moving;
    seen_moving = seen_moving || (r.t_zoom_cmd_s && row.zoom_moving);
    if (seen_moving && !row.zoom_moving && !r.t_stop_s) {
      r.t_stop_s = snap.t_s;
    }
    auto cam = snap.cameras.find("fine");
    row.new_frame = cam != snap.cameras.end() && cam->second.new_this_tick && cam->second.frame;
    row.after_stop =
        row.new_frame && r.t_stop_s && toSeconds(cam->second.frame->timestamp) >= *r.t_stop_s;
    auto est = [&](const char* k) {
      auto it = snap.estimators.find(std::string("online.") + k);
      return it == snap.estimators.end() ? std::numeric_limits<double>::quiet_NaN() : it->second;
    };
    // An install: the state turns converged (1 -> 2); the frames it took after the stop.
    const double state = est("state");
    if (prev_state == 1.0 && state == 2.0) {
      ++r.converged_events;
      r.converged_frames_event = static_cast<int>(est("frames_after_stop"));
    }
    prev_state = state;
    row.M_est = est("M");
    row.M_sd = est("M_sd");
    row.prediction_error_px = est("prediction_error_px");
    row.M_true = b.world->cameraTruth("fine").M;
    r.rows.push_back(row);
    return {};
  };
  auto st = b.session->run("servo",
                           {{"u_px", target.x()},
                            {"v_px", target.y()},
                            {"finish_when_settled", false},
                            {"timeout_s", timeout}},
                           ro);
  if (!st) {
    return st.error();
  }
  if (Status s = safetyStatus(*b.engine().latestSnapshot()); !s) {
    return s;
  }
  r.task_message = st->message;
  auto snap = b.engine().latestSnapshot();
  auto ja = snap->jacobians.find({"fine", "probe"});
  r.j_after = ja != snap->jacobians.end() ? ja->second : r.j_before;
  r.j_after_true = trueProbeJacobian(*b.world);
  return r;
}

/// Seconds after the zoom stopped until the true error stays within tol_px to the end (0: it held
/// all along); nullopt when it never does or the zoom never stopped.
std::optional<double> settleAfterStop(const ZoomServoRun& r, double tol_px) {
  if (!r.t_stop_s || r.rows.empty()) {
    return std::nullopt;
  }
  std::optional<double> t_in;
  for (auto it = r.rows.rbegin(); it != r.rows.rend() && it->error_px <= tol_px; ++it) {
    t_in = it->t_s;
  }
  if (!t_in) {
    return std::nullopt;
  }
  return std::max(0.0, *t_in - *r.t_stop_s);
}

double maxErrorAfterStop(const ZoomServoRun& r) {
  double m = 0.0;
  for (const auto& row : r.rows) {
    if (r.t_stop_s && row.t_s >= *r.t_stop_s) {
      m = std::max(m, row.error_px);
    }
  }
  return m;
}

Expected<ExperimentOutcome> runServoDuringZoom(ExperimentContext& ctx) {
  auto on = runZoomServo(ctx, true);
  if (!on) {
    return on.error().withContext("online-calibration (online)");
  }
  auto fixed = runZoomServo(ctx, false);
  if (!fixed) {
    return fixed.error().withContext("online-calibration (fixed calibration)");
  }
  constexpr double kTolPx = 1.0;
  const auto settle_on = settleAfterStop(*on, kTolPx);
  const auto settle_fixed = settleAfterStop(*fixed, kTolPx);
  // The online estimate of M, frame by frame after the stop (converge_frames_after_stop).
  std::vector<Iteration> m_rows;
  double pred_sum = 0.0;
  int pred_n = 0;
  for (const auto& row : on->rows) {
    if (!row.new_frame) {
      continue;
    }
    Iteration it;
    it.t_s = row.t_s;
    it.after_stop = row.after_stop;
    it.M_est = row.M_est;
    it.M_true = row.M_true;
    m_rows.push_back(it);
  }
  const std::size_t tail = std::min<std::size_t>(kFinalWindow, on->rows.size());
  for (std::size_t i = on->rows.size() - tail; i < on->rows.size(); ++i) {
    if (on->rows[i].new_frame && std::isfinite(on->rows[i].prediction_error_px)) {
      pred_sum += on->rows[i].prediction_error_px;
      ++pred_n;
    }
  }
  const auto conv = convergeFramesAfterStop(m_rows);
  const ZoomServoRow& last = on->rows.back();
  auto json = [](const std::optional<double>& v) {
    return v ? nlohmann::json(*v) : nlohmann::json(nullptr);
  };
  ExperimentOutcome out;
  out.metrics = {
      {"settle_after_stop_s", json(settle_on)},
      {"max_error_after_stop_px", maxErrorAfterStop(*on)},
      {"final_error_px", on->rows.back().error_px},
      {"fixed_settle_after_stop_s", json(settle_fixed)},
      {"fixed_max_error_after_stop_px", maxErrorAfterStop(*fixed)},
      {"fixed_final_error_px", fixed->rows.back().error_px},
      {"converge_frames_after_stop", conv ? nlohmann::json(*conv) : nullptr},
      {"online_installs", on->converged_events},
      {"install_frames_after_stop", on->converged_frames_event
                                        ? nlohmann::json(*on->converged_frames_event)
                                        : nlohmann::json(nullptr)},
      {"M_final", numberOrNull(last.M_est)},
      {"M_sd_final", numberOrNull(last.M_sd)},
      {"magnification_error_pct",
       numberOrNull(100.0 * std::abs(last.M_est - last.M_true) / last.M_true)},
      {"final_prediction_error_px",
       pred_n > 0 ? nlohmann::json(pred_sum / pred_n) : nlohmann::json(nullptr)},
      {"jacobian_error_pct", jacobianErrorPct(on->j_after, on->j_after_true)},
      {"jacobian_error_before_pct", jacobianErrorPct(on->j_before, on->j_before_true)},
      {"fixed_jacobian_error_pct", jacobianErrorPct(fixed->j_after, fixed->j_after_true)},
      {"zoom_move_s", on->t_stop_s && on->t_zoom_cmd_s
                          ? nlohmann::json(*on->t_stop_s - *on->t_zoom_cmd_s)
                          : nlohmann::json(nullptr)}};
  out.ground_truth = {{"M_before", on->rows.front().M_true},
                      {"M_after", last.M_true},
                      {"jacobian_true_before_px_per_um", jacobianToJson(on->j_before_true)},
                      {"jacobian_true_after_px_per_um", jacobianToJson(on->j_after_true)},
                      {"jacobian_online_px_per_um", jacobianToJson(on->j_after)},
                      {"jacobian_fixed_px_per_um", jacobianToJson(fixed->j_after)},
                      {"tolerance_px", kTolPx},
                      {"zoom_from", ctx.params.number("zoom_from")},
                      {"zoom_to", ctx.params.number("zoom_to")}};
  if (ctx.run) {
    if (Status s =
            ctx.run->writeJson("servo-during-zoom.json",
                               {{"metrics", out.metrics}, {"ground_truth", out.ground_truth}});
        !s) {
      return s;
    }
  }
  out.passed = settle_on.has_value() && on->converged_events > 0;
  return out;
}

Expected<ExperimentOutcome> runOnlineCalibrationMode(ExperimentContext& ctx) {
  if (ctx.params.text("mode") == "servo-during-zoom") {
    return runServoDuringZoom(ctx);
  }
  return runOnlineCalibration(ctx);
}
}  // namespace

void registerOnlineCalibrationExperiment(ExperimentRegistry& registry) {
  Experiment e;
  e.name = "online-calibration";
  e.summary = "online RLS projection estimate on a circling sphere through a zoom step (5.2.2)";
  e.params = {
      {"mode",
       ParamType::Text,
       "circle",
       0,
       0,
       {"circle", "servo-during-zoom"},
       "",
       "circle: the thesis's 5.2.2 (a sphere circling on the sample stage, the full projection "
       "RLS); servo-during-zoom: a servo step of the probe while the zoom turns, the engine's "
       "online recalibration against a fixed calibration"},
      {"step_px", ParamType::Number, 100.0, 5.0, 600.0, {}, "px", "servo-during-zoom: the step"},
      {"clear_um",
       ParamType::Number,
       0.0,
       0.0,
       5000.0,
       {},
       "um",
       "servo-during-zoom: the spheres within this of the view's centre on the slide are taken "
       "off first, room for a step that must stay clear of them at a high zoom (0: the slide as "
       "configured)"},
      {"zoom_at_s",
       ParamType::Number,
       0.1,
       0.0,
       10.0,
       {},
       "s",
       "servo-during-zoom: the zoom command after the servo's start"},
      {"timeout_s",
       ParamType::Number,
       3.0,
       0.5,
       60.0,
       {},
       "s",
       "servo-during-zoom: how long the servo runs (it holds the target to the end)"},
      {"zoom_from",
       ParamType::Number,
       0.9,
       0.1,
       100.0,
       {},
       "",
       "zoom before the change (M = 1.2 zoom)"},
      {"zoom_to", ParamType::Number, 1.2, 0.1, 100.0, {}, "", "zoom after the change"},
      {"change_at", ParamType::Integer, 50, 1, 100000, {}, "", "iteration of the zoom command"},
      {"frames", ParamType::Integer, 130, 2, 100000, {}, "", "iterations (frames used) in all"},
      {"radius_um",
       ParamType::Number,
       200.0,
       1.0,
       5000.0,
       {},
       "um",
       "circle radius of the sample stage"},
      {"period_s", ParamType::Number, 1.0, 0.05, 1000.0, {}, "s", "circle period"},
      {"sphere_um", ParamType::Number, 70.0, 8.0, 200.0, {}, "um", "sphere diameter"},
      {"lambda", ParamType::Number, 0.95, 0.01, 1.0, {}, "", "forgetting factor, optics still"},
      {"lambda_moving",
       ParamType::Number,
       0.5,
       0.01,
       1.0,
       {},
       "",
       "forgetting factor while the zoom turns (and hold_frames after)"},
      {"hold_frames",
       ParamType::Integer,
       8,
       0,
       1000,
       {},
       "",
       "updates at lambda_moving after the zoom stopped: frames exposed while it turned are still "
       "arriving, and the short memory then forgets what the estimate lagged behind"},
      {"estimate_play",
       ParamType::Bool,
       true,
       0.0,
       0.0,
       {},
       "",
       "estimate the sample stage's play (backlash) per axis with P from the direction each axis "
       "last moved (false: the thesis's P alone, which the play on a circle tilts by ~b / 2r)"},
  };
  e.validate = validateOnlineCalibration;
  e.run = runOnlineCalibrationMode;
  (void)registry.add(std::move(e));
}

}  // namespace umanip
