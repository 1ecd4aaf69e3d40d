// SPDX-License-Identifier: GPL-3.0-or-later
// Experiment "autofocus" (thesis 3.1.4): a Fibonacci search over the focus drive for the maximum of
// a focus measure on a region of interest, on the simulated workstation in lockstep. Per trial the
// drive starts at a random defocus (uniform in +-0.4 range_um around the target, so the best focus
// lies inside the searched range [start - range/2, start + range/2] with a margin of 0.1 range),
// or with start=worst at the limit, 0.4 range_um from the target, the side alternating from trial
// to trial (below the focus on even trials: the sweep's first leg then runs away from it), and
// the search probes that range to resolution_um. Metrics (over trials): focus_error_um and
// focus_error_dof (rmse and max; the error is |found - true best focus|), evaluations, time_s
// (simulated time of the search and the final move to the result: drive motion and waiting for
// fresh frames, mean per trial), frames (frames the camera exposed, mean per trial).
#include "app/experiments/AutofocusExperiment.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <string>
#include <vector>

#include <Eigen/Dense>

#include "app/experiments/ErrorAccum.h"
#include "app/workstation/WorkstationFactory.h"
#include "core/engine/Engine.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

/// The simulator's glass squares are chrome prisms 0.1 um thick whose blur follows the depth of
/// a plane fitted to their vertices (top and bottom): the plane sits at half the thickness.
constexpr double kGlassFeatureZUm = 0.05;

double targetNominalZ(const AutofocusRigOptions& o) {
  return o.target == "sphere" ? 0.5 * o.sphere_um : kGlassFeatureZUm;
}

nlohmann::json simConfig(const nlohmann::json& config, const AutofocusRigOptions& o) {
  nlohmann::json s = config.contains("sim") ? config["sim"] : nlohmann::json::object();
  s["zoom_focus"]["zoom"] = o.zoom;
  s["zoom_focus"]["focus_um"] = targetNominalZ(o) + o.start_offset_um;
  return s;
}

/// The focus limits of the drive from the workstation config (the simulator's defaults otherwise).
std::pair<double, double> focusLimits(const nlohmann::json& config) {
  const nlohmann::json zf = config.value("/sim/zoom_focus"_json_pointer, nlohmann::json::object());
  return {zf.value("focus_min_um", -2000.0), zf.value("focus_max_um", 8000.0)};
}

}  // namespace

