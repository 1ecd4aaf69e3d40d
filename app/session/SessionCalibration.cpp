// SPDX-License-Identifier: GPL-3.0-or-later
// The session's calibration tasks (thesis 4.2):
//   "calibrate"           a virtual pattern (4.2.2) traced by a tool in a camera's view: the probe
//                         (fine, coarse or side camera), the gripper (fine) or the sample stage
//                         (a sphere on it, fine or coarse); each calibrated to its own stage frame;
//   "calibrate-glass"     a lithographic glass of circles or squares (4.2.1) under a top camera;
//   "accept-calibration"  the operator's acceptance of a reviewed result (the wizard): saved to the
//                         store and its Jacobian installed at once.
// A combination that cannot work is refused by the maker, before anything moves, with the reason.
#include <algorithm>
#include <cmath>
#include <memory>

#include "app/session/CalibrationKeeper.h"
#include "app/session/Session.h"
#include "core/perception/GripperPipeline.h"
#include "core/perception/ProbeTipPipeline.h"
#include "core/perception/SideTipPipeline.h"
#include "core/tasks/GlassPatternTask.h"
#include "core/tasks/VirtualPatternTask.h"
#include "core/vision/Probe.h"
#include "core/vision/ProbeSearch.h"
#include "core/vision/Spheres.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

Status refuse(const std::string& why) {
  return makeError(ErrorCode::InvalidArgument, "calibrate: " + why);
}

/// The probe tip in a top camera without a pipeline of its own (the coarse view): the first call
/// searches the whole image for the probe (vision::ProbeSearch, run to its end), later calls
/// detect the tip with the parameters found. One per task.
FeatureLocator searchingProbeLocator() {
  auto params = std::make_shared<std::optional<vision::ProbeTopParams>>();
  return [params](const cv::Mat& img, const cv::Rect& roi) -> Expected<Eigen::Vector2d> {
    if (!*params) {
      auto search = vision::ProbeSearch::create(img);
      if (!search) {
        return search.error();
      }
      while (!search->step()) {
      }
      if (!search->result()) {
        return search->result().error();
      }
      *params = search->result()->params;
    }
    auto tip = vision::detectProbeTipTop(img, **params, roi);
    if (!tip) {
      return tip.error();
    }
    return Eigen::Vector2d(tip->u_px, tip->v_px);
  };
}

/// A sphere lying on the sample stage's glass: the single sphere nearest the search window's
/// centre, or (a whole-image search) nearest where it was last found (the image centre at first).
/// One per task.
FeatureLocator sphereLocator() {
  auto last = std::make_shared<std::optional<Eigen::Vector2d>>();
  return [last](const cv::Mat& img, const cv::Rect& roi) -> Expected<Eigen::Vector2d> {
    const cv::Rect r = roi & cv::Rect(0, 0, img.cols, img.rows);
    auto d = vision::detectSpheres(img, vision::SphereDetectorParams{}, r);
    if (!d) {
      return d.error();
    }
    if (d->spheres.empty()) {
      return makeError(ErrorCode::NotSupported,
                       "sample: no single sphere found " +
                           std::string(r.area() > 0 ? "in the search window" : "in the image"));
    }
    const Eigen::Vector2d ref =
        r.area() > 0 ? Eigen::Vector2d(r.x + 0.5 * (r.width - 1), r.y + 0.5 * (r.height - 1))
        : *last      ? **last
                     : Eigen::Vector2d(0.5 * (img.cols - 1), 0.5 * (img.rows - 1));
    const vision::Sphere* best = nullptr;
    double best_d = 1e300;
    for (const vision::Sphere& s : d->spheres) {
      const double dd = std::hypot(s.u_px - ref.x(), s.v_px - ref.y());
      if (dd < best_d) {
        best_d = dd;
        best = &s;
      }
    }
    *last = Eigen::Vector2d(best->u_px, best->v_px);
    return **last;
  };
}

