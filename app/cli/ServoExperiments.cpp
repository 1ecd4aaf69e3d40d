// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/cli/ServoExperiments.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>

#include "core/engine/RunFolder.h"
#include "core/vision/Probe.h"
#include "core/vision/Tracking.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

/// Probe-tip perception: core/vision's top-view tip detector inside the Kalman ROI tracker, on the
/// fine camera, fused with the probe stage's encoders. The tip is rigid on the stage, so its image
/// position is s = c + J p (p: encoders at the frame's exposure, J: the image-to-stage Jacobian)
/// with one unknown offset c. c is set from the first detection and then follows the detections
/// that agree with it within gate_px through a low-pass (averaging the detector's noise and its
/// position-dependent bias); a detection further off is an outlier (a sphere or dust under the
/// tip corrupts the edge fit) and is not used. After max_rejected outliers in a row c is
/// re-acquired from the detections. The feature is c + J p at the frame's mid-exposure time,
/// stamped with it; the servo task compensates the frame's age itself.
struct TipFusionParams {
  double gate_px = 1.5;
  double offset_gain = 0.1;
  int max_rejected = 60;
};

class ProbeTipPerception final : public Perception {
 public:
  ProbeTipPerception(vision::ProbeTopParams params, const ImageJacobian& j, double period_s,
                     int roi_half_px, TipFusionParams fusion = {})
      : m_period_s(period_s), m_j(j), m_fusion(fusion) {
    vision::TrackerConfig tc;
    Eigen::Matrix<double, 2, 3> j3 = Eigen::Matrix<double, 2, 3>::Zero();
    for (Eigen::Index c = 0; c < std::min<Eigen::Index>(3, j.cols()); ++c) {
      j3.col(c) = j.col(c);
    }
    tc.motion = vision::ImageMotion::fromJacobian(j3);
    m_tracker = std::make_unique<vision::FeatureTracker>(
        "probe_tip",
        [params](const cv::Mat& img, const cv::Rect& roi) -> Expected<Eigen::Vector2d> {
          auto tip = vision::detectProbeTipTop(img, params, roi);
          if (!tip) {
            return tip.error();
          }
          return Eigen::Vector2d(tip->u_px, tip->v_px);
        },
        tc, roi_half_px);
  }
  /// The engine whose last command and encoders feed the tracker and the fusion (set after
  /// construction).
  void setEngine(const Engine* e) { m_engine = e; }
  /// Outlier detections so far (diagnostics).
  int rejected() const noexcept { return m_rejected_total; }

  void perceive(const PerceptionInput& in, PerceptionOutput& out) override {
    Eigen::Vector3d v = Eigen::Vector3d::Zero();
    if (m_engine) {
      auto s = m_engine->latestSnapshot();
      auto st = s ? s->stages.find("probe") : decltype(s->stages.end()){};
      if (s && st != s->stages.end()) {
        for (std::size_t i = 0; i < 3 && i < st->second.command_v_um_s.size(); ++i) {
          v(static_cast<Eigen::Index>(i)) = st->second.command_v_um_s[i];
        }
        if (!st->second.position_um.empty()) {
          m_history.record("probe", fromSeconds(s->t_s), st->second.position_um);
        }
      }
    }
    auto it = in.new_frames.find("fine");
    if (it != in.new_frames.end() && it->second) {
      auto f = m_tracker->step(it->second->image, m_period_s, v);
      const Timestamp tf = it->second->timestamp;
      m_last = FeatureState{};
      m_last.name = "probe_tip";
      m_last.camera = "fine";
      auto p = m_history.positionAt("probe", tf);
      std::optional<Eigen::Vector2d> jp;
      if (p && static_cast<Eigen::Index>(p->size()) >= m_j.cols()) {
        jp = m_j * Eigen::Map<const Eigen::VectorXd>(p->data(), m_j.cols());
      }
      if (f && f->detected && jp) {
        const Eigen::Vector2d det = f->measured_px;
        if (!m_offset) {
          m_offset = det - *jp;
        } else {
          const Eigen::Vector2d r = det - (*m_offset + *jp);
          if (r.norm() <= m_fusion.gate_px) {
            *m_offset += m_fusion.offset_gain * r;
            m_rejected_in_row = 0;
          } else {
            ++m_rejected_total;
            if (++m_rejected_in_row >= m_fusion.max_rejected) {
              m_offset = det - *jp;  // re-acquire
              m_rejected_in_row = 0;
            }
          }
        }
      }
      if (m_offset && jp) {
        const Eigen::Vector2d sp = *m_offset + *jp;
        m_last.valid = true;
        m_last.position = {sp.x(), sp.y()};
        m_last.frame_t_s = toSeconds(tf);
      } else if (f && f->detected) {
        m_last.valid = true;  // no encoders yet: the raw detection
        m_last.position = {f->measured_px.x(), f->measured_px.y()};
        m_last.frame_t_s = toSeconds(tf);
      }
      if (f) {
        const cv::Rect& r = f->roi;
        out.overlays.push_back(
            {Overlay::Shape::Rectangle,
             "fine",
             {{double(r.x), double(r.y)}, {double(r.x + r.width), double(r.y + r.height)}},
             0.0,
             1.0,
             {255, 200, 0, 255},
             "roi"});
      }
    }
    if (!m_last.name.empty()) {
      out.features[m_last.name] = m_last;
    }
  }