Expected<std::unique_ptr<AutofocusRig>> AutofocusRig::create(const nlohmann::json& config,
                                                             std::uint64_t seed,
                                                             const AutofocusRigOptions& opt) {
  if (opt.target != "glass" && opt.target != "sphere" && opt.target != "empty") {
    return makeError(ErrorCode::InvalidArgument,
                     "target=\"" + opt.target + "\" is not one of glass, sphere, empty");
  }
  std::unique_ptr<AutofocusRig> rig(new AutofocusRig());
  rig->m_opt = opt;
  rig->m_clock = std::make_shared<ManualClock>();
  nlohmann::json cfg = config;
  cfg["sim"] = simConfig(config, opt);
  auto built = buildWorkstation(cfg, seed, rig->m_clock);
  if (!built) {
    return built.error().withContext("autofocus rig");
  }
  rig->m_world = built->world;
  Workstation& ws = built->devices;
  sim::SimWorld& w = *rig->m_world;
  if (!ws.zoomFocus || !ws.cameras.count("fine")) {
    return makeError(ErrorCode::InvalidArgument, "autofocus rig: no fine camera or focus drive");
  }
  // Only the fine camera takes part; the others stop streaming (they would only cost rendering).
  for (const char* other : {"coarse", "side"}) {
    if (auto it = ws.cameras.find(other); it != ws.cameras.end() && it->second->isStreaming()) {
      (void)it->second->stopStream();
    }
  }

  // The scene: only the target (no tools, dust or random spheres in the window).
  w.setToolsVisible(false);
  w.clearDust();
  const sim::CameraTruth ct = w.cameraTruth("fine");
  const double z = targetNominalZ(opt);
  // The world point (on z) seen at the image centre: invert the affine projection.
  auto p0 = w.projectUnbounded("fine", {0, 0, z});
  auto px = w.projectUnbounded("fine", {100, 0, z});
  auto py = w.projectUnbounded("fine", {0, 100, z});
  if (!p0 || !px || !py) {
    return makeError(ErrorCode::Internal, "autofocus rig: the fine camera does not project");
  }
  Eigen::Matrix2d a;
  a << (px->u_px - p0->u_px) / 100.0, (py->u_px - p0->u_px) / 100.0, (px->v_px - p0->v_px) / 100.0,
      (py->v_px - p0->v_px) / 100.0;
  const Eigen::Vector2d centre_px(0.5 * (ct.width - 1), 0.5 * (ct.height - 1));
  const Eigen::Vector2d xy = a.inverse() * (centre_px - Eigen::Vector2d(p0->u_px, p0->v_px));
  double half_px = 25.0;  // the thesis's 50 x 50 px window, or larger for an object-sized one
  if (opt.target == "sphere") {
    w.setSpheres({sim::SphereSpec{xy.x(), xy.y(), opt.sphere_um}});
    // The sphere's image (rim halo 1.15 r) with a margin.
    half_px = std::max(half_px, 1.3 * 0.5 * opt.sphere_um / ct.um_per_px);
  } else if (opt.target == "empty") {
    w.setSpheres({});  // nothing to focus on: the glass surface, bare
  } else {
    w.setSpheres({});
    if (Status s = w.setCalibrationGlass("squares", opt.glass_pitch_um, 0.5 * opt.glass_pitch_um);
        !s) {
      return s.withContext("autofocus rig");
    }
    // At least 1.5 pitches, so the window always holds edges of the pattern.
    half_px = std::max(half_px, 0.75 * opt.glass_pitch_um / ct.um_per_px);
  }
  const int h = static_cast<int>(std::ceil(half_px));
  rig->m_roi = cv::Rect(static_cast<int>(std::lround(centre_px.x())) - h,
                        static_cast<int>(std::lround(centre_px.y())) - h, 2 * h + 1, 2 * h + 1) &
               cv::Rect(0, 0, ct.width, ct.height);

  // The truth: the focus at which the target is at zero depth (SimWorld::focusForUm).
  Eigen::Vector3d target(xy.x(), xy.y(), z);
  if (opt.target == "sphere") {
    const std::vector<sim::SphereTruth> sp = w.spheres();
    if (sp.size() != 1) {
      return makeError(ErrorCode::Internal, "autofocus rig: the sphere was not placed");
    }
    target = Eigen::Vector3d(sp[0].x_um, sp[0].y_um, sp[0].z_um);  // its centre: the equator
  }
  auto true_focus = w.focusForUm("fine", target);
  if (!true_focus) {
    return makeError(ErrorCode::Internal, "autofocus rig: no focus truth for the fine camera");
  }
  rig->m_true_focus_um = *true_focus;
  rig->m_dof_um = ct.dof_um;
  rig->m_start_um = w.focusNowUm();

  // The loop: a session on the devices (lockstep; no tool in the view to track).
  SessionOptions so;
  so.pacing = SessionOptions::Pacing::Lockstep;
  so.record = SessionOptions::Record::None;
  so.store = SessionOptions::Store::None;
  so.track_probe = false;
  auto cam = ws.cameras.at("fine");
  auto session = Session::open(cfg, std::move(built->devices), so);
  if (!session) {
    return session.error().withContext("autofocus rig");
  }
  rig->m_session = std::move(*session);
  // Ready: one frame delivered (the stream's reference for the frame count).
  for (int i = 0; i < 2000; ++i) {
    if (Status s = rig->advance(std::chrono::milliseconds(1)); !s) {
      return s;
    }
    if (FramePtr f = cam->latestFrame()) {
      rig->m_seq0 = rig->m_last_seq = f->sequence;
      rig->m_have_seq0 = true;
      break;
    }
  }
  if (!rig->m_have_seq0) {
    if (Status fault = rig->m_session->deviceFault(); !fault) {
      return fault.withContext("autofocus rig");
    }
    return makeError(ErrorCode::Timeout,
                     "autofocus rig: the fine camera delivered no frame in 2 s");
  }
  rig->m_t0 = rig->m_clock->now();
  return rig;
}