/// A reviewed calibration result (a calibrate or calibrate-glass task's, run with save=false)
/// accepted by the operator: saved to the store through the keeper and its Jacobian installed, in
/// one tick. Refuses a result that is not a calibration (naming the field).
class AcceptCalibrationTask final : public Task {
 public:
  AcceptCalibrationTask(std::shared_ptr<CalibrationKeeper> keeper, std::string camera,
                        std::string stage, std::string method, calib::CalibrationResult result,
                        ImageJacobian j, std::optional<double> zoom, nlohmann::json notes)
      : m_keeper(std::move(keeper)),
        m_camera(std::move(camera)),
        m_stage(std::move(stage)),
        m_method(std::move(method)),
        m_cal(std::move(result)),
        m_j(std::move(j)),
        m_zoom(zoom),
        m_notes(std::move(notes)) {}
  std::string name() const override { return "accept-calibration"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext&) override {
    return std::vector<PlannedTarget>{};
  }
  TaskStep step(const TaskContext&) override {
    TaskStep s;
    auto saved = m_keeper->accept(m_camera, m_stage, m_method, m_cal, m_j, m_zoom, m_notes);
    const bool no_store = !saved && saved.error().code() == ErrorCode::InvalidState;
    if (!saved && !no_store) {
      s.phase = TaskPhase::Failed;
      s.message = "accept-calibration: not saved, so not used: " + saved.error().message();
      m_result = {{"error", s.message}};
      return s;
    }
    if (m_j.size() > 0) {
      s.jacobians.push_back({{m_camera, m_stage}, m_j});
    }
    if (saved) {
      m_result = {{"saved_to", *saved}, {"camera", m_camera}, {"stage", m_stage}};
      s.events.push_back({"calibration_saved", *saved, {{"file", *saved}}});
      s.message = "calibration of " + m_camera + "/" + m_stage + " saved to " + *saved;
    } else {
      m_result = {{"not_saved", saved.error().message()}, {"camera", m_camera}, {"stage", m_stage}};
      s.events.push_back({"calibration_not_saved", saved.error().message(), {}});
      s.message = "calibration of " + m_camera + "/" + m_stage + " in use, not kept (no store)";
    }
    m_result["calibration"] = m_cal.toJson();
    m_result["points"] = m_notes.value("points", 0);
    m_result["dropped"] = m_notes.value("dropped", 0);
    s.phase = TaskPhase::Succeeded;
    s.progress = 1.0;
    return s;
  }
  std::vector<std::string> stages() const override { return {}; }
  nlohmann::json result() const override { return m_result; }

 private:
  std::shared_ptr<CalibrationKeeper> m_keeper;
  std::string m_camera, m_stage, m_method;
  calib::CalibrationResult m_cal;
  ImageJacobian m_j;
  std::optional<double> m_zoom;
  nlohmann::json m_notes;
  nlohmann::json m_result = nlohmann::json::object();
};

/// The calibration of a task's result JSON (its "calibration": model and reprojection).
Expected<calib::CalibrationResult> calibrationOf(const nlohmann::json& result) {
  const std::string who = "accept-calibration: ";
  if (!result.is_object() || !result.contains("calibration") ||
      !result["calibration"].is_object()) {
    return makeError(ErrorCode::InvalidArgument,
                     who + "the result has no \"calibration\" object (was the task a success?)");
  }
  const nlohmann::json& c = result["calibration"];
  auto model = calib::WeakPerspectiveModel::fromJson(c.value("model", nlohmann::json()));
  if (!model) {
    return makeError(ErrorCode::InvalidArgument, who + model.error().message());
  }
  calib::CalibrationResult r;
  r.model = *model;
  const nlohmann::json rep = c.value("reprojection", nlohmann::json::object());
  for (auto [key, dst] :
       {std::pair{"mean_px", &r.reprojection.mean_px}, std::pair{"std_px", &r.reprojection.std_px},
        std::pair{"max_px", &r.reprojection.max_px}, std::pair{"rms_px", &r.reprojection.rms_px}}) {
    if (!rep.contains(key) || !rep[key].is_number()) {
      return makeError(ErrorCode::InvalidArgument,
                       who + "field \"calibration.reprojection." + key + "\" is missing");
    }
    *dst = rep[key].get<double>();
  }
  if (rep.contains("errors_px") && rep["errors_px"].is_array()) {
    for (const auto& e : rep["errors_px"]) {
      r.reprojection.errors_px.push_back(e.is_number() ? e.get<double>() : 0.0);
    }
  }
  r.coplanar = c.value("coplanar", false);
  return r;
}

}  // namespace