 private:
  double m_period_s;
  ImageJacobian m_j;
  TipFusionParams m_fusion;
  std::unique_ptr<vision::FeatureTracker> m_tracker;
  const Engine* m_engine = nullptr;
  StageHistory m_history{16};
  std::optional<Eigen::Vector2d> m_offset;
  int m_rejected_in_row = 0;
  int m_rejected_total = 0;
  FeatureState m_last;
};

/// A number of a simulated stage from the workstation config (the stage's own entry, else the
/// stage defaults), e.g. its rated acceleration; 0 when the config does not say.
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

Eigen::Vector2d toVec(const sim::ImagePoint& p) {
  return {p.u_px, p.v_px};
}

}  // namespace

int probeRoiHalfPx(double zoom) {
  return static_cast<int>(std::max(46.0, 24.0 * zoom));
}

std::optional<PointPx> ServoRig::truthTipPx() const {
  // The tip as the camera sees it (the servoed feature); see SimWorld::probeTipApex.
  auto p = sim.world->probeTipApex("fine");
  if (!p) {
    return std::nullopt;
  }
  return PointPx{p->u_px, p->v_px};
}

Status safetyStatus(const Snapshot& s) {
  if (!s.safety.latched) {
    return {};
  }
  const std::string why =
      std::string(tripKindName(s.safety.latch_kind)) + ": " + s.safety.latch_reason;
  return makeError(s.safety.latch_kind == TripKind::DeviceFault ? ErrorCode::HardwareFault
                                                                : ErrorCode::SafetyStop,
                   "safety stop (" + why + ")");
}

