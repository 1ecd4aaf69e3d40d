// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/session/CalibrationKeeper.h"

#include <algorithm>
#include <cmath>

#include "devices/api/Checks.h"

namespace umanip {

namespace {

constexpr double kZoomTolerance = 1e-3;

bool sameJacobian(const ImageJacobian& a, const ImageJacobian& b) {
  return a.cols() == b.cols() && (a - b).norm() <= 1e-12 * (1.0 + b.norm());
}

std::string zoomText(double z) {
  return formatNumber(std::round(z * 1000.0) / 1000.0) + "x";
}

}  // namespace

std::optional<calib::NearestCalibration> SharedCalibrationStore::nearest(const std::string& camera,
                                                                         const std::string& stage,
                                                                         double zoom) const {
  std::lock_guard lock(m_mutex);
  return m_store.nearest(camera, stage, zoom, kZoomTolerance);
}

Expected<calib::StoredCalibration> SharedCalibrationStore::save(calib::CalibrationRecord record) {
  std::lock_guard lock(m_mutex);
  return m_store.save(std::move(record));
}

nlohmann::json SharedCalibrationStore::toJson() const {
  std::lock_guard lock(m_mutex);
  return m_store.toJson();
}

std::filesystem::path SharedCalibrationStore::directory() const {
  std::lock_guard lock(m_mutex);
  return m_store.directory();
}

std::vector<calib::RefusedCalibrationFile> SharedCalibrationStore::problems() const {
  std::lock_guard lock(m_mutex);
  return m_store.problems();
}

std::string calibrationCameraId(const std::string& role, const std::string& vendor,
                                const std::string& model, const std::string& serial) {
  std::string raw = role + "@" + vendor + "-" + model + (serial.empty() ? "" : "-" + serial);
  std::string out;
  for (char c : raw) {
    const bool ok =
        std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-' || c == '@';
    out += ok ? c : '_';
  }
  return out;
}

CalibrationKeeper::CalibrationKeeper(std::shared_ptr<SharedCalibrationStore> store,
                                     std::vector<Key> keys, std::vector<std::string> zoomed,
                                     std::string program_version)
    : m_store(std::move(store)),
      m_keys(std::move(keys)),
      m_zoomed(std::move(zoomed)),
      m_version(std::move(program_version)) {}

const CalibrationKeeper::Key* CalibrationKeeper::find(const std::string& camera,
                                                      const std::string& stage) const {
  for (const auto& k : m_keys) {
    if (k.camera == camera && k.stage == stage) {
      return &k;
    }
  }
  return nullptr;
}

bool CalibrationKeeper::zoomed(const std::string& camera) const {
  return std::find(m_zoomed.begin(), m_zoomed.end(), camera) != m_zoomed.end();
}

EstimatorStep CalibrationKeeper::update(const TaskContext& ctx) {
  EstimatorStep out;
  if (ctx.optics && ctx.optics->zoom_moving) {
    return out;  // wait for the drive to arrive
  }
  const double zoom_now = ctx.optics ? ctx.optics->zoom : 1.0;
  for (const Key& k : m_keys) {
    const JacobianKey jk{k.camera, k.stage};
    // A camera the zoom does not change keeps its Jacobian at every zoom.
    const double zoom = zoomed(k.camera) ? zoom_now : 1.0;
    State& st = m_state[jk];
    auto cur = ctx.jacobians.find(jk);
    if (cur != ctx.jacobians.end() &&
        (!st.installed || !sameJacobian(*st.installed, cur->second))) {
      st.installed = cur->second;  // installed by a task or the operator: it is this zoom's
      st.zoom = zoom;
      continue;
    }
    if (cur == ctx.jacobians.end() && st.installed) {
      st = State{};  // forgotten: look it up again
    }
    if (st.zoom && std::abs(*st.zoom - zoom) <= kZoomTolerance) {
      continue;
    }
    const std::string who = k.camera + "/" + k.stage;
    std::optional<calib::NearestCalibration> n;
    if (m_store) {
      n = m_store->nearest(k.camera_id, k.stage, zoom);
    }
    if (n && n->stored.record.jacobian_px_per_um) {
      const calib::CalibrationRecord& r = n->stored.record;
      const bool exact = std::abs(n->zoom_difference) <= kZoomTolerance;
      const double ratio = exact ? 1.0 : zoom / r.zoom;
      ImageJacobian j = ratio * ImageJacobian(*r.jacobian_px_per_um);
      out.jacobians.push_back({jk, j});
      st.installed = j;
      st.zoom = zoom;
      const nlohmann::json d = {{"camera", k.camera},
                                {"stage", k.stage},
                                {"zoom", zoom},
                                {"calibration_zoom", r.zoom},
                                {"file", n->stored.file.string()},
                                {"date", r.date}};
      if (exact) {
        out.events.push_back({"calibration_loaded",
                              who + ": the calibration of " + r.date + " at " + zoomText(r.zoom) +
                                  " (" + r.method + ")",
                              d});
      } else {
        out.events.push_back({"calibration_fallback",
                              who + ": no calibration at " + zoomText(zoom) +
                                  "; using the one made at " + zoomText(r.zoom) + " scaled by " +
                                  formatNumber(std::round(ratio * 1e4) / 1e4) +
                                  " (approximate: calibrate at this zoom)",
                              d});
      }
      continue;
    }
    if (cur != ctx.jacobians.end() && st.zoom) {
      const double ratio = zoom / *st.zoom;
      ImageJacobian j = ratio * cur->second;
      out.jacobians.push_back({jk, j});
      out.events.push_back({"jacobian_scaled",
                            who + ": no calibration at " + zoomText(zoom) + "; the Jacobian of " +
                                zoomText(*st.zoom) + " scaled by " +
                                formatNumber(std::round(ratio * 1e4) / 1e4) +
                                " (approximate: calibrate at this zoom)",
                            {{"camera", k.camera}, {"stage", k.stage}, {"zoom", zoom}}});
      st.installed = j;
      st.zoom = zoom;
      continue;
    }
    st.zoom = zoom;  // nothing to install: a servo task will measure one
  }
  return out;
}

Expected<std::string> CalibrationKeeper::accept(const std::string& camera, const std::string& stage,
                                                const std::string& method,
                                                const calib::CalibrationResult& result,
                                                const ImageJacobian& j, std::optional<double> zoom,
                                                const nlohmann::json& notes) {
  if (!m_store) {
    return makeError(ErrorCode::InvalidState,
                     "this session has no calibration store: the calibration is used now but not "
                     "kept");
  }
  const Key* k = find(camera, stage);
  calib::CalibrationRecord r;
  r.camera = k ? k->camera_id : camera;
  r.stage = stage;
  r.zoom = zoomed(camera) ? zoom.value_or(1.0) : 1.0;
  r.method = method;
  r.model = result.model;
  if (j.size() > 0) {  // none: the glass is no stage
    Eigen::Matrix<double, 2, 3> j3 = Eigen::Matrix<double, 2, 3>::Zero();
    for (Eigen::Index c = 0; c < std::min<Eigen::Index>(3, j.cols()); ++c) {
      j3.col(c) = j.col(c);
    }
    r.jacobian_px_per_um = j3;
  }
  r.residuals.reprojection_mean_px = result.reprojection.mean_px;
  r.residuals.reprojection_std_px = result.reprojection.std_px;
  r.residuals.reprojection_max_px = result.reprojection.max_px;
  r.residuals.points_used = static_cast<int>(result.reprojection.errors_px.size());
  r.residuals.points_dropped = notes.value("dropped", 0);
  if (notes.contains("heldout_rms_px") && notes["heldout_rms_px"].is_number()) {
    r.residuals.heldout_rms_px = notes["heldout_rms_px"].get<double>();
  }
  r.notes = notes.is_object() ? notes : nlohmann::json::object();
  r.program_version = m_version;
  auto saved = m_store->save(std::move(r));
  if (!saved) {
    return saved.error();
  }
  // The keeper knows this Jacobian is the zoom's (the engine installs it with the task's result).
  State& st = m_state[{camera, stage}];
  st.installed = j;
  st.zoom = zoomed(camera) ? zoom.value_or(1.0) : 1.0;
  return saved->file.string();
}

}  // namespace umanip