void Session::registerCalibrationTasks() {
  std::shared_ptr<CalibrationKeeper> keeper = m_keeper;
  std::map<std::string, double> pixel_um;
  for (const auto& [role, cam] : m_devices.cameras) {
    if (cam) {
      pixel_um[role] = cam->pixelSizeUm();
    }
  }
  const std::string probe_camera = m_probe_camera, probe_stage = m_probe_stage;
  std::shared_ptr<ProbeTipPipeline> tip = m_probe_tip;
  std::shared_ptr<GripperPipeline> gripper = m_gripper;
  std::shared_ptr<SideTipPipeline> side = m_side_tip;
  std::map<std::string, std::size_t> stage_axes;
  for (const auto& [name, st] : m_devices.stages) {
    if (st) {
      stage_axes[name] = st->axisCount();
    }
  }

  (void)m_tasks.add(
      "calibrate",
      "calibrate a camera against a tool's stage by a virtual pattern (4.2.2): camera fine, coarse "
      "or side; tool probe, gripper or sample; the result is used at once and saved to the "
      "calibration store (save=false: kept for review, see accept-calibration)",
      [keeper, pixel_um, probe_camera, probe_stage, tip, gripper, side,
       stage_axes](const nlohmann::json& p) -> Expected<std::shared_ptr<Task>> {
        const std::string t = "calibrate";
        if (Status s =
                checkParamKeys(p, t,
                               {"camera", "tool", "grid", "span_fraction", "pitch_um", "layers",
                                "layer_step_um", "frames_per_point", "heldout", "save"});
            !s) {
          return s;
        }
        UMANIP_PARAM(camera, textParam(p, t, "camera", probe_camera));
        UMANIP_PARAM(tool, textParam(p, t, "tool", "probe"));
        UMANIP_PARAM(grid, numberParam(p, t, "grid", 5));
        UMANIP_PARAM(span, numberParam(p, t, "span_fraction", 0.6));
        UMANIP_PARAM(pitch, numberParam(p, t, "pitch_um", 0.0));
        UMANIP_PARAM(layers, numberParam(p, t, "layers", 1));
        UMANIP_PARAM(layer_step, numberParam(p, t, "layer_step_um", 20.0));
        UMANIP_PARAM(frames, numberParam(p, t, "frames_per_point", 2));
        UMANIP_PARAM(heldout, numberParam(p, t, "heldout", 4));
        UMANIP_PARAM(save, boolParam(p, t, "save", true));
        if (grid != std::floor(grid) || layers != std::floor(layers) || layers < 1 ||
            frames != std::floor(frames) || heldout != std::floor(heldout)) {
          return refuse("grid, layers, frames_per_point and heldout must be whole numbers (grid " +
                        formatNumber(grid) + ", layers " + formatNumber(layers) + ")");
        }
        if (grid > 15) {
          return refuse("a " + formatNumber(grid) + " x " + formatNumber(grid) +
                        " grid is larger than 15 x 15 (the grid sizes calibrated and tested)");
        }
        if (layers > 3) {
          return refuse(formatNumber(layers) + " layers: at most 3");
        }
        if (!pixel_um.count(camera)) {
          return refuse("this workstation has no camera '" + camera + "'");
        }
        VirtualPatternConfig c;
        c.camera = camera;
        c.pixel_um = pixel_um.at(camera);
        const bool side_view = camera == "side";
        if (tool == "probe") {
          c.stage = probe_stage;
          if (camera == probe_camera) {
            if (!tip) {
              return refuse("this workstation tracks no probe tip in camera '" + camera + "'");
            }
            c.locate = [tip](const cv::Mat& img, const cv::Rect& roi) {
              return tip->locate(img, roi);
            };
          } else if (side_view) {
            if (!side) {
              return refuse("no side-view tip pipeline (perception.side_tip is off)");
            }
            c.locate = [side](const cv::Mat& img, const cv::Rect& roi) {
              return side->locate(img, roi);
            };
          } else {
            c.locate = searchingProbeLocator();
          }
        } else if (tool == "gripper") {
          c.stage = "gripper";
          if (!gripper) {
            return refuse(
                "this workstation has no gripper pipeline (no gripper stage, or "
                "perception.gripper is off)");
          }
          if (camera != gripper->config().camera) {
            return refuse("the gripper opening is detected in camera '" + gripper->config().camera +
                          "' only, not '" + camera + "'");
          }
          c.locate = [gripper](const cv::Mat& img, const cv::Rect& roi) {
            return gripper->locate(img, roi);
          };
        } else if (tool == "sample") {
          c.stage = "sample";
          if (side_view) {
            return refuse(
                "the sample stage moves in x-y, and the side camera looks along y: one "
                "of its axes moves nothing across the side view (use a top camera)");
          }
          if (layers > 1) {
            return refuse("the sample stage (x, y, theta) has no z axis: one layer only, not " +
                          formatNumber(layers));
          }
          c.locate = sphereLocator();
          c.normal_axis = -1;
        } else {
          return refuse("tool = '" + tool + "' must be probe, gripper or sample");
        }
        if (!stage_axes.count(c.stage)) {
          return refuse("this workstation has no stage '" + c.stage + "'");
        }
        if (side_view) {
          // The side camera sees the x-z plane (table 5.5): the pattern's plane is x-z, its layers
          // along y (the optical axis; depth of field permitting).
          c.plane_axes[0] = 0;
          c.plane_axes[1] = 2;
          c.normal_axis = 1;
          // Centred on where the operator put the tip (above the glass, which the side view sees
          // as a horizon): a grid centred on the image would reach below it.
          c.centre_on_start = true;
        }
        if (layers > 1 && stage_axes.at(c.stage) < 3) {
          return refuse("stage '" + c.stage + "' has " + std::to_string(stage_axes.at(c.stage)) +
                        " axes: layers need a third");
        }
        c.grid_u = c.grid_v = static_cast<int>(grid);
        c.span_fraction = span;
        c.pitch_um = pitch;
        c.heldout_points = static_cast<int>(heldout);
        c.frames_per_point = static_cast<int>(frames);
        c.layer_offsets_um.clear();
        for (int i = 0; i < static_cast<int>(layers); ++i) {
          c.layer_offsets_um.push_back(i * layer_step);
        }
        if (layers > 1 && !(layer_step > 0.0)) {
          return refuse("layers need layer_step_um > 0 (got " + formatNumber(layer_step) +
                        "): layers at one height are one plane");
        }
        c.install = save;
        if (save) {
          const std::string cam = camera, stage = c.stage, tool_name = tool;
          const int n_layers = static_cast<int>(layers);
          c.accept = [keeper, cam, stage, tool_name, n_layers](
                         const calib::CalibrationResult& r, const ImageJacobian& j,
                         std::optional<double> zoom, const nlohmann::json& result) {
            nlohmann::json notes = {
                {"pattern", "virtual, " + tool_name},
                {"layers", n_layers},
                {"points", result.value("points", 0)},
                {"dropped", result.value("dropped", 0)},
                {"heldout_rms_px", result.value("heldout_rms_px", nlohmann::json())},
                {"outlier_rule", result.value("outlier_rule", "")}};
            if (r.uncertainty) {
              notes["uncertainty"] = r.uncertainty->toJson();
            }
            return keeper->accept(cam, stage, "virtual-pattern", r, j, zoom, notes);
          };
        }
        if (Status s = checkVirtualPatternConfig(c); !s) {
          return s;
        }
        return std::shared_ptr<Task>(std::make_shared<VirtualPatternTask>(c));
      });

  (void)m_tasks.add(
      "calibrate-glass",
      "calibrate a top camera on a lithographic glass of circles or squares (4.2.1) under it, in "
      "focus; saved to the calibration store for stage 'glass' (save=false: kept for review)",
      [keeper, pixel_um, probe_camera](const nlohmann::json& p) -> Expected<std::shared_ptr<Task>> {
        const std::string t = "calibrate-glass";
        if (Status s = checkParamKeys(
                p, t,
                {"camera", "kind", "pitch_um", "feature_um", "frames", "heldout_every", "save"});
            !s) {
          return s;
        }
        UMANIP_PARAM(camera, textParam(p, t, "camera", probe_camera));
        UMANIP_PARAM(kind, textParam(p, t, "kind", "circles"));
        UMANIP_PARAM(pitch, numberParam(p, t, "pitch_um", 0.0));
        UMANIP_PARAM(feature, numberParam(p, t, "feature_um", 0.5 * pitch));
        UMANIP_PARAM(frames, numberParam(p, t, "frames", 3));
        UMANIP_PARAM(every, numberParam(p, t, "heldout_every", 5));
        UMANIP_PARAM(save, boolParam(p, t, "save", true));
        if (!pixel_um.count(camera)) {
          return makeError(ErrorCode::InvalidArgument,
                           "calibrate-glass: this workstation has no camera '" + camera + "'");
        }
        if (camera == "side") {
          return makeError(
              ErrorCode::InvalidArgument,
              "calibrate-glass: the glass lies in the x-y plane, which the side camera "
              "sees edge-on: calibrate the side camera by a virtual pattern");
        }
        if (frames != std::floor(frames) || every != std::floor(every)) {
          return makeError(ErrorCode::InvalidArgument,
                           "calibrate-glass: frames and heldout_every must be whole numbers");
        }
        GlassPatternConfig c;
        c.camera = camera;
        c.kind = kind;
        c.pitch_um = pitch;
        c.feature_um = feature;
        c.pixel_um = pixel_um.at(camera);
        c.frames = static_cast<int>(frames);
        c.heldout_every = static_cast<int>(every);
        if (save) {
          const std::string cam = camera, method = "glass-" + kind;
          c.accept = [keeper, cam, method](const calib::CalibrationResult& r,
                                           std::optional<double> zoom,
                                           const nlohmann::json& result) {
            nlohmann::json notes = {
                {"pattern", method},
                {"pitch_um", result.value("pitch_um", 0.0)},
                {"points", result.value("points", 0)},
                {"dropped", result.value("dropped", 0)},
                {"heldout_rms_px", result.value("heldout_rms_px", nlohmann::json())},
                {"outlier_rule", result.value("outlier_rule", "")}};
            return keeper->accept(cam, "glass", method, r, ImageJacobian(), zoom, notes);
          };
        }
        if (Status s = checkGlassPatternConfig(c); !s) {
          return s;
        }
        return std::shared_ptr<Task>(std::make_shared<GlassPatternTask>(c));
      });

  (void)m_tasks.add(
      "accept-calibration",
      "save a reviewed calibration (the result of calibrate or calibrate-glass run with "
      "save=false) to the store and use it at once",
      [keeper](const nlohmann::json& p) -> Expected<std::shared_ptr<Task>> {
        const std::string t = "accept-calibration";
        if (Status s = checkParamKeys(p, t, {"result"}); !s) {
          return s;
        }
        if (!p.contains("result")) {
          return makeError(ErrorCode::InvalidArgument, "accept-calibration: needs result");
        }
        const nlohmann::json& r = p["result"];
        auto cal = calibrationOf(r);
        if (!cal) {
          return cal.error();
        }
        const std::string camera = r.value("camera", "");
        const std::string stage = r.value("stage", "");
        if (camera.empty() || stage.empty()) {
          return makeError(ErrorCode::InvalidArgument,
                           "accept-calibration: the result names no camera or stage");
        }
        ImageJacobian j;
        if (r.contains("jacobian_px_per_um") && r["jacobian_px_per_um"].is_array()) {
          const auto& rows = r["jacobian_px_per_um"];
          if (rows.size() != 2 || !rows[0].is_array() || rows[0].size() != rows[1].size()) {
            return makeError(ErrorCode::InvalidArgument,
                             "accept-calibration: jacobian_px_per_um is not 2 rows of numbers");
          }
          j = ImageJacobian::Zero(2, static_cast<Eigen::Index>(rows[0].size()));
          for (int a = 0; a < 2; ++a) {
            for (std::size_t b = 0; b < rows[0].size(); ++b) {
              const nlohmann::json& e = rows[static_cast<std::size_t>(a)][b];
              if (!e.is_number()) {
                return makeError(ErrorCode::InvalidArgument,
                                 "accept-calibration: jacobian_px_per_um has a non-number");
              }
              j(a, static_cast<Eigen::Index>(b)) = e.get<double>();
            }
          }
        }
        std::optional<double> zoom;
        if (r.contains("zoom") && r["zoom"].is_number()) {
          zoom = r["zoom"].get<double>();
        }
        const std::string method = r.value("method", "virtual-pattern");
        nlohmann::json notes = {{"pattern", method},
                                {"points", r.value("points", 0)},
                                {"dropped", r.value("dropped", 0)},
                                {"heldout_rms_px", r.value("heldout_rms_px", nlohmann::json())},
                                {"outlier_rule", r.value("outlier_rule", "")},
                                {"reviewed", true}};
        if (r["calibration"].contains("uncertainty")) {
          notes["uncertainty"] = r["calibration"]["uncertainty"];
        }
        return std::shared_ptr<Task>(std::make_shared<AcceptCalibrationTask>(
            keeper, camera, stage, method, *cal, j, zoom, notes));
      });
}

}  // namespace umanip