Expected<std::unique_ptr<ServoRig>> makeServoRig(const nlohmann::json& config, std::uint64_t seed,
                                                 const ServoRigOptions& opt) {
  auto rig = std::make_unique<ServoRig>();
  rig->clock = std::make_shared<ManualClock>();
  auto sw = sim::makeSimWorkstation(config, seed, rig->clock);
  if (!sw) {
    return sw.error();
  }
  rig->sim = std::move(*sw);
  auto& world = *rig->sim.world;
  auto& ws = rig->sim.devices;
  // Zoom, then wait (simulated time) for the motor.
  if (ws.zoomFocus) {
    if (Status s = ws.zoomFocus->setZoom(opt.zoom); !s) {
      return s;
    }
    for (int i = 0; i < 2000 && ws.zoomFocus->zoomMoving(); ++i) {
      (void)rig->clock->advance(fromSeconds(0.01));
      if (Status s = ws.advanceTo(rig->clock->now()); !s) {
        return s;
      }
    }
  }
  const sim::CameraTruth cam = world.cameraTruth("fine");
  rig->um_per_px = cam.um_per_px;
  rig->width_px = cam.width;
  rig->height_px = cam.height;
  // Place the tip at the start pixel, in focus: invert the (affine) projection at the focal plane.
  const double z = cam.focus_z_um;
  auto p0 = world.projectUnbounded("fine", {0, 0, z});
  auto px = world.projectUnbounded("fine", {100, 0, z});
  auto py = world.projectUnbounded("fine", {0, 100, z});
  if (!p0 || !px || !py) {
    return makeError(ErrorCode::Internal, "servo rig: the fine camera does not project");
  }
  Eigen::Matrix2d a;
  a.col(0) = (toVec(*px) - toVec(*p0)) / 100.0;
  a.col(1) = (toVec(*py) - toVec(*p0)) / 100.0;
  Eigen::Vector2d want = opt.image_centre_start
                             ? Eigen::Vector2d((cam.width - 1) / 2.0, (cam.height - 1) / 2.0)
                             : Eigen::Vector2d(opt.start_px.u_px, opt.start_px.v_px);
  if (opt.clear_of_spheres_px > 0.0) {
    std::vector<std::pair<Eigen::Vector2d, double>> discs;  // sphere centre (px), keep-out (px)
    for (const sim::SphereTruth& sp : world.spheres()) {
      if (auto c = world.projectUnbounded("fine", {sp.x_um, sp.y_um, sp.z_um})) {
        discs.push_back(
            {toVec(*c), 0.5 * sp.diameter_um / cam.um_per_px + opt.clear_of_spheres_px});
      }
    }
    const double edge = 2.0 * probeRoiHalfPx(opt.zoom);
    auto pointClear = [&](const Eigen::Vector2d& p) {
      return p.x() > edge && p.y() > edge && p.x() < cam.width - edge &&
             p.y() < cam.height - edge &&
             std::all_of(discs.begin(), discs.end(),
                         [&](const auto& d) { return (p - d.first).norm() > d.second; });
    };
    auto clear = [&](const Eigen::Vector2d& p) {
      return pointClear(p) &&
             std::all_of(opt.clear_path_px.begin(), opt.clear_path_px.end(), [&](const PointPx& o) {
               return pointClear(p + Eigen::Vector2d(o.u_px, o.v_px));
             });
    };
    auto inView = [&](const Eigen::Vector2d&) { return true; };  // pointClear checks the view
    bool found = clear(want);
    for (double r = 5.0; !found && r < 0.5 * cam.height; r += 5.0) {
      const int n = std::max(8, static_cast<int>(2.0 * M_PI * r / 5.0));
      for (int k = 0; k < n && !found; ++k) {
        Eigen::Vector2d c =
            want + r * Eigen::Vector2d(std::cos(2 * M_PI * k / n), std::sin(2 * M_PI * k / n));
        if (inView(c) && clear(c)) {
          want = c;
          found = true;
        }
      }
    }
    if (!found) {
      return makeError(ErrorCode::InvalidArgument,
                       "servo rig: no start point in the fine view is clear of spheres by " +
                           formatNumber(opt.clear_of_spheres_px) + " px (set fewer spheres)");
    }
  }
  Eigen::Vector2d xy = a.inverse() * (want - toVec(*p0));
  if (Status s = world.placeProbeTipUm({xy.x(), xy.y(), z}); !s) {
    return s.withContext("servo rig: placing the probe tip");
  }
  // The image-to-stage Jacobian by finite differences of the true optics and stage (standing in
  // for the calibration of issue 4).
  const std::vector<double> s0 = world.stageTruthUm("probe");
  auto tip0 = world.projectUnbounded("fine", world.probeTipUm());
  rig->jacobian = ImageJacobian::Zero(2, 3);
  for (int i = 0; i < 3 && i < static_cast<int>(s0.size()); ++i) {
    std::vector<double> s1 = s0;
    s1[static_cast<std::size_t>(i)] += 5.0;
    if (Status s = world.placeStageUm("probe", s1); !s) {
      return s.withContext("servo rig: jacobian");
    }
    auto tip1 = world.projectUnbounded("fine", world.probeTipUm());
    rig->jacobian.col(i) = (toVec(*tip1) - toVec(*tip0)) / 5.0;
  }
  (void)world.placeStageUm("probe", s0);
  // Frames exposed before the tip was placed (and while the Jacobian was probed) are still in
  // flight: let them be delivered (and dropped by the mailbox) before the engine sees a frame.
  {
    const double fps_now = ws.cameras.at("fine")->frameRateHz();
    (void)rig->clock->advance(fromSeconds(3.0 / fps_now));
    if (Status s = ws.advanceTo(rig->clock->now()); !s) {
      return s;
    }
  }
  // The probe's direction in the image (from the holder to the tip), which the tip detector needs,
  // is found once on a full frame without any truth: scan the directions, keep the one whose two
  // parallel edges gather the most edge points, and take the detector's fitted direction.
  cv::Mat img = world.renderNow("fine", true);
  // The ROI must hold a stretch of the probe's edges: it grows with the magnification.
  const int roi_half = probeRoiHalfPx(opt.zoom);
  vision::ProbeTopParams params;
  int best_points = 0;
  constexpr int kDirections = 36;
  for (int k = 0; k < kDirections; ++k) {
    vision::ProbeTopParams p;
    p.axis_angle_rad = -M_PI + k * (2 * M_PI / kDirections);
    p.angle_tolerance_rad = M_PI / kDirections;
    auto tip = vision::detectProbeTipTop(img, p);
    if (tip && tip->edge_points > best_points) {
      best_points = tip->edge_points;
      params.axis_angle_rad = tip->axis_angle_rad;
    }
  }
  params.angle_tolerance_rad = 0.06;
  if (best_points == 0) {
    return makeError(ErrorCode::Internal,
                     "servo rig: the probe tip detector did not find the probe in the fine view");
  }
  // The two edges do not say which way the probe points: of the two directions, keep the one
  // whose tip has the dark probe behind it and the bright background ahead of it.
  {
    cv::Mat gray;
    img.convertTo(gray, CV_64F);
    auto at = [&gray](double u, double v) {
      const int x = std::clamp(static_cast<int>(std::lround(u)), 0, gray.cols - 1);
      const int y = std::clamp(static_cast<int>(std::lround(v)), 0, gray.rows - 1);
      return gray.at<double>(y, x);
    };
    double best_contrast = -1e300;
    const double base = params.axis_angle_rad;
    for (double flip : {0.0, M_PI}) {
      vision::ProbeTopParams p = params;
      p.axis_angle_rad = std::remainder(base + flip, 2 * M_PI);
      auto tip = vision::detectProbeTipTop(img, p);
      if (!tip) {
        continue;
      }
      const double du = std::cos(tip->axis_angle_rad), dv = std::sin(tip->axis_angle_rad);
      const double reach = std::max(4.0, 0.5 * tip->width_px);
      const double contrast = at(tip->u_px + reach * du, tip->v_px + reach * dv) -
                              at(tip->u_px - reach * du, tip->v_px - reach * dv);
      if (contrast > best_contrast) {
        best_contrast = contrast;
        params.axis_angle_rad = tip->axis_angle_rad;
      }
    }
    if (best_contrast <= 0.0) {
      return makeError(ErrorCode::Internal,
                       "servo rig: the probe tip detector did not find the probe's tip in the fine "
                       "view (no end with the probe behind it)");
    }
  }
  rig->tip_params = params;
  EngineConfig ec = opt.engine;
  ec.tick_camera = "fine";
  if (ec.gains.accel_um_s2 == 0.0) {
    // The predictive law models the stage's velocity ramp and lag, and plans its braking with a
    // margin below the rated acceleration.
    constexpr double kAccelMargin = 0.95;
    ec.gains.stage_accel_um_s2 = simStageNumber(config, "probe", "acceleration_um_s2");
    ec.gains.stage_lag_s = simStageNumber(config, "probe", "servo_lag_s");
    ec.gains.accel_um_s2 = kAccelMargin * ec.gains.stage_accel_um_s2;
  }
  ec.jacobians[{"fine", "probe"}] = rig->jacobian;
  if (ec.safety.force.empty() && ws.forceSensors.count("probe")) {
    const double range = ws.forceSensors.at("probe")->rangeUN();
    ec.safety.force["probe"] = {0.56 * range, 0.8 * range, "probe", 20.0};
  }
  const double fps = ws.cameras.at("fine")->frameRateHz();
  auto perception =
      std::make_shared<ProbeTipPerception>(params, rig->jacobian, 1.0 / fps, roi_half);
  rig->engine = std::make_unique<Engine>(ws, ec, perception, opt.run);
  perception->setEngine(rig->engine.get());
  if (Status s = rig->engine->initialize(); !s) {
    return s;
  }
  // Frames exposed before the tip was placed are still in flight: tick until the tracker has
  // (re)acquired the tip where it truly is.
  bool seen = false;
  for (int i = 0; i < 30 && !seen; ++i) {
    if (Status s = rig->engine->runTicks(1); !s) {
      return s;
    }
    auto snap = rig->engine->latestSnapshot();
    auto f = snap->features.find("probe_tip");
    seen = f != snap->features.end() && f->second.valid &&
           std::hypot(f->second.position.u_px - tip0->u_px, f->second.position.v_px - tip0->v_px) <
               5.0;
  }
  if (!seen) {
    return makeError(ErrorCode::Internal, "servo rig: the tracker does not see the probe tip");
  }
  return rig;
}