Status AutofocusRig::advance(Duration d) {
  if (Status s = m_clock->advance(d); !s) {
    return s;
  }
  return m_session->devices().advanceTo(m_clock->now());
}

double AutofocusRig::minFocusUm() const {
  return m_session->devices().zoomFocus->minFocusUm();
}
double AutofocusRig::maxFocusUm() const {
  return m_session->devices().zoomFocus->maxFocusUm();
}

double AutofocusRig::elapsedS() const {
  return toSeconds(m_clock->now() - m_t0);
}

AutofocusConfig AutofocusRig::taskConfig(double range_um, double resolution_um,
                                         double coarse_step_um) const {
  AutofocusConfig c;
  c.camera = "fine";
  c.roi = m_roi;
  c.measure = m_opt.measure;
  c.min_um = m_start_um - 0.5 * range_um;
  c.max_um = m_start_um + 0.5 * range_um;
  c.resolution_um = resolution_um;
  c.coarse_step_um = coarse_step_um;
  c.timeout_s = 120.0;
  return c;
}

Expected<nlohmann::json> AutofocusRig::runTask(const AutofocusConfig& config,
                                               const std::function<void(double)>& progress) {
  // Two ticks first: the task starts with a frame to check its window against.
  if (Status s = m_session->tick(2); !s) {
    return s;
  }
  auto task = std::make_shared<AutofocusTask>(config);
  RunToEndOptions ro;
  ro.progress = [&progress](double f, const std::string&) {
    if (progress) {
      progress(f);
    }
  };
  auto state = m_session->run(task, ro);
  if (!state) {
    return state.error();
  }
  SnapshotPtr snap = m_session->engine().latestSnapshot();
  if (auto cam = snap->cameras.find("fine"); cam != snap->cameras.end() && cam->second.frame) {
    m_last_frame = cam->second.frame;
    m_last_seq = std::max(m_last_seq, cam->second.frame->sequence);
    m_frames = static_cast<int>(m_last_seq - m_seq0);
  }
  if (state->phase != TaskPhase::Succeeded) {
    // A trip on a device fault is a device fault (exit 3), as safetyStatus says.
    if (Status s = safetyStatus(*snap); !s && s.code() == ErrorCode::HardwareFault) {
      return s.withContext("autofocus task");
    }
    return makeError(
        snap->safety.latched ? ErrorCode::SafetyStop : ErrorCode::Internal,
        "autofocus task: " +
            (state->message.empty() ? std::string(snap->safety.latch_reason) : state->message));
  }
  nlohmann::json r = task->result();
  m_measurements += r.value("evaluations", 0);
  return r;
}

