// SPDX-License-Identifier: GPL-3.0-or-later
// Experiment "embryo-compress" (thesis 5.2.3, model 4.40). Metrics: k1_uN_per_um, k2_uN_per_um3,
// b_uN_s_per_um, m_uN_s2_per_um (null when the fit reports m unobservable, as it is under the
// thesis's constant-speed loading), their relative errors against the simulator's truth in percent
// (k1_error_pct, k2_error_pct, b_error_pct, m_error_pct; null when the parameter is unobservable
// or its truth is 0), force_rms_uN (the model's force reconstruction against the measured force,
// over the fitted samples), force_error_pct (the variant's reconstruction of the whole cycle,
// 100 rms(F - F_hat) / rms(F), as 5.2.3 reports it), thesis_force_error_pct (the thesis's method,
// raw differences and all four parameters, on the same cycle and variant), peak_force_uN (the
// simulator's true largest membrane force), limit_overshoot_uN (how far that went past
// max_force_uN; 0 if not), max_force_uN (along the push, the task's tick means),
// max_indentation_um, time_s (simulated time of the task: baseline, approach, compression, return),
// samples (ticks recorded). With --out the engine's samples.csv carries the simulator's true
// indentation and membrane force per tick, and compression.csv the task's record (one row a tick)
// with the model's force. The fine camera renders 160 x 120 frames in this experiment
// (EmbryoRigOptions): it only paces the 30 Hz tick.
#include "app/experiments/EmbryoExperiment.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <iomanip>
#include <limits>

#include "app/experiments/SimBench.h"
#include "core/engine/Engine.h"
#include "core/engine/RunFolder.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

/// Safety thresholds of the probe sensor as fractions of its range (as the servo rig's): the
/// task's max force must stay below the stop.
constexpr double kWarnFraction = 0.7;
constexpr double kStopFraction = 0.8;

double simNumber(const nlohmann::json& config, const std::string& ptr, double def) {
  const auto p = nlohmann::json::json_pointer(ptr);
  return config.contains(p) && config.at(p).is_number() ? config.at(p).get<double>() : def;
}

}  // namespace