namespace {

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

/// Runs the engine with a task until it ends (or max_ticks), recording the true error every
/// tick. Returns the status of a safety stop.
struct TruthSample {
  double t_s;
  Eigen::Vector2d truth_px;
  Eigen::Vector2d target_px;
  double v_max_um_s;
};

/// not_settled_is_result: a point task that times out unsettled is a measured result (servo-step
/// reports it), not an error.
/// truth_dt_s > 0: the true tip is also sampled between ticks, every truth_dt_s of simulated time
/// (on the simulator's physics grid), with the tick's target: a settling time measured at frame
/// times only would be quantised to a frame period (33 ms at 30 Hz).
Status runRecorded(ServoRig& rig, std::size_t max_ticks, std::vector<TruthSample>& out,
                   const std::function<void(double)>& progress, bool not_settled_is_result,
                   double truth_dt_s = 0.0) {
  for (std::size_t i = 0; i < max_ticks; ++i) {
    if (Status s = rig.engine->runTicks(1); !s) {
      return s;
    }
    auto snap = rig.engine->latestSnapshot();
    if (Status s = safetyStatus(*snap); !s) {
      return s;
    }
    if (snap->task.phase == TaskPhase::Failed &&
        !(not_settled_is_result && snap->task.message.rfind("not settled", 0) == 0)) {
      return makeError(ErrorCode::Internal, "servo task failed: " + snap->task.message);
    }
    if (snap->servo.active) {
      auto t = rig.truthTipPx();
      double vmax = 0;
      for (double v : snap->servo.command_v_um_s) {
        vmax = std::max(vmax, std::abs(v));
      }
      const Eigen::Vector2d target(snap->servo.target.u_px, snap->servo.target.v_px);
      if (t) {
        out.push_back({snap->t_s, {t->u_px, t->v_px}, target, vmax});
      }
      if (truth_dt_s > 0.0 && snap->task.phase == TaskPhase::Running) {
        const double next_tick = snap->t_s + rig.engine->periodS();
        for (double ts = (std::floor(snap->t_s / truth_dt_s) + 1.0) * truth_dt_s;
             ts < next_tick - 1e-6; ts += truth_dt_s) {
          if (Status s = rig.clock->set(fromSeconds(ts)); !s) {
            return s;
          }
          if (Status s = rig.sim.devices.advanceTo(rig.clock->now()); !s) {
            return s.withContext("servo experiment: simulator");
          }
          if (auto tt = rig.truthTipPx()) {
            out.push_back({ts, {tt->u_px, tt->v_px}, target, vmax});
          }
        }
      }
    }
    if (progress) {
      progress(double(i) / double(max_ticks));
    }
    if (snap->task.phase != TaskPhase::Running && i > 2) {
      break;
    }
  }
  return {};
}

std::vector<ParamSpec> controllerParam() {
  return {{"controller",
           ParamType::Text,
           "predictive",
           0,
           0,
           {"predictive", "optimal", "proportional"},
           "",
           "servo law: predictive (ours: latency compensation + feed-forward), optimal (3.7, "
           "thesis Q/L), proportional (3.4)"}};
}

ParamSpec zoomParam() {
  return {"zoom", ParamType::Number, 1.0, 0.75, 11.25, {}, "", "total zoom of the fine camera"};
}

EngineConfig engineConfigFrom(ExperimentContext& ctx,
                              std::function<std::optional<PointPx>()> truth) {
  EngineConfig ec;
  ec.extra_sample_columns = {"truth_u_px", "truth_v_px"};
  ec.extra_sample = [truth](const Snapshot&) {
    auto t = truth();
    return t ? std::vector<double>{t->u_px, t->v_px} : std::vector<double>{};
  };
  (void)ctx;
  return ec;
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

Expected<ExperimentOutcome> runServoStep(ExperimentContext& ctx) {
  const double zoom = ctx.params.number("zoom");
  const double step = ctx.params.number("step_px");
  const std::string axis = ctx.params.text("axis");
  auto law = parseServoLaw(ctx.params.text("controller"));
  if (!law) {
    return law.error();
  }
  Eigen::Vector2d dir = axis == "x"   ? Eigen::Vector2d(1, 0)
                        : axis == "y" ? Eigen::Vector2d(0, 1)
                                      : Eigen::Vector2d(1, 1).normalized();
  ServoRig* rp = nullptr;
  ServoRigOptions opt;
  opt.zoom = zoom;
  opt.run = ctx.run;
  opt.engine = engineConfigFrom(ctx, [&rp] { return rp ? rp->truthTipPx() : std::nullopt; });
  // Start half a step before the centre, so the step is centred in the view. A first rig (without
  // the run folder: it only measures the view) checks that the step fits.
  opt.image_centre_start = true;
  opt.run = nullptr;
  auto rig0 = makeServoRig(ctx.config, ctx.seed, opt);
  if (!rig0) {
    return rig0.error();
  }
  const double w = (*rig0)->width_px, h = (*rig0)->height_px;
  // Both ends of the step must lie in the view with the tracking window around the tip and a
  // window's worth of the probe behind it (the detector fits the probe's edges): a margin of two
  // window half-sizes on each side.
  const double margin = 4.0 * probeRoiHalfPx(zoom);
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
  rig0 = Expected<std::unique_ptr<ServoRig>>(makeError(ErrorCode::Internal, "rebuilt"));
  const Eigen::Vector2d centre((w - 1) / 2.0, (h - 1) / 2.0);
  const Eigen::Vector2d start = centre - 0.5 * step * dir;
  opt.image_centre_start = false;
  opt.start_px = {start.x(), start.y()};
  opt.run = ctx.run;
  for (double d = 0.0; d <= step; d += 5.0) {  // the step's path, start to target
    opt.clear_path_px.push_back({d * dir.x(), d * dir.y()});
  }
  auto rig = makeServoRig(ctx.config, ctx.seed, opt);
  if (!rig) {
    return rig.error();
  }
  rp = rig->get();
  auto t0 = (*rig)->truthTipPx();
  const Eigen::Vector2d target = Eigen::Vector2d(t0->u_px, t0->v_px) + step * dir;
  ServoToPointCommand c;
  c.target = {target.x(), target.y()};
  c.law = *law;
  c.finish_when_settled = false;
  c.timeout_s = 3.0;
  (*rig)->engine->pushCommand(c);
  std::vector<TruthSample> samples;
  const auto ticks =
      static_cast<std::size_t>(std::ceil(c.timeout_s / (*rig)->engine->periodS())) + 5;
  // The truth between frames, on the simulator's 1 ms physics grid.
  constexpr double kTruthDtS = 0.001;
  if (Status s = runRecorded(
          **rig, ticks, samples, [&](double f) { ctx.progress(f, "servoing"); }, true, kTruthDtS);
      !s) {
    return s;
  }
  if (samples.empty()) {
    return makeError(ErrorCode::Internal, "servo-step: no samples recorded");
  }
  // The reference steps at the first tick of the task (the first sample): time zero.
  const double ts0 = samples.front().t_s;
  // Settling: the first time after which the true error stays within 1 px.
  std::size_t settled_at = samples.size();
  for (std::size_t i = samples.size(); i-- > 0;) {
    if ((samples[i].truth_px - target).norm() > 1.0) {
      break;
    }
    settled_at = i;
  }
  const bool settled = settled_at < samples.size();
  const double settling = settled ? samples[settled_at].t_s - ts0 : std::nan("");
  std::vector<double> errs;
  Eigen::Vector2d mean_e = Eigen::Vector2d::Zero();
  std::vector<Eigen::Vector2d> evec;
  double overshoot = 0, vmax = 0;
  for (std::size_t i = 0; i < samples.size(); ++i) {
    const Eigen::Vector2d e = samples[i].truth_px - target;
    overshoot = std::max(overshoot, e.dot(dir));
    vmax = std::max(vmax, samples[i].v_max_um_s);
    if (settled && i >= settled_at) {
      errs.push_back(e.norm());
      evec.push_back(e);
      mean_e += e;
    }
  }
  double prec_px = 0;
  if (!evec.empty()) {
    mean_e /= double(evec.size());
    for (const auto& e : evec) {
      prec_px += (e - mean_e).squaredNorm();
    }
    prec_px = std::sqrt(prec_px / double(evec.size()));
  }
  const Stats es = stats(errs);
  const double upx = (*rig)->um_per_px;
  // The physical bound: each probe axis moves its share of the step (J^+, as the servo does) and
  // its share of the 1 px band, at the stage's rated acceleration and velocity.
  double least_s = 0.0;
  {
    const double accel = simStageNumber(ctx.config, "probe", "acceleration_um_s2");
    const double v_max = simStageNumber(ctx.config, "probe", "max_velocity_um_s");
    const Eigen::VectorXd d_um = pseudoInverse((*rig)->jacobian) * (step * dir);
    for (Eigen::Index i = 0; accel > 0.0 && v_max > 0.0 && i < d_um.size(); ++i) {
      const double d = std::abs(d_um(i));
      least_s = std::max(least_s, leastSettlingS(d, d / step, accel, v_max));
    }
  }
  ExperimentOutcome out;
  // Not settled: there is no settled part to measure accuracy and precision over (null).
  auto ifSettled = [settled](double x) { return settled ? nlohmann::json(x) : nlohmann::json(); };
  out.metrics = {{"settling_time_s", ifSettled(settling)},
                 {"accuracy_um", ifSettled(es.mean * upx)},
                 {"precision_um", ifSettled(prec_px * upx)},
                 {"accuracy_px", ifSettled(es.mean)},
                 {"overshoot_px", overshoot},
                 {"max_velocity_um_s", vmax},
                 {"least_settling_time_s", least_s > 0.0 ? nlohmann::json(least_s) : nullptr}};
  out.ground_truth = {
      {"um_per_px", upx},
      {"zoom", zoom},
      {"start_px", {t0->u_px, t0->v_px}},
      {"target_px", {target.x(), target.y()}},
      {"final_truth_px", {samples.back().truth_px.x(), samples.back().truth_px.y()}},
      {"precision_px", prec_px},
      {"frame_period_s", (*rig)->engine->periodS()}};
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
  ServoRig* rp = nullptr;
  ServoRigOptions opt;
  opt.zoom = zoom;
  opt.run = ctx.run;
  opt.engine = engineConfigFrom(ctx, [&rp] { return rp ? rp->truthTipPx() : std::nullopt; });
  // Paths of 5.1.1 (figs 5.4-5.6), sized to the view: circle radius / square side / sine amplitude.
  TrajectoryCommand c;
  c.path.kind = *kind;
  c.path.size_px = *kind == PathKind::Square ? 80.0 : 40.0;
  c.path.period_s = 8.0;
  c.path.length_px = 120.0;
  c.path.direction_px = {1, 0};
  c.duration_s = 8.0;
  c.law = *law;
  opt.image_centre_start = false;
  // Start so that the path stays centred: circle centre one radius to the left of the start.
  ServoRigOptions probe = opt;
  probe.image_centre_start = true;
  probe.run = nullptr;  // this rig only measures the view
  auto rig0 = makeServoRig(ctx.config, ctx.seed, probe);
  if (!rig0) {
    return rig0.error();
  }
  const double w = (*rig0)->width_px, h = (*rig0)->height_px;
  rig0 = Expected<std::unique_ptr<ServoRig>>(makeError(ErrorCode::Internal, "rebuilt"));
  Eigen::Vector2d centre((w - 1) / 2.0, (h - 1) / 2.0);
  Eigen::Vector2d start = centre;
  if (*kind == PathKind::Circle) {
    start.x() += c.path.size_px;
  } else if (*kind == PathKind::Square) {
    start -= Eigen::Vector2d(c.path.size_px / 2, c.path.size_px / 2);
  } else if (*kind == PathKind::Sine) {
    start.x() -= c.path.length_px / 2;
  }
  opt.start_px = {start.x(), start.y()};
  if (auto path = Trajectory::create([&] {
        TrajectorySpec sp = c.path;
        sp.origin_px = {0.0, 0.0};
        return sp;
      }());
      path) {
    for (double t = 0.0; t <= c.duration_s; t += c.path.period_s / 64.0) {
      const Eigen::Vector2d p = path->positionPx(t);
      opt.clear_path_px.push_back({p.x(), p.y()});  // the path the tip will travel
    }
  }
  auto rig = makeServoRig(ctx.config, ctx.seed, opt);
  if (!rig) {
    return rig.error();
  }
  rp = rig->get();
  (*rig)->engine->pushCommand(c);
  std::vector<TruthSample> samples;
  const auto ticks =
      static_cast<std::size_t>(std::ceil(c.duration_s / (*rig)->engine->periodS())) + 5;
  if (Status s = runRecorded(
          **rig, ticks, samples, [&](double f) { ctx.progress(f, "tracking"); }, false);
      !s) {
    return s;
  }
  std::vector<double> errs;
  for (const auto& s : samples) {
    errs.push_back((s.truth_px - s.target_px).norm());
  }
  const Stats es = stats(errs);
  const double upx = (*rig)->um_per_px;
  ExperimentOutcome out;
  out.metrics = {{"accuracy_um", es.mean * upx},
                 {"precision_um", es.stddev * upx},
                 {"rms_error_px", es.rms},
                 {"max_error_px", es.max}};
  out.ground_truth = {{"um_per_px", upx},
                      {"zoom", zoom},
                      {"path", std::string(pathKindName(*kind))},
                      {"size_px", c.path.size_px},
                      {"period_s", c.path.period_s},
                      {"samples", samples.size()}};
  out.passed = !errs.empty() && es.rms <= 0.5;
  ctx.progress(1.0, "done");
  return out;
}

}  // namespace

void registerServoExperiments(ExperimentRegistry& registry) {
  Experiment step;
  step.name = "servo-step";
  step.summary = "visual servoing step response of the probe tip in the fine view (table 5.1)";
  step.params = {
      zoomParam(),
      {"step_px", ParamType::Number, 50.0, 1.0, 2000.0, {}, "px", "step size in the fine image"},
      {"axis", ParamType::Text, "x", 0, 0, {"x", "y", "xy"}, "", "step direction (xy: diagonal)"}};
  for (auto& p : controllerParam()) {
    step.params.push_back(p);
  }
  step.run = runServoStep;
  (void)registry.add(std::move(step));

  Experiment track;
  track.name = "servo-track";
  track.summary = "visual servoing trajectory following in the fine view (table 5.2)";
  track.params = {
      {"path", ParamType::Text, "circle", 0, 0, {"circle", "square", "sine"}, "", "trajectory"},
      zoomParam()};
  for (auto& p : controllerParam()) {
    track.params.push_back(p);
  }
  track.run = runServoTrack;
  (void)registry.add(std::move(track));
}

}  // namespace umanip