Expected<double> AutofocusRig::measureAt(double focus_um) {
  auto& ws = m_session->devices();
  if (Status s = ws.zoomFocus->setFocusUm(focus_um); !s) {
    return s;
  }
  // Drive motion: 1 ms steps (the simulator's physics step) until the drive is on target.
  const std::int64_t max_steps = 60000;  // 60 s: far more than any move of the drive
  for (std::int64_t i = 0; ws.zoomFocus->focusMoving(); ++i) {
    if (i >= max_steps) {
      return makeError(ErrorCode::Timeout, "autofocus: the focus drive did not reach " +
                                               formatNumber(focus_um) + " um in 60 s");
    }
    if (Status s = advance(std::chrono::milliseconds(1)); !s) {
      return s;
    }
  }
  const Timestamp arrived = m_clock->now();
  auto cam = ws.cameras.at("fine");
  for (int i = 0; i < 2000; ++i) {
    if (Status s = advance(std::chrono::milliseconds(1)); !s) {
      return s;
    }
    FramePtr f = cam->latestFrame();
    if (!f) {
      continue;
    }
    m_last_seq = std::max(m_last_seq, f->sequence);
    m_frames = static_cast<int>(m_last_seq - m_seq0);
    const Timestamp exposure_start =
        f->timestamp - std::chrono::nanoseconds(std::llround(0.5 * f->exposure_us * 1e3));
    if (exposure_start < arrived) {
      continue;  // (partly) exposed while the drive moved
    }
    ++m_measurements;
    m_last_frame = f;
    auto v = vision::focusMeasure(f->image, m_opt.measure, m_roi);
    if (!v) {
      return v.error().withContext("autofocus: frame " + std::to_string(f->sequence));
    }
    return *v;
  }
  return makeError(ErrorCode::Timeout, "autofocus: no frame exposed after the drive reached " +
                                           formatNumber(focus_um) + " um within 2 s");
}