Expected<EmbryoRun> runEmbryoCompression(const nlohmann::json& config, std::uint64_t seed,
                                         const EmbryoRigOptions& opt) {
  // The push direction: the probe's own horizontal direction (so the load is along the probe).
  const std::vector<double> axis = probeSensingAxis(config);
  Eigen::Vector2d u(axis[0], axis[1]);
  if (u.norm() < 1e-6) {
    return makeError(ErrorCode::InvalidArgument,
                     "embryo rig: the probe's sensing axis is vertical: it cannot push sideways");
  }
  u.normalize();
  sim::EmbryoSpec e = opt.embryo;
  const double R = 0.5 * e.diameter_um;
  const double rc = simNumber(config, "/sim/probe/contact_radius_um", 3.0);
  const bool vision = !opt.task.vision_camera.empty();
  if (vision && opt.task.vision_camera != "fine") {
    return makeError(
        ErrorCode::InvalidArgument,
        "embryo rig: vision tracks the fine camera only, not '" + opt.task.vision_camera + "'");
  }
  Eigen::Vector2d c(e.x_um, e.y_um);
  Eigen::Vector2d tip_xy = c - (R + rc + opt.gap_um) * u;

  EmbryoRun run;
  SimBenchOptions bo;
  bo.run = opt.run;
  bo.only_tick_camera = true;
  bo.find_probe_tip = false;  // the compression uses the force sensor and the encoders only
  const bool align = opt.align;
  // The horizontal normal to the push (the alignment's sideways direction).
  const Eigen::Vector2d nrm(-u.y(), u.x());
  if (align) {
    // The alignment sees the whole chorion in the fine view and the side view: every camera
    // renders, the fine one at its full size.
    bo.only_tick_camera = false;
    bo.find_probe_tip = true;
    bo.zoom = opt.vision_zoom;
    bo.config_patch = {{"sim", {{"zoom_focus", {{"focus_um", R}}}}}};
  } else if (vision) {
    // The frames are tracked: a real image of the contact and the yolk, in focus at the equator.
    bo.find_probe_tip = true;
    bo.zoom = opt.vision_zoom;
    bo.config_patch = {
        {"sim",
         {{"cameras",
           {{"fine", {{"width", opt.vision_width_px}, {"height", opt.vision_height_px}}}}},
          {"zoom_focus", {{"focus_um", R}}}}}};
  } else if (opt.tick_camera_width_px > 0 && opt.tick_camera_height_px > 0) {
    bo.config_patch = {
        {"sim",
         {{"cameras",
           {{"fine",
             {{"width", opt.tick_camera_width_px}, {"height", opt.tick_camera_height_px}}}}}}}};
  }
  // Encoders only, learning the play: the tip is found (at the view's centre, in focus at the
  // equator) and tracked; the small frames still do.
  const bool play_rig = opt.learn_play && !vision && !align;
  if (play_rig) {
    bo.find_probe_tip = true;
    bo.config_patch["sim"]["zoom_focus"]["focus_um"] = R;
  }
  bo.scene = [&](sim::SimWorld& w) -> Status {
    w.clearDust();
    w.setSpheres({});  // an embryo in a dish, no beads under it
    if (align) {
      // The embryo at the fine view's centre (at the equator's height).
      const sim::CameraTruth cam = w.cameraTruth("fine");
      auto centre = w.worldAtPixel("fine", 0.5 * (cam.width - 1), 0.5 * (cam.height - 1), R);
      if (!centre) {
        return makeError(ErrorCode::Internal, "embryo rig: the fine view's centre is not found");
      }
      c = centre->head<2>();
      tip_xy = c - (R + rc + opt.gap_um) * u + opt.misalign_side_um * nrm;
      e.x_um = c.x();
      e.y_um = c.y();
    } else if (vision) {
      // Where the embryo goes: the contact point vision_contact_offset of the view's smaller
      // half-size from the view's centre (at the equator's height), toward the probe.
      const sim::CameraTruth cam = w.cameraTruth("fine");
      auto centre = w.worldAtPixel("fine", 0.5 * (cam.width - 1), 0.5 * (cam.height - 1), R);
      if (!centre) {
        return makeError(ErrorCode::Internal, "embryo rig: the fine view's centre is not found");
      }
      const double half_um = 0.5 * std::min(cam.width, cam.height) * cam.um_per_px;
      c = centre->head<2>() + (R - opt.vision_contact_offset * half_um) * u;
      tip_xy = c - (R + rc + opt.gap_um) * u;
      e.x_um = c.x();
      e.y_um = c.y();
    } else if (play_rig) {
      // The tip at the view's centre (at the equator's height), the embryo beyond it (a config's
      // own embryo goes until then: the dish comes under the probe after the play was learnt).
      w.setEmbryo(std::nullopt);
      const sim::CameraTruth cam = w.cameraTruth("fine");
      auto centre = w.worldAtPixel("fine", 0.5 * (cam.width - 1), 0.5 * (cam.height - 1), R);
      if (!centre) {
        return makeError(ErrorCode::Internal, "embryo rig: the fine view's centre is not found");
      }
      tip_xy = centre->head<2>();
      c = tip_xy + (R + rc + opt.gap_um) * u;
      e.x_um = c.x();
      e.y_um = c.y();
    }
    e.x_um += opt.embryo_offset_um * u.x();
    e.y_um += opt.embryo_offset_um * u.y();
    if (!vision && !align && !play_rig) {
      w.setEmbryo(e);  // with vision, the alignment or the play: after the tips were found (below)
    }
    if (Status s =
            w.placeProbeTipUm({tip_xy.x(), tip_xy.y(), R + (align ? opt.misalign_z_um : 0.0)});
        !s) {
      return s.withContext("embryo rig: placing the probe tip at the embryo's equator");
    }
    return {};
  };
  bo.extra_truth = [](const Snapshot&, const sim::SimWorld& w) -> std::map<std::string, double> {
    const sim::ContactTruth ct = w.contact();
    return {{"truth.indentation_um", ct.embryo_indentation_um},
            {"truth.membrane_force_uN", ct.embryo_force_uN}};
  };
  const double range = simNumber(config, "/sim/force/probe/range_uN", 2000.0);
  run.force_range_uN = range;
  run.force_stop_uN = kStopFraction * range;
  SafetyConfig safety;
  safety.force["probe"] = {kWarnFraction * range, run.force_stop_uN, "probe", 20.0};
  bo.safety = safety;
  auto bench = openSimBench(config, seed, bo);
  if (!bench) {
    return bench.error().withContext("embryo rig");
  }
  SimBench& b = *bench;
  Workstation& ws = b.session->devices();
  if (!ws.forceSensors.count("probe") || !ws.stages.count("probe")) {
    return makeError(ErrorCode::InvalidArgument,
                     "embryo rig: no probe stage or probe force sensor");
  }
  if (Status s = b.session->tick(2); !s) {
    return s;
  }
  auto snap = b.engine().latestSnapshot();
  auto st = snap->stages.find("probe");
  if (st == snap->stages.end()) {
    return makeError(ErrorCode::Internal, "embryo rig: the probe stage cannot be read");
  }
  run.start_um = st->second.position_um;
  // The play (learn_play): the compression's own strokes (CompressConfig::learn_play) away from
  // the membrane and back, in view, before its baseline; they need the session's Jacobian of the
  // fine view, measured here before the dish with the embryo goes under the probe (its bootstrap
  // steps the tip some tens of um each way, which would press the membrane).
  if (play_rig) {
    if (auto j = b.session->ensureJacobian("fine", "probe"); !j) {
      return j.error().withContext("embryo rig: the fine camera's Jacobian");
    }
    b.world->setEmbryo(e);
    if (Status s = b.session->tick(2); !s) {
      return s;
    }
    snap = b.engine().latestSnapshot();
    run.start_um = snap->stages.at("probe").position_um;
  }
  if (align) {
    // The tips are found in both views before the dish with the embryo goes under the probe (as
    // with vision: the searches in a view shared with the chorion are not what is tested here);
    // the trackers keep them.
    if (Status s = b.session->waitForFeature("probe_tip_side", 5.0); !s) {
      return s.withContext("embryo rig: the side view's probe tip");
    }
    b.world->setEmbryo(e);
    if (Status s = b.session->tick(2); !s) {
      return s;
    }
    snap = b.engine().latestSnapshot();
    run.start_um = snap->stages.at("probe").position_um;
  } else if (vision) {
    // The deformation's scale in the image: the session's Jacobian (its store or its bootstrap,
    // which steps the tip some tens of um each way). The operator measures it before the dish
    // with the embryo goes under the probe: the bootstrap's steps would press the membrane, and
    // the tip's search in a view it shares with the chorion's edge is not what is tested here.
    if (auto j = b.session->ensureJacobian("fine", "probe"); !j) {
      return j.error().withContext("embryo rig: the fine camera's Jacobian");
    }
    b.world->setEmbryo(e);
    if (Status s = b.session->tick(2); !s) {
      return s;
    }
    snap = b.engine().latestSnapshot();
    run.start_um = snap->stages.at("probe").position_um;
  }
  CompressConfig tc = opt.task;
  tc.stage = "probe";
  tc.sensor = "probe";
  tc.direction.clear();
  // The embryo's centre in the probe stage's frame: the stage moves the tip by as much as itself.
  tc.toward_um = {run.start_um[0] + (c.x() - tip_xy.x()), run.start_um[1] + (c.y() - tip_xy.y())};
  if (run.start_um.size() > 2) {
    tc.toward_um.push_back(run.start_um[2]);
  }
  tc.sensor_axis = axis;
  // The task learns the play where the rig measured the Jacobian for it (not with align: that
  // rig has none, and its alignment's own moves are what it tests).
  tc.learn_play = opt.learn_play && (play_rig || vision);
  tc.play_stroke_um = opt.play_stroke_um;
  tc.play_cycles = opt.play_cycles;
  if (align) {
    tc.align = true;
    tc.direction = {u.x(), u.y(), 0.0};
    tc.toward_um.clear();
    tc.alignment.top_camera = "fine";
    tc.alignment.side_camera = "side";
  }
  auto task = std::make_shared<CompressTask>(tc);
  const double t0 = b.clock->nowSeconds();
  bool cancel_sent = false;
  RunToEndOptions ro;
  ro.progress = opt.progress;
  std::vector<std::pair<double, double>> truth_x;  // (clock s, true indentation um) per tick
  bool aligned_seen = false;
  ro.on_tick = [&](const Snapshot& tick) -> Status {
    truth_x.emplace_back(tick.t_s, b.world->contact().embryo_indentation_um);
    if (align && !aligned_seen && tick.task.message.rfind("aligned", 0) == 0) {
      // Scoring: the true centre against the true tip's line along the push, as it stands.
      aligned_seen = true;
      const Eigen::Vector3d tip = b.world->probeTipUm();
      // The embryo's centre: where it was placed (nothing has pressed it yet, so a penetrating
      // gripper has not moved it; the sample stage is at its origin).
      const Eigen::Vector2d ec(e.x_um, e.y_um);
      const Eigen::Vector3d off = Eigen::Vector3d(ec.x(), ec.y(), R) - tip;
      run.alignment_side_um = off.head<2>().dot(nrm);
      run.alignment_z_um = off.z();
      run.alignment_error_um = std::hypot(run.alignment_side_um, run.alignment_z_um);
    }
    if (opt.cancel_after_s > 0 && !cancel_sent &&
        b.clock->nowSeconds() - t0 >= opt.cancel_after_s) {
      b.engine().pushCommand(CancelTaskCommand{});  // the task returns to its start first
      cancel_sent = true;
    }
    return {};
  };
  auto state = b.session->run(task, ro);
  if (!state) {
    return state.error();
  }
  snap = b.engine().latestSnapshot();
  if (Status s = safetyStatus(*snap); !s) {
    return s.withContext("embryo-compress");
  }
  run.phase = state->phase;
  run.message = state->message;
  run.result = task->result();
  if (run.result.contains("play_um") && run.result["play_um"].is_array()) {
    run.play_um = run.result["play_um"].get<std::vector<double>>();
  }
  run.samples = task->samples();
  run.cycle = task->cycle();
  run.time_s = b.clock->nowSeconds() - t0;
  run.true_peak_force_uN = b.world->contact().embryo_peak_force_uN;
  // The true indentation at each row's time (the rows' times are since the task's start).
  const double task_t0 = run.result.value("start_t_s", t0);
  for (const CompressSample& r : run.samples) {
    const double t = task_t0 + r.t_s;
    auto hi = std::lower_bound(truth_x.begin(), truth_x.end(), t,
                               [](const auto& a, double v) { return a.first < v; });
    double x = std::numeric_limits<double>::quiet_NaN();
    if (hi != truth_x.begin() && hi != truth_x.end()) {
      const auto lo = hi - 1;
      const double span = hi->first - lo->first;
      x = span > 0 ? lo->second + (hi->second - lo->second) * (t - lo->first) / span : hi->second;
    }
    run.true_x_um.push_back(x);
  }
  if (auto s2 = snap->stages.find("probe"); s2 != snap->stages.end()) {
    run.end_um = s2->second.position_um;
  }
  if (opt.run) {
    std::ofstream csv(opt.run->dir() / "compression.csv");
    csv << "t_s,force_uN,reading_uN,x_um,x_encoder_um,x_vision_um,x_true_um,loading,held,used,"
           "predicted_uN\n"
        << std::setprecision(10);
    for (std::size_t i = 0; i < run.samples.size(); ++i) {
      const CompressSample& r = run.samples[i];
      csv << r.t_s << ',' << r.force_uN << ',' << r.reading_uN << ',' << r.x_um << ','
          << r.x_encoder_um << ',' << r.x_vision_um << ',' << run.true_x_um[i] << ','
          << int(r.loading) << ',' << int(r.held) << ',' << int(r.used) << ',' << r.predicted_uN
          << '\n';
    }
  }
  return run;
}

