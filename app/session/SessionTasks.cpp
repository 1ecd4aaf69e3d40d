// SPDX-License-Identifier: GPL-3.0-or-later
// The session's task factory: each task of this workstation by name, built from JSON parameters
// with what the session knows (the probe-tip pipeline's detector, the cameras' pixel sizes, the
// servo gains from the stages' rated dynamics, the calibration keeper). The window's buttons and
// the command line start tasks through these.
#include <algorithm>
#include <cmath>

#include "app/session/ProbeAxis.h"
#include "app/session/Session.h"
#include "core/perception/GripperPipeline.h"
#include "core/perception/ProbeTipPipeline.h"
#include "core/tasks/AutofocusTask.h"
#include "core/tasks/CompressTask.h"
#include "core/tasks/JacobianBootstrap.h"
#include "core/tasks/PatternTask.h"
#include "core/tasks/PushTask.h"
#include "core/tasks/ServoTask.h"
#include "core/tasks/VirtualPatternTask.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

/// The part of a servo or trajectory task every maker sets alike: the camera, the probe's stage,
/// the law by name, the gains, and the locator its Jacobian bootstrap measures with.
Expected<ServoTaskConfig> servoBase(const std::string& camera, const std::string& stage,
                                    const std::string& law_name, const ServoGains& gains,
                                    const FeatureLocator& locate) {
  auto law = parseServoLaw(law_name);
  if (!law) {
    return law.error();
  }
  ServoTaskConfig c;
  c.camera = camera;
  c.stage = stage;
  c.law = *law;
  c.gains = gains;
  c.bootstrap.locate = locate;
  return c;
}

/// The optimal law's Q and L of (3.6) from a task's parameters (q1, q2: Q's diagonal; l1, l2: L's,
/// the last repeating for further axes), the thesis's (5.1.1) when absent; refused when not
/// positive.
Status optimalGains(const nlohmann::json& p, const std::string& t, ServoGains& g) {
  const char* keys[] = {"q1", "q2", "l1", "l2"};
  double* slots[] = {&g.q_diag(0), &g.q_diag(1), nullptr, nullptr};
  g.l_diag.resize(2, g.l_diag.empty() ? 0.05 : g.l_diag.back());
  slots[2] = &g.l_diag[0];
  slots[3] = &g.l_diag[1];
  for (int i = 0; i < 4; ++i) {
    auto v = numberParam(p, t, keys[i], *slots[i]);
    if (!v) {
      return v.error();
    }
    if (!(*v > 0.0)) {
      return makeError(ErrorCode::InvalidArgument,
                       t + ": " + keys[i] + "=" + formatNumber(*v) + " must be positive");
    }
    *slots[i] = *v;
  }
  return checkGains(g);
}

/// The tool a servo or trajectory task moves: the probe's tip (its stage, the tip pipeline's
/// locator) or the centre of the gripper's opening (thesis 5.1.1: the gripper stage, the gripper
/// pipeline's feature and locator, in the pipeline's camera only).
struct ServoTool {
  std::string stage, feature;
  FeatureLocator locate;
};
Expected<ServoTool> servoTool(const std::string& t, const std::string& tool,
                              const std::string& camera, const std::string& probe_camera,
                              const std::string& probe_stage, const FeatureLocator& locate_tip,
                              const std::shared_ptr<GripperPipeline>& gripper) {
  if (tool == "probe") {
    if (camera != probe_camera) {
      return makeError(ErrorCode::InvalidArgument, t + ": the probe tip is tracked in camera '" +
                                                       probe_camera + "' only, not '" + camera +
                                                       "'");
    }
    return ServoTool{probe_stage, "probe_tip", locate_tip};
  }
  if (tool == "gripper") {
    if (!gripper) {
      return makeError(ErrorCode::InvalidArgument,
                       t + ": this workstation has no gripper pipeline (no gripper stage, or "
                           "perception.gripper is off)");
    }
    if (camera != gripper->config().camera) {
      return makeError(ErrorCode::InvalidArgument,
                       t + ": the gripper opening is tracked in camera '" +
                           gripper->config().camera + "' only, not '" + camera + "'");
    }
    return ServoTool{
        gripper->config().stage, gripper->config().feature,
        [gripper](const cv::Mat& img, const cv::Rect& roi) { return gripper->locate(img, roi); }};
  }
  return makeError(ErrorCode::InvalidArgument,
                   t + ": tool=" + tool + " is not one of probe, gripper");
}