namespace {

using Accum = ErrorAccum;

/// The searched range must fit the drive for every random start: [nominal - 0.9 range,
/// nominal + 0.9 range] inside the limits (0.4 range of start offset + half the range).
Status validateAutofocus(const Params& p, const nlohmann::json& config) {
  const auto [lo, hi] = focusLimits(config);
  const double r = p.number("range_um");
  const double z = p.text("target") == "sphere" ? 0.5 * p.number("sphere_um") : kGlassFeatureZUm;
  if (z - 0.9 * r < lo || z + 0.9 * r > hi) {
    return makeError(
        ErrorCode::OutOfRange,
        "range_um=" + formatNumber(r) + ": the search around a start up to 0.4 range " +
            "from the target needs the focus drive over [" + formatNumber(z - 0.9 * r) + ", " +
            formatNumber(z + 0.9 * r) + "] um, beyond its limits [" + formatNumber(lo) + ", " +
            formatNumber(hi) + "] um");
  }
  return {};
}

Expected<ExperimentOutcome> runAutofocus(ExperimentContext& ctx) {
  const int trials = static_cast<int>(ctx.params.integer("trials"));
  const double range_um = ctx.params.number("range_um");
  AutofocusRigOptions opt;
  opt.zoom = ctx.params.number("zoom");
  opt.target = ctx.params.text("target");
  opt.sphere_um = ctx.params.number("sphere_um");
  auto measure = vision::parseFocusMeasure(ctx.params.text("measure"));
  if (!measure) {
    return measure.error();
  }
  opt.measure = *measure;
  const bool auto_resolution = !ctx.params.wasSet("resolution_um");
  const bool ac_sweep = ctx.params.text("method") == "sweep";

  std::mt19937_64 rng(ctx.seed);
  std::uniform_real_distribution<double> offset(-0.4 * range_um, 0.4 * range_um);
  Accum err_um;
  Accum err_dof;
  double time_s = 0.0;
  double time_max_s = 0.0;
  double frames = 0.0;
  int evaluations = 0;
  int planned = 0;
  double dof_um = 0.0;
  double resolution_um = 0.0;
  double step_um = 0.0;
  nlohmann::json per_trial = nlohmann::json::array();
  const bool worst_start = ctx.params.text("start") == "worst";
  for (int t = 0; t < trials; ++t) {
    opt.start_offset_um = offset(rng);
    if (worst_start) {
      opt.start_offset_um = (t % 2 == 0 ? -0.4 : 0.4) * range_um;
    }
    const std::uint64_t seed = ctx.seed + static_cast<std::uint64_t>(t) * 7919U;
    auto rig_or = AutofocusRig::create(ctx.config, seed, opt);
    if (!rig_or) {
      return rig_or.error();
    }
    AutofocusRig& rig = **rig_or;
    dof_um = rig.dofUm();
    // Default resolution: a quarter of the depth of field (the Fibonacci bound h <= resolution
    // then leaves three quarters of the tolerance below for the measure's noise).
    resolution_um = auto_resolution ? 0.25 * dof_um : ctx.params.number("resolution_um");
    // The engine's autofocus task, as the GUI runs it: it ends with the drive at the result.
    AutofocusConfig ac =
        rig.taskConfig(range_um, resolution_um, ctx.params.number("coarse_step_dof") * dof_um);
    ac.sweep = ctx.params.text("method") == "sweep";
    ac.refine_pairs = static_cast<int>(ctx.params.integer("refine_pairs"));
    ac.refine_by_return = ctx.params.text("refine") == "return";
    if (ac.min_um < rig.minFocusUm() || ac.max_um > rig.maxFocusUm()) {
      return makeError(
          ErrorCode::OutOfRange,
          "range_um=" + formatNumber(range_um) + ": [" + formatNumber(ac.min_um) + ", " +
              formatNumber(ac.max_um) + "] um is beyond the focus drive's limits [" +
              formatNumber(rig.minFocusUm()) + ", " + formatNumber(rig.maxFocusUm()) + "] um");
    }
    auto result = rig.runTask(ac, [&](double f) {
      if (ctx.progress) {
        ctx.progress((t + f) / trials, "trial " + std::to_string(t + 1));
      }
    });
    if (!result) {
      return result.error().withContext("autofocus trial " + std::to_string(t));
    }
    const double found = (*result)["best_focus_um"].get<double>();
    planned = (*result)["planned_evaluations"].get<int>();
    step_um = result->value("error_bound_um", 0.0);
    const double e = std::abs(found - rig.trueFocusUm());
    err_um.add(e);
    err_dof.add(e / dof_um);
    const double task_s = (*result)["time_s"].get<double>();
    time_s += task_s;
    time_max_s = std::max(time_max_s, task_s);
    frames += rig.framesExposed();
    evaluations += (*result)["evaluations"].get<int>();
    nlohmann::json probes = nlohmann::json::array();
    for (const auto& p : (*result)["history"]) {
      probes.push_back({{"focus_um", p[0]}, {"value", p[1]}});
    }
    per_trial.push_back({{"seed", seed},
                         {"start_um", rig.startFocusUm()},
                         {"interval_um", {ac.min_um, ac.max_um}},
                         {"true_focus_um", rig.trueFocusUm()},
                         {"found_um", found},
                         {"error_um", e},
                         {"error_dof", e / dof_um},
                         {"time_s", task_s},
                         {"frames", rig.framesExposed()},
                         {"best_value", (*result)["best_value"]},
                         {"probes", probes},
                         {"sweep", result->value("sweep", nlohmann::json::object())}});
  }

  // The goal of issue 17: one traverse of the range at the drive's speed, plus 0.5 s.
  const double speed = ctx.config.value("/sim/zoom_focus/focus_speed_um_s"_json_pointer, 1000.0);
  const double traverse_s = range_um / speed;
  ExperimentOutcome out;
  out.metrics = {{"focus_error_um", err_um.rmse()},
                 {"focus_error_max_um", err_um.max},
                 {"focus_error_dof", err_dof.rmse()},
                 {"focus_error_max_dof", err_dof.max},
                 {"evaluations", double(evaluations) / trials},
                 {"time_s", time_s / trials},
                 {"time_max_s", time_max_s},
                 {"traverse_s", traverse_s},
                 {"frames", frames / trials},
                 {"trials", trials}};
  out.ground_truth = {{"zoom", opt.zoom},
                      {"target", opt.target},
                      {"measure", ctx.params.text("measure")},
                      {"dof_um", dof_um},
                      {"range_um", range_um},
                      {"resolution_um", resolution_um},
                      {"step_um", step_um},
                      {"planned_evaluations", planned},
                      {"trials", per_trial}};
  // Tolerance: half the depth of field, the worst trial. Within DOF/2 of the best focus the
  // object is inside the in-focus zone (the simulator's blur there is at most ~0.1 NA DOF, about
  // the diffraction spot), so the image is as sharp as the optics give; the search's own bound
  // (step <= resolution, DOF/4 by default) takes half of that, the rest is for the noise of the
  // measure near its flat top.
  // The sweep is held to issue 17's goal: a tenth of the depth of field on the worst start.
  out.passed = err_dof.n == trials && err_dof.max <= (ac_sweep ? 0.1 : 0.5);
  return out;
}

}  // namespace