namespace {

nlohmann::json errorPct(const nlohmann::json& value, double truth) {
  if (!value.is_number() || truth == 0.0) {
    return nullptr;
  }
  return 100.0 * (value.get<double>() - truth) / truth;
}

Status validateEmbryo(const Params& p, const nlohmann::json& config) {
  const double range = simNumber(config, "/sim/force/probe/range_uN", 2000.0);
  if (p.wasSet("max_force_uN") && p.number("max_force_uN") >= kStopFraction * range) {
    return makeError(ErrorCode::InvalidArgument,
                     "max_force_uN=" + formatNumber(p.number("max_force_uN")) +
                         " is not below the probe sensor's safety stop (" +
                         formatNumber(kStopFraction * range) + " uN, " +
                         formatNumber(kStopFraction * 100) + " % of its " + formatNumber(range) +
                         " uN range)");
  }
  return {};
}

Expected<ExperimentOutcome> runEmbryo(ExperimentContext& ctx) {
  const auto& P = ctx.params;
  EmbryoRigOptions opt;
  // The embryo the config describes (sim.scene.embryo: its parameters, its gripper penetration),
  // whether or not the config enables it in the scene; --set overrides a parameter.
  auto scene = sim::sceneEmbryoFromConfig(ctx.config.value("sim", nlohmann::json()));
  if (!scene) {
    return scene.error().withContext("embryo-compress");
  }
  opt.embryo = scene->spec;
  const std::pair<const char*, double*> overrides[] = {{"diameter_um", &opt.embryo.diameter_um},
                                                       {"k1", &opt.embryo.k1_uN_per_um},
                                                       {"k2", &opt.embryo.k2_uN_per_um3},
                                                       {"b", &opt.embryo.b_uN_s_per_um},
                                                       {"m", &opt.embryo.m_uN_s2_per_um}};
  for (const auto& [key, field] : overrides) {
    if (P.wasSet(key)) {
      *field = P.number(key);
    }
  }
  opt.gap_um = P.number("gap_um");
  const double range = simNumber(ctx.config, "/sim/force/probe/range_uN", 2000.0);
  opt.task.speed_um_s = P.number("speed_um_s");
  // Default: half the sensor's range (the thesis presses until the force nears the range; the
  // safety supervisor's warning starts at 70 % and its stop at 80 %).
  opt.task.max_force_uN = P.wasSet("max_force_uN") ? P.number("max_force_uN") : 0.5 * range;
  opt.task.max_indentation_um = P.number("max_indentation_um");
  opt.task.max_approach_um = opt.gap_um + 100.0;
  opt.task.variant = P.text("variant");
  opt.task.force_safe = P.flag("force_safe");
  opt.task.deformation = P.text("deformation");
  if (opt.task.deformation == "vision") {
    opt.task.vision_camera = "fine";
  }
  opt.align = P.flag("align");
  opt.learn_play = P.flag("learn_play");
  opt.misalign_side_um = P.number("misalign_side_um");
  opt.misalign_z_um = P.number("misalign_z_um");
  opt.run = ctx.run;
  opt.progress = ctx.progress;
  auto run = runEmbryoCompression(ctx.config, ctx.seed, opt);
  if (!run) {
    return run.error();
  }
  if (run->phase != TaskPhase::Succeeded) {
    return makeError(ErrorCode::Internal, "embryo-compress: " + run->message);
  }
  const nlohmann::json& r = run->result;
  const nlohmann::json& p = r["params"];
  // The thesis's method on the same cycle and variant, for comparison: backward differences for
  // x' and x'' (its positions came from optical flow, differenced) and all four parameters fitted
  // (no observability pruning), as (4.44) does with a small delta.
  est::MembraneFitOptions thesis;
  thesis.raw_differences = true;
  thesis.min_snr = 0.0;
  thesis.min_support = 1;
  thesis.min_independence = 0.0;
  thesis.relaxation_aware = false;  // (4.40) alone, as the thesis fits it
  auto variant = est::parseMembraneVariant(opt.task.variant);
  nlohmann::json thesis_pct = nullptr;
  if (variant) {
    if (auto tf = est::fitMembraneVariant(run->cycle, *variant, thesis);
        tf && std::isfinite(tf->force_error_pct)) {
      thesis_pct = tf->force_error_pct;
    }
  }
  // The deformation against the simulator's true indentation, over the rows in contact: the one
  // the fit used, and each source (NaN rows: the source has none there).
  auto deformationRms = [&](auto pick) -> nlohmann::json {
    double se = 0.0;
    std::size_t n = 0;
    for (std::size_t i = 0; i < run->samples.size(); ++i) {
      const CompressSample& row = run->samples[i];
      // An indentation is not negative: a source that reads a gap (the probe off the membrane)
      // is compared as 0; rows in contact by the source or by the truth count.
      const double raw = pick(row), t = run->true_x_um[i];
      const double v = std::max(0.0, raw);
      if (!row.held && std::isfinite(raw) && std::isfinite(t) && (v > 0.0 || t > 0.0)) {
        se += (v - t) * (v - t);
        ++n;
      }
    }
    return n > 0 ? nlohmann::json(std::sqrt(se / static_cast<double>(n))) : nlohmann::json();
  };
  ExperimentOutcome out;
  out.metrics = {
      {"deformation_error_um", deformationRms([](const CompressSample& q) { return q.x_um; })},
      {"encoder_deformation_error_um",
       deformationRms([](const CompressSample& q) { return q.x_encoder_um; })},
      {"motor_deformation_error_um",
       deformationRms([](const CompressSample& q) { return q.x_motor_um; })},
      {"vision_deformation_error_um",
       deformationRms([](const CompressSample& q) { return q.x_vision_um; })},
      {"k1_uN_per_um", p["k1_uN_per_um"]},
      {"k2_uN_per_um3", p["k2_uN_per_um3"]},
      {"b_uN_s_per_um", p["b_uN_s_per_um"]},
      {"m_uN_s2_per_um", p["m_uN_s2_per_um"]},
      {"k1_error_pct", errorPct(p["k1_uN_per_um"], opt.embryo.k1_uN_per_um)},
      {"k2_error_pct", errorPct(p["k2_uN_per_um3"], opt.embryo.k2_uN_per_um3)},
      {"b_error_pct", errorPct(p["b_uN_s_per_um"], opt.embryo.b_uN_s_per_um)},
      {"m_error_pct", errorPct(p["m_uN_s2_per_um"], opt.embryo.m_uN_s2_per_um)},
      {"force_rms_uN", r["force_rms_uN"]},
      {"force_error_pct", r["force_error_pct"]},
      {"thesis_force_error_pct", thesis_pct},
      {"peak_force_uN", run->true_peak_force_uN},
      {"limit_overshoot_uN", std::max(0.0, run->true_peak_force_uN - opt.task.max_force_uN)},
      {"max_force_uN", r["max_force_uN"]},
      {"max_indentation_um", r["max_indentation_um"]},
      {"time_s", r["time_s"]},
      {"samples", r["samples"]}};
  if (opt.align) {
    auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
    const nlohmann::json& al = r.value("alignment", nlohmann::json::object());
    out.metrics["alignment_error_um"] = num(run->alignment_error_um);
    out.metrics["alignment_side_um"] = num(run->alignment_side_um);
    out.metrics["alignment_z_um"] = num(run->alignment_z_um);
    out.metrics["alignment_sigma_um"] = al.value("sigma_um", nlohmann::json());
    out.metrics["alignment_moves"] = al.value("moves", nlohmann::json());
  }
  out.ground_truth = {
      {"k1_uN_per_um", opt.embryo.k1_uN_per_um},
      {"k2_uN_per_um3", opt.embryo.k2_uN_per_um3},
      {"b_uN_s_per_um", opt.embryo.b_uN_s_per_um},
      {"m_uN_s2_per_um", opt.embryo.m_uN_s2_per_um},
      {"diameter_um", opt.embryo.diameter_um},
      {"gripper_penetration", opt.embryo.gripper_penetration},
      {"penetration_max_um", opt.embryo.penetration_max_um},
      {"penetration_rate_per_s", opt.embryo.penetration_rate_per_s},
      {"relax_k_uN_per_um", opt.embryo.relax_k_uN_per_um},
      {"relax_tau_s", opt.embryo.relax_tau_s},
      {"set_fraction", opt.embryo.set_fraction},
      {"chorion_modulus_MPa", opt.embryo.chorion_modulus_MPa},
      {"speed_um_s", opt.task.speed_um_s},
      {"max_force_limit_uN", opt.task.max_force_uN},
      {"force_range_uN", run->force_range_uN},
      {"fit",
       {{"se", r["se"]},
        {"observable", r["observable"]},
        {"notes", r["notes"]},
        {"condition", r["condition"]},
        {"fit_samples", r["fit_samples"]},
        {"online", r.value("online", nlohmann::json())},
        {"stopped_by", r.value("stopped_by", "")},
        {"variant", r["variant"]},
        {"force_safe", r["force_safe"]},
        {"offset_um", r.value("offset_um", nlohmann::json())},
        {"offset_rate_per_s", r.value("offset_rate_per_s", nlohmann::json())},
        {"set_fraction", r.value("set_fraction", nlohmann::json())},
        {"relax_k_uN_per_um", r.value("relax_k_uN_per_um", nlohmann::json())},
        {"relax_tau_s", r.value("relax_tau_s", nlohmann::json())},
        {"onset_uN", r.value("onset_uN", nlohmann::json())},
        {"vibration_hz", r.value("vibration_hz", nlohmann::json())},
        {"vibration_uN", r.value("vibration_uN", nlohmann::json())},
        {"peak_sample_uN", r["peak_sample_uN"]},
        {"limit_overshoot_measured_uN", r["limit_overshoot_measured_uN"]},
        {"shaped_ticks", r["shaped_ticks"]},
        {"contact_travel_um", r["contact_travel_um"]},
        {"vision_vs_encoders_rms_um", r.value("vision_vs_encoders_rms_um", nlohmann::json())},
        {"vision_error", r.value("vision_error", nlohmann::json())},
        {"deformation_used", r.value("deformation_used", "encoders")},
        {"play_source", r.value("play_source", "none")},
        {"play_um", r.value("play_um", nlohmann::json())},
        {"play_shift_um", r.value("play_shift_um", nlohmann::json())},
        {"force_axis_cosine", r["force_axis_cosine"]}}}};
  // Passed: k1 and k2 within 5 standard errors of the truth plus 1 % (k1) and 5 % (k2) for what
  // the standard errors do not hold: the contact point's uncertainty (a few sensor samples of
  // travel) and the tick averaging of a curved force.
  auto within = [&](const char* key, double truth, double slack) {
    const nlohmann::json& v = p[key];
    const nlohmann::json& se = r["se"][key];
    return v.is_number() && se.is_number() &&
           std::abs(v.get<double>() - truth) <= 5.0 * se.get<double>() + slack * std::abs(truth);
  };
  // With force-safe control, the goal too: the true force at most 1 uN past the limit.
  out.passed = within("k1_uN_per_um", opt.embryo.k1_uN_per_um, 0.01) &&
               within("k2_uN_per_um3", opt.embryo.k2_uN_per_um3, 0.05) &&
               (!opt.task.force_safe || run->true_peak_force_uN - opt.task.max_force_uN <= 1.0);
  return out;
}

}  // namespace