Expected<std::shared_ptr<Task>> asTask(Expected<std::shared_ptr<ServoTask>> t) {
  if (!t) {
    return t.error();
  }
  return std::shared_ptr<Task>(*t);
}

}  // namespace

void Session::registerTasks() {
  const std::string cam0 = m_probe_camera;
  const std::string stage0 = m_probe_stage;
  const ServoGains gains = m_gains;
  // The probe tip's locator (the pipeline's detector with the parameters its search found): what
  // the Jacobian bootstrap and the virtual pattern measure with. Runs on the engine thread.
  std::shared_ptr<ProbeTipPipeline> tip = m_probe_tip;
  std::shared_ptr<GripperPipeline> gripper = m_gripper;
  FeatureLocator locate_tip;
  if (tip) {
    locate_tip = [tip](const cv::Mat& img, const cv::Rect& roi) { return tip->locate(img, roi); };
  }

  (void)m_tasks.add(
      "servo",
      "servo the probe tip (tool=probe) or the gripper opening's centre (tool=gripper) to an "
      "image point (u_px, v_px) of a camera (thesis 5.1.1)",
      [cam0, stage0, gains, locate_tip,
       gripper](const nlohmann::json& p) -> Expected<std::shared_ptr<Task>> {
        const std::string t = "servo";
        if (Status s =
                checkParamKeys(p, t,
                               {"camera", "tool", "u_px", "v_px", "law", "tolerance_px", "hold_s",
                                "timeout_s", "finish_when_settled", "q1", "q2", "l1", "l2"});
            !s) {
          return s;
        }
        if (!p.contains("u_px") || !p.contains("v_px")) {
          return makeError(ErrorCode::InvalidArgument, "servo: needs u_px and v_px");
        }
        UMANIP_PARAM(camera, textParam(p, t, "camera", cam0));
        UMANIP_PARAM(u, numberParam(p, t, "u_px", 0.0));
        UMANIP_PARAM(v, numberParam(p, t, "v_px", 0.0));
        UMANIP_PARAM(law_name, textParam(p, t, "law", "predictive"));
        UMANIP_PARAM(tol, numberParam(p, t, "tolerance_px", 1.0));
        UMANIP_PARAM(hold, numberParam(p, t, "hold_s", 0.1));
        UMANIP_PARAM(timeout, numberParam(p, t, "timeout_s", 10.0));
        UMANIP_PARAM(finish, boolParam(p, t, "finish_when_settled", true));
        UMANIP_PARAM(tool_name, textParam(p, t, "tool", "probe"));
        auto tool = servoTool(t, tool_name, camera, cam0, stage0, locate_tip, gripper);
        if (!tool) {
          return tool.error();
        }
        auto base = servoBase(camera, tool->stage, law_name, gains, tool->locate);
        if (!base) {
          return base.error();
        }
        ServoTaskConfig c = *base;
        c.feature = tool->feature;
        if (Status s = optimalGains(p, t, c.gains); !s) {
          return s;
        }
        c.target = PointPx{u, v};
        c.tolerance_px = tol;
        c.hold_s = hold;
        c.timeout_s = timeout;
        c.finish_when_settled = finish;
        return asTask(ServoTask::create(c));
      });

  (void)m_tasks.add(
      "trajectory",
      "follow a circle, square or sine with the probe tip or the gripper opening (tool) from where "
      "it is (thesis 5.1.1)",
      [cam0, stage0, gains, locate_tip,
       gripper](const nlohmann::json& p) -> Expected<std::shared_ptr<Task>> {
        const std::string t = "trajectory";
        if (Status s = checkParamKeys(p, t,
                                      {"camera", "tool", "path", "size_px", "period_s",
                                       "duration_s", "length_px", "law", "q1", "q2", "l1", "l2"});
            !s) {
          return s;
        }
        UMANIP_PARAM(camera, textParam(p, t, "camera", cam0));
        UMANIP_PARAM(path, textParam(p, t, "path", "circle"));
        UMANIP_PARAM(size, numberParam(p, t, "size_px", 40.0));
        UMANIP_PARAM(period, numberParam(p, t, "period_s", 8.0));
        UMANIP_PARAM(duration, numberParam(p, t, "duration_s", 8.0));
        UMANIP_PARAM(law_name, textParam(p, t, "law", "predictive"));
        auto kind = parsePathKind(path);
        if (!kind) {
          return kind.error();
        }
        UMANIP_PARAM(length,
                     numberParam(p, t, "length_px", *kind == PathKind::Sine ? 2.0 * size : 0.0));
        UMANIP_PARAM(tool_name, textParam(p, t, "tool", "probe"));
        auto tool = servoTool(t, tool_name, camera, cam0, stage0, locate_tip, gripper);
        if (!tool) {
          return tool.error();
        }
        auto base = servoBase(camera, tool->stage, law_name, gains, tool->locate);
        if (!base) {
          return base.error();
        }
        ServoTaskConfig c = *base;
        c.feature = tool->feature;
        if (Status s = optimalGains(p, t, c.gains); !s) {
          return s;
        }
        TrajectorySpec spec;
        spec.kind = *kind;
        spec.size_px = size;
        spec.period_s = period;
        spec.length_px = length;
        spec.direction_px = {1.0, 0.0};
        c.path = spec;
        c.timeout_s = duration;
        return asTask(ServoTask::create(c));
      });

  (void)m_tasks.add(
      "bootstrap",
      "measure the image Jacobian of a camera and the probe's (or the gripper's) stage by small "
      "moves",
      [cam0, stage0, locate_tip,
       gripper](const nlohmann::json& p) -> Expected<std::shared_ptr<Task>> {
        const std::string t = "bootstrap";
        if (Status s = checkParamKeys(p, t, {"camera", "stage"}); !s) {
          return s;
        }
        UMANIP_PARAM(camera, textParam(p, t, "camera", cam0));
        UMANIP_PARAM(stage, textParam(p, t, "stage", stage0));
        const bool grip = gripper && stage == gripper->config().stage && stage != stage0;
        if (!grip && (camera != cam0 || stage != stage0)) {
          return makeError(ErrorCode::InvalidArgument,
                           "bootstrap: it measures the probe tip, in camera '" + cam0 +
                               "' moved by stage '" + stage0 + "', or the gripper opening (not " +
                               camera + "/" + stage + ")");
        }
        FeatureLocator locate = locate_tip;
        if (grip) {
          auto tool = servoTool(t, "gripper", camera, cam0, stage0, locate_tip, gripper);
          if (!tool) {
            return tool.error();
          }
          locate = tool->locate;
        }
        if (!locate) {
          return makeError(ErrorCode::InvalidState,
                           "bootstrap: this workstation tracks no probe tip");
        }
        JacobianBootstrapConfig c;
        c.camera = camera;
        c.stage = stage;
        c.locate = locate;
        if (Status s = checkJacobianBootstrapConfig(c); !s) {
          return s;
        }
        return std::shared_ptr<Task>(std::make_shared<JacobianBootstrapTask>(c));
      });

  Engine* engine = m_engine.get();
  (void)m_tasks.add(
      "autofocus",
      "focus a camera by sweeping the focus drive around its position now and refining on the "
      "peak (method sweep), or by the Fibonacci search of 3.1.4 (method fibonacci), on a window "
      "around the probe tip when it is tracked there, else at the image centre",
      [cam0, engine](const nlohmann::json& p) -> Expected<std::shared_ptr<Task>> {
        const std::string t = "autofocus";
        if (Status s = checkParamKeys(p, t,
                                      {"camera", "half_range_um", "resolution_um", "measure",
                                       "coarse_step_um", "window_px", "method"});
            !s) {
          return s;
        }
        UMANIP_PARAM(camera, textParam(p, t, "camera", cam0));
        UMANIP_PARAM(half, numberParam(p, t, "half_range_um", 300.0));
        UMANIP_PARAM(res, numberParam(p, t, "resolution_um", 5.0));
        UMANIP_PARAM(measure_name, textParam(p, t, "measure", "normalized_variance"));
        UMANIP_PARAM(coarse, numberParam(p, t, "coarse_step_um", 0.0));
        UMANIP_PARAM(window, numberParam(p, t, "window_px", 100.0));
        UMANIP_PARAM(method, textParam(p, t, "method", "sweep"));
        if (method != "sweep" && method != "fibonacci") {
          return makeError(ErrorCode::InvalidArgument,
                           "autofocus: method=\"" + method + "\" is not one of sweep, fibonacci");
        }
        auto measure = vision::parseFocusMeasure(measure_name);
        if (!measure) {
          return measure.error();
        }
        SnapshotPtr snap = engine->latestSnapshot();
        if (!snap || !snap->optics) {
          return makeError(ErrorCode::InvalidState,
                           "autofocus: this workstation has no focus drive");
        }
        auto view = snap->cameras.find(camera);
        if (view == snap->cameras.end() || !view->second.frame) {
          return makeError(ErrorCode::InvalidState,
                           "autofocus: no frame from camera '" + camera + "' yet");
        }
        const cv::Size size = view->second.frame->image.size();
        cv::Point2d centre(size.width / 2.0, size.height / 2.0);
        for (const auto& [name, f] : snap->features) {
          if (name == "probe_tip" && f.valid && f.camera == camera) {
            centre = {f.position.u_px, f.position.v_px};
          }
        }
        const int halfw = std::max(8, static_cast<int>(std::lround(0.5 * window)));
        AutofocusConfig c;
        c.camera = camera;
        c.roi = cv::Rect(static_cast<int>(centre.x) - halfw, static_cast<int>(centre.y) - halfw,
                         2 * halfw, 2 * halfw) &
                cv::Rect(0, 0, size.width, size.height);
        c.measure = *measure;
        const OpticsView& o = *snap->optics;
        c.min_um = std::max(o.focus_min_um, o.focus_um - half);
        c.max_um = std::min(o.focus_max_um, o.focus_um + half);
        c.resolution_um = res;
        c.coarse_step_um = coarse;
        c.sweep = method == "sweep";
        if (Status s = checkAutofocusConfig(c); !s) {
          return s;
        }
        return std::shared_ptr<Task>(std::make_shared<AutofocusTask>(c));
      });

  registerCalibrationTasks();

  // The probe's horizontal axis in the stage frame (the instrument's geometry): the planner never
  // pushes a sphere toward the probe's body.
  std::optional<Eigen::Vector2d> push_axis;
  if (const std::vector<double> a3 = probeSensingAxis(m_config); a3.size() == 3) {
    const Eigen::Vector2d h(a3[0], a3[1]);
    if (h.norm() > 0.1) {
      push_axis = h.normalized();
    }
  }
  (void)m_tasks.add(
      "push",
      "push the sphere near an image point to a target point with the probe, planned round the "
      "other spheres and watching the force (3.3)",
      [cam0, stage0, push_axis](const nlohmann::json& p) -> Expected<std::shared_ptr<Task>> {
        const std::string t = "push";
        if (Status s = checkParamKeys(p, t,
                                      {"camera", "sphere_u_px", "sphere_v_px", "target_u_px",
                                       "target_v_px", "sphere_diameter_um", "tolerance_um",
                                       "force_limit_uN", "push_v_um_s", "probe_radius_um"});
            !s) {
          return s;
        }
        for (const char* k : {"sphere_u_px", "sphere_v_px", "target_u_px", "target_v_px"}) {
          if (!p.contains(k)) {
            return makeError(ErrorCode::InvalidArgument, std::string("push: needs ") + k);
          }
        }
        UMANIP_PARAM(camera, textParam(p, t, "camera", cam0));
        UMANIP_PARAM(su, numberParam(p, t, "sphere_u_px", 0.0));
        UMANIP_PARAM(sv, numberParam(p, t, "sphere_v_px", 0.0));
        UMANIP_PARAM(tu, numberParam(p, t, "target_u_px", 0.0));
        UMANIP_PARAM(tv, numberParam(p, t, "target_v_px", 0.0));
        UMANIP_PARAM(diameter, numberParam(p, t, "sphere_diameter_um", 70.0));
        UMANIP_PARAM(tol, numberParam(p, t, "tolerance_um", 1.0));
        UMANIP_PARAM(force, numberParam(p, t, "force_limit_uN", 400.0));
        UMANIP_PARAM(speed, numberParam(p, t, "push_v_um_s", 20.0));
        UMANIP_PARAM(probe_r, numberParam(p, t, "probe_radius_um", 3.0));
        PushTaskConfig c;
        c.camera = camera;
        c.stage = stage0;
        c.sphere_px = {su, sv};
        c.target_px = {tu, tv};
        c.sphere_diameter_um = diameter;
        c.tolerance_um = tol;
        c.force_limit_uN = force;
        c.push_v_um_s = speed;
        c.planner.probe_radius_um = probe_r;
        c.planner.probe_axis = push_axis;
        auto task = PushTask::create(c);
        if (!task) {
          return task.error();
        }
        return std::shared_ptr<Task>(*task);
      });

  // The z movement needs the side view (and its tip pipeline); without a side camera the pattern
  // pushes at the probe's height, as the operator left it.
  const bool has_side = m_devices.cameras.count("side") && m_devices.cameras.at("side");
  const bool has_coarse = m_devices.cameras.count("coarse") && m_devices.cameras.at("coarse");
  (void)m_tasks.add(
      "pattern",
      "push spheres into a pattern of image points (targets: [[u_px, v_px], ...]) with the probe, "
      "assigned, ordered and planned round the other spheres, each placed sphere checked again "
      "(3.3.1)",
      [cam0, stage0, push_axis, has_side,
       has_coarse](const nlohmann::json& p) -> Expected<std::shared_ptr<Task>> {
        const std::string t = "pattern";
        if (Status s =
                checkParamKeys(p, t, {"camera",           "targets",           "sphere_diameter_um",
                                      "tolerance_um",     "tolerance_px",      "hold_tolerance_um",
                                      "planner",          "force_limit_uN",    "push_v_um_s",
                                      "long_push_v_um_s", "travel_v_um_s",     "probe_radius_um",
                                      "max_repushes",     "line_tolerance_um", "go_home",
                                      "timeout_s",        "z_from_side",       "contact_height_um",
                                      "explore",          "coarse_camera"});
            !s) {
          return s;
        }
        if (!p.contains("targets") || !p["targets"].is_array()) {
          return makeError(ErrorCode::InvalidArgument,
                           "pattern: needs targets, an array of [u_px, v_px]");
        }
        PatternTaskConfig c;
        for (std::size_t i = 0; i < p["targets"].size(); ++i) {
          const auto& q = p["targets"][i];
          if (!q.is_array() || q.size() != 2 || !q[0].is_number() || !q[1].is_number()) {
            return makeError(ErrorCode::InvalidArgument, "pattern.targets[" + std::to_string(i) +
                                                             "]=" + q.dump() +
                                                             ": expected [u_px, v_px]");
          }
          c.targets_px.push_back({q[0].get<double>(), q[1].get<double>()});
        }
        UMANIP_PARAM(camera, textParam(p, t, "camera", cam0));
        UMANIP_PARAM(diameter, numberParam(p, t, "sphere_diameter_um", 70.0));
        UMANIP_PARAM(tol, numberParam(p, t, "tolerance_um", 1.0));
        UMANIP_PARAM(hold, numberParam(p, t, "hold_tolerance_um", std::max(2.0, 2.0 * tol)));
        UMANIP_PARAM(planner, textParam(p, t, "planner", "ours"));
        UMANIP_PARAM(force, numberParam(p, t, "force_limit_uN", 400.0));
        // Faster than the single push's defaults: the push line is checked every frame, so a
        // sphere that slips off at speed is caught. These are push-pattern's defaults, with which
        // grid9 is placed within 0.23 px at 10.6-15.6 spheres a minute (README, Pushing).
        UMANIP_PARAM(speed, numberParam(p, t, "push_v_um_s", 100.0));
        // A push that does not end at the target is measured again: faster.
        UMANIP_PARAM(long_speed, numberParam(p, t, "long_push_v_um_s", 400.0));
        UMANIP_PARAM(travel, numberParam(p, t, "travel_v_um_s", 1000.0));
        // The tighter of tolerance_um and this in the camera's image, as tight at every zoom.
        UMANIP_PARAM(tol_px, numberParam(p, t, "tolerance_px", 0.2));
        UMANIP_PARAM(probe_r, numberParam(p, t, "probe_radius_um", 3.0));
        UMANIP_PARAM(repushes, numberParam(p, t, "max_repushes", 3.0));
        UMANIP_PARAM(line_tol, numberParam(p, t, "line_tolerance_um", 4.0));
        UMANIP_PARAM(home, boolParam(p, t, "go_home", true));
        UMANIP_PARAM(timeout, numberParam(p, t, "timeout_s", 900.0));
        UMANIP_PARAM(z_side, boolParam(p, t, "z_from_side", has_side));
        UMANIP_PARAM(contact_h, numberParam(p, t, "contact_height_um", 0.0));
        UMANIP_PARAM(explore, boolParam(p, t, "explore", true));
        // The wide view joins the exploration's map when there is one ("": none).
        UMANIP_PARAM(coarse, textParam(p, t, "coarse_camera", has_coarse ? "coarse" : ""));
        auto method = parsePatternMethod(planner);
        if (!method) {
          return method.error();
        }
        c.camera = camera;
        c.stage = stage0;
        c.sphere_diameter_um = diameter;
        c.tolerance_um = tol;
        c.tolerance_px = tol_px;
        c.hold_tolerance_um = hold;
        c.method = *method;
        c.max_repushes = static_cast<int>(repushes);
        c.go_home = home;
        c.timeout_s = timeout;
        c.travel_v_um_s = travel;
        c.push.force_limit_uN = force;
        c.push.push_v_um_s = speed;
        c.push.long_push_v_um_s = long_speed;
        c.push.travel_v_um_s = travel;
        c.push.line_tolerance_um = line_tol;
        c.push.planner.probe_radius_um = probe_r;
        c.push.planner.probe_axis = push_axis;
        c.height_from_side = z_side;
        c.height.height_um = contact_h;
        c.explore = explore;
        c.coarse_camera = coarse;
        auto task = PatternTask::create(c);
        if (!task) {
          return task.error();
        }
        return std::shared_ptr<Task>(*task);
      });

  // The compression presses along the probe's own horizontal direction, the sensing axis from the
  // config's probe geometry. With align (the default) it first puts the probe on the line through
  // the embryo's centre from the top (the probe's camera) and the side view; without, from where
  // the tip is (the operator aligned it, as the thesis does). Deformation from vision tracks the
  // contact in the probe's camera and needs the alignment (the centre).
  const std::vector<double> axis = probeSensingAxis(m_config);
  (void)m_tasks.add(
      "compress",
      "compress an embryo along the probe's axis and fit the membrane model (4.40, 5.2.3), the "
      "force kept below its limit; align: first onto the line through the embryo's centre (top "
      "and side views); learn_play: the stage's play first, by strokes away from the embryo; "
      "deformation: encoders or vision",
      [stage0, cam0, axis, has_side](const nlohmann::json& p) -> Expected<std::shared_ptr<Task>> {
        const std::string t = "compress";
        if (Status s = checkParamKeys(
                p, t,
                {"speed_um_s", "max_force_uN", "max_indentation_um", "max_approach_um", "variant",
                 "force_safe", "align", "deformation", "learn_play"});
            !s) {
          return s;
        }
        UMANIP_PARAM(align, boolParam(p, t, "align", has_side));
        UMANIP_PARAM(deformation, textParam(p, t, "deformation", "encoders"));
        UMANIP_PARAM(speed, numberParam(p, t, "speed_um_s", 5.0));
        UMANIP_PARAM(force, numberParam(p, t, "max_force_uN", 1000.0));
        UMANIP_PARAM(indent, numberParam(p, t, "max_indentation_um", 300.0));
        UMANIP_PARAM(approach, numberParam(p, t, "max_approach_um", 200.0));
        UMANIP_PARAM(variant, textParam(p, t, "variant", "full"));
        UMANIP_PARAM(safe, boolParam(p, t, "force_safe", true));
        UMANIP_PARAM(learn_play, boolParam(p, t, "learn_play", true));
        const double h = std::hypot(axis[0], axis[1]);
        if (h < 1e-6) {
          return makeError(ErrorCode::InvalidArgument,
                           "compress: the probe's axis is vertical: it cannot push sideways");
        }
        CompressConfig c;
        c.stage = stage0;
        c.sensor = "probe";
        c.direction = {axis[0] / h, axis[1] / h, 0.0};
        c.sensor_axis = axis;
        c.speed_um_s = speed;
        c.max_force_uN = force;
        c.max_indentation_um = indent;
        c.max_approach_um = approach;
        c.variant = variant;
        c.force_safe = safe;
        c.learn_play = learn_play;
        if (align && !has_side) {
          return makeError(ErrorCode::InvalidArgument,
                           "compress: align needs a side camera (this workstation has none)");
        }
        c.align = align;
        c.alignment.top_camera = cam0;
        c.alignment.side_camera = "side";
        c.deformation = deformation;
        if (deformation == "vision") {
          if (!align) {
            return makeError(ErrorCode::InvalidArgument,
                             "compress: deformation=vision needs align=true (the tracker needs "
                             "the embryo's centre)");
          }
          c.vision_camera = cam0;
        }
        if (Status s = checkCompressConfig(c); !s) {
          return s;
        }
        return std::shared_ptr<Task>(std::make_shared<CompressTask>(c));
      });
}

}  // namespace umanip