void registerAutofocusExperiment(ExperimentRegistry& registry) {
  Experiment e;
  e.name = "autofocus";
  e.summary = "Fibonacci search of the focus drive for the sharpest image (3.1.4) vs sim truth";
  e.params = {
      {"zoom", ParamType::Number, 4.0, 0.75, 11.25, {}, "", "fine camera zoom (M = 1.2 zoom)"},
      {"measure",
       ParamType::Text,
       "normalized_variance",
       0,
       0,
       {"normalized_variance", "tenengrad", "energy_of_laplacian"},
       "",
       "focus measure (3.8) on the ROI"},
      {"target",
       ParamType::Text,
       "sphere",
       0,
       0,
       {"glass", "sphere"},
       "",
       "one sphere (object-sized ROI) or calibration glass squares (ROI 50 px or 1.5 pitch; slow "
       "to render out of focus)"},
      {"range_um",
       ParamType::Number,
       1750.0,
       10.0,
       10000.0,
       {},
       "um",
       "searched focus range around the random start (thesis: 1750)"},
      {"resolution_um",
       ParamType::Number,
       0.0,
       0.01,
       1000.0,
       {},
       "um",
       "search resolution; unset: a quarter of the depth of field at the zoom"},
      {"sphere_um",
       ParamType::Number,
       40.0,
       8.0,
       200.0,
       {},
       "um",
       "sphere diameter (target=sphere)"},
      {"trials", ParamType::Integer, 5, 1, 200, {}, "", "random starts (and scenes)"},
      {"start",
       ParamType::Text,
       "random",
       0,
       0,
       {"random", "worst"},
       "",
       "random: uniform within 0.4 range of the focus; worst: at 0.4 range, below and above the "
       "focus on alternate trials"},
      {"method",
       ParamType::Text,
       "sweep",
       0,
       0,
       {"sweep", "fibonacci"},
       "",
       "sweep: measure every frame while the drive sweeps, then refine on the peak's flanks; "
       "fibonacci: the thesis's search (with the coarse scan)"},
      {"refine_pairs",
       ParamType::Integer,
       static_cast<std::int64_t>(AutofocusConfig{}.refine_pairs),
       0,
       10,
       {},
       "",
       "sweep: still measurement pairs on the peak's flanks after the sweep"},
      {"refine",
       ParamType::Text,
       AutofocusConfig{}.refine_by_return ? "return" : "pairs",
       0,
       0,
       {"pairs", "return"},
       "",
       "sweep: refine a narrow peak by still pairs on its flanks or by sweeping back through it"},
      {"coarse_step_dof",
       ParamType::Number,
       20.0,
       0.0,
       1000.0,
       {},
       "",
       "coarse scan step in depths of field before the search, when the range is over two steps "
       "(0: "
       "the thesis's plain search)"},
  };
  e.validate = validateAutofocus;
  e.run = runAutofocus;
  (void)registry.add(std::move(e));
}

}  // namespace umanip