void registerEmbryoExperiment(ExperimentRegistry& registry) {
  Experiment e;
  e.name = "embryo-compress";
  e.summary =
      "zebrafish embryo compression (5.2.3): membrane model m, b, k1, k2 (4.40) vs sim truth";
  e.params = {
      {"speed_um_s",
       ParamType::Number,
       5.0,
       0.1,
       100.0,
       {},
       "um/s",
       "probe speed in and out (thesis: 5)"},
      {"max_force_uN",
       ParamType::Number,
       1000.0,
       1.0,
       1e6,
       {},
       "uN",
       "press until this force along the push (default: half the sensor range; below the 80 % "
       "safety stop)"},
      {"max_indentation_um",
       ParamType::Number,
       300.0,
       1.0,
       700.0,
       {},
       "um",
       "or until this indentation"},
      {"gap_um",
       ParamType::Number,
       20.0,
       1.0,
       500.0,
       {},
       "um",
       "free travel to the membrane at the start"},
      {"diameter_um",
       ParamType::Number,
       1400.0,
       200.0,
       3000.0,
       {},
       "um",
       "embryo (chorion) diameter (default: the config's sim.scene.embryo)"},
      {"variant",
       ParamType::Text,
       "full",
       0.0,
       0.0,
       {"full", "split", "loading", "offset"},
       "",
       "the fit of 5.2.3: whole cycle, loading/unloading apart (b = 0 unloading), loading only, "
       "offset correction (5.2)"},
      {"deformation",
       ParamType::Text,
       "encoders",
       0.0,
       0.0,
       {"encoders", "vision"},
       "",
       "the indentation the fit uses: the probe stage's encoders, or the contact point less the "
       "body tracked by Lucas-Kanade in the fine camera (5.2.3)"},
      {"align",
       ParamType::Bool,
       false,
       0.0,
       0.0,
       {},
       "",
       "align the probe with the embryo's centre from the top and side views first (the fine "
       "view at zoom 2, every camera rendered)"},
      {"misalign_side_um",
       ParamType::Number,
       0.0,
       -200.0,
       200.0,
       {},
       "um",
       "with align: the tip starts this far sideways of the line through the centre"},
      {"misalign_z_um",
       ParamType::Number,
       0.0,
       -200.0,
       200.0,
       {},
       "um",
       "with align: the tip starts this far above the equator"},
      {"force_safe",
       ParamType::Bool,
       true,
       0.0,
       0.0,
       {},
       "",
       "shape the speed with the live model so the force never passes max_force_uN"},
      {"learn_play",
       ParamType::Bool,
       true,
       0.0,
       0.0,
       {},
       "",
       "the probe stage's play learnt from the fine view before the compression (the tip found "
       "and the Jacobian measured by the rig, then the task's strokes back from the membrane and "
       "forth), which the task's indentation takes through; false: the encoders' travel as it is"},
      {"k1",
       ParamType::Number,
       5.9,
       0.0,
       1e4,
       {},
       "uN/um",
       "true linear stiffness (default: the config's sim.scene.embryo)"},
      {"k2",
       ParamType::Number,
       4e-5,
       0.0,
       10.0,
       {},
       "uN/um^3",
       "true cubic stiffness (default: the config's)"},
      {"b",
       ParamType::Number,
       1.2,
       0.0,
       1e4,
       {},
       "uN s/um",
       "true damping (default: the config's)"},
      {"m", ParamType::Number, 0.0, 0.0, 1e3, {}, "uN s^2/um", "true mass (default: the config's)"},
  };
  e.validate = validateEmbryo;
  e.run = runEmbryo;
  (void)registry.add(std::move(e));
}

}  // namespace umanip
