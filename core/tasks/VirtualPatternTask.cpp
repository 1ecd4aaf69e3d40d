// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/VirtualPatternTask.h"

#include <algorithm>
#include <cmath>
#include <functional>

#include <Eigen/LU>

#include "core/tasks/JacobianBootstrap.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

constexpr std::string_view kWho = "virtual pattern";

Eigen::Vector3d worldOf(const std::vector<double>& p) {
  Eigen::Vector3d w = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < 3 && i < p.size(); ++i) {
    w(static_cast<Eigen::Index>(i)) = p[i];
  }
  return w;
}

}  // namespace

Status checkVirtualPatternConfig(const VirtualPatternConfig& c) {
  if (!c.locate) {
    return makeError(ErrorCode::InvalidArgument, "virtual pattern: no feature locator");
  }
  if (Status s = checkPositive(kWho, "pixel_um", c.pixel_um); !s) {
    return s;
  }
  if (c.grid_u < 4 || c.grid_v < 4) {
    return makeError(ErrorCode::InvalidArgument,
                     "virtual pattern: a " + std::to_string(c.grid_u) + " x " +
                         std::to_string(c.grid_v) +
                         " grid is too small (at least 4 x 4: with fewer points a mislocated one "
                         "cannot be told from the model)");
  }
  if (Status s = checkInRange(kWho, "span_fraction", c.span_fraction, 0.05, 0.9); !s) {
    return s;
  }
  if (c.layer_offsets_um.empty()) {
    return makeError(ErrorCode::InvalidArgument, "virtual pattern: no layer (give 0 for one)");
  }
  for (double z : c.layer_offsets_um) {
    if (Status s = checkFinite(kWho, "layer_offsets_um", z); !s) {
      return s;
    }
  }
  if (c.layer_offsets_um.size() > 1 && c.normal_axis < 0) {
    return makeError(ErrorCode::InvalidArgument,
                     "virtual pattern: layers need a third stage axis (normal_axis)");
  }
  if (c.plane_axes[0] < 0 || c.plane_axes[1] < 0 || c.plane_axes[0] == c.plane_axes[1] ||
      c.normal_axis == c.plane_axes[0] || c.normal_axis == c.plane_axes[1] || c.plane_axes[0] > 2 ||
      c.plane_axes[1] > 2 || c.normal_axis > 2) {
    return makeError(ErrorCode::InvalidArgument,
                     "virtual pattern: plane axes " + std::to_string(c.plane_axes[0]) + ", " +
                         std::to_string(c.plane_axes[1]) + " and normal axis " +
                         std::to_string(c.normal_axis) + " must be distinct axes 0..2");
  }
  if (c.frames_per_point < 1) {
    return makeError(ErrorCode::InvalidArgument, "virtual pattern: frames_per_point must be >= 1");
  }
  for (auto [name, v] : {std::pair{"bootstrap_step_um", c.bootstrap_step_um},
                         std::pair{"min_bootstrap_px", c.min_bootstrap_px},
                         std::pair{"max_bootstrap_step_um", c.max_bootstrap_step_um},
                         std::pair{"settle_tolerance_um", c.settle_tolerance_um},
                         std::pair{"timeout_s", c.timeout_s}}) {
    if (Status s = checkPositive(kWho, name, v); !s) {
      return s;
    }
  }
  if (Status s = checkInRange(kWho, "pitch_um", c.pitch_um, 0.0, 1e5); !s) {
    return s;
  }
  if (Status s = checkInRange(kWho, "approach_um", c.approach_um, 0.0, 1000.0); !s) {
    return s;
  }
  if (c.heldout_points < 0 || c.heldout_points > (c.grid_u - 1) * (c.grid_v - 1)) {
    return makeError(ErrorCode::InvalidArgument,
                     "virtual pattern: heldout_points = " + std::to_string(c.heldout_points) +
                         " must be in [0, " + std::to_string((c.grid_u - 1) * (c.grid_v - 1)) +
                         "] (the cells of the grid)");
  }
  if (c.view_margin_px < 0) {
    return makeError(ErrorCode::InvalidArgument, "virtual pattern: view_margin_px must be >= 0");
  }
  if (c.search_half_px < 4) {
    return makeError(ErrorCode::InvalidArgument, "virtual pattern: search_half_px must be >= 4");
  }
  return {};
}

VirtualPatternTask::VirtualPatternTask(VirtualPatternConfig config) : m_config(std::move(config)) {}

Expected<std::vector<PlannedTarget>> VirtualPatternTask::start(const TaskContext& ctx) {
  if (Status s = checkVirtualPatternConfig(m_config); !s) {
    return s;
  }
  auto frame = ctx.frames.find(m_config.camera);
  if (frame == ctx.frames.end() || !frame->second) {
    return makeError(ErrorCode::InvalidState,
                     "virtual pattern: no frame from camera '" + m_config.camera + "' yet");
  }
  m_image_size = frame->second->image.size();
  auto home = ctx.stages.latest(m_config.stage);
  if (!home) {
    return makeError(ErrorCode::InvalidState,
                     "virtual pattern: no position of stage '" + m_config.stage + "' yet");
  }
  const int need = std::max({m_config.plane_axes[0], m_config.plane_axes[1],
                             m_config.layer_offsets_um.size() > 1 ? m_config.normal_axis : 0});
  if (static_cast<int>(home->size()) <= need) {
    return makeError(ErrorCode::InvalidArgument, "virtual pattern: stage '" + m_config.stage +
                                                     "' has " + std::to_string(home->size()) +
                                                     " axes; the pattern uses axis " +
                                                     std::to_string(need));
  }
  m_home_um = *home;
  m_zoom = ctx.optics ? std::optional<double>(ctx.optics->zoom) : std::nullopt;
  m_bootstrap = true;
  m_bootstrap_step_um = m_config.bootstrap_step_um;
  m_stations.clear();
  m_stations.push_back({m_home_um, std::nullopt, true});
  for (int a : m_config.plane_axes) {
    Station st{m_home_um, std::nullopt, true};
    st.target_um[static_cast<std::size_t>(a)] += m_bootstrap_step_um;
    m_stations.push_back(st);
  }
  m_planned_points =
      3 + m_config.grid_u * m_config.grid_v * static_cast<int>(m_config.layer_offsets_um.size()) +
      m_config.heldout_points;
  m_next = 0;
  m_visit.reset();
  m_start = ctx.now;
  m_points.clear();
  m_heldout.clear();
  m_boot_points.clear();
  m_missed.clear();
  m_dropped = 0;
  m_calibration.reset();
  m_result = nlohmann::json::object();
  std::vector<PlannedTarget> planned;
  for (const auto& st : m_stations) {
    planned.push_back({m_config.stage, st.target_um});
  }
  return planned;
}

TaskStep VirtualPatternTask::fail(TaskStep s, const std::string& why) {
  s.phase = TaskPhase::Failed;
  s.message = "virtual pattern: " + why;
  m_result = {{"error", s.message}};
  return s;
}

Status VirtualPatternTask::planAfterBootstrap() {
  const auto& b = m_boot_points;
  const Eigen::Vector2d d0 = b[1].image_px - b[0].image_px;
  const Eigen::Vector2d d1 = b[2].image_px - b[0].image_px;
  const double moved = std::min(d0.norm(), d1.norm());
  if (moved < m_config.min_bootstrap_px) {
    if (4.0 * m_bootstrap_step_um > m_config.max_bootstrap_step_um) {
      return makeError(ErrorCode::InvalidState,
                       "the feature moved only " + formatNumber(moved) + " px for a " +
                           formatNumber(m_bootstrap_step_um) + " um move of stage '" +
                           m_config.stage + "': is it the stage this camera sees?");
    }
    // A bigger step: keep the home measurement, redo the two moves.
    m_bootstrap_step_um *= 4.0;
    m_boot_points.resize(1);
    m_stations.clear();
    for (int a : m_config.plane_axes) {
      Station st{m_home_um, std::nullopt, true};
      st.target_um[static_cast<std::size_t>(a)] += m_bootstrap_step_um;
      st.predicted_px = b[0].image_px + (a == m_config.plane_axes[0] ? d0 : d1) * 4.0;
      m_stations.push_back(st);
    }
    m_next = 0;
    return {};
  }
  Eigen::Matrix2d rough_j;  // px per um on the plane axes
  rough_j.col(0) = d0 / m_bootstrap_step_um;
  rough_j.col(1) = d1 / m_bootstrap_step_um;
  if (std::abs(rough_j.determinant()) < 1e-6 * rough_j.squaredNorm()) {
    return makeError(ErrorCode::InvalidState,
                     "stage axes " + std::to_string(m_config.plane_axes[0]) + " and " +
                         std::to_string(m_config.plane_axes[1]) +
                         " move the feature along one line in camera '" + m_config.camera + "'");
  }
  const Eigen::Vector2d home_px = b[0].image_px;
  const Eigen::Matrix2d inv = rough_j.inverse();
  const Eigen::Vector2d size(m_image_size.width - 1, m_image_size.height - 1);
  const Eigen::Vector2d centre =
      m_config.centre_on_start ? b[0].image_px : Eigen::Vector2d(0.5 * size);
  const int gu = m_config.grid_u, gv = m_config.grid_v;
  // The grid in stage offsets (plane axes) from home, indexed (i along u, j along v); fractional
  // indices are the held-out cell centres.
  std::function<Eigen::Vector2d(double, double)> offset;
  if (m_config.pitch_um > 0.0) {
    const Eigen::Vector2d d_centre = inv * (centre - home_px);
    const double pitch = m_config.pitch_um;
    // Which stage axis runs along the image's u: the one whose move moves the image most along u.
    const bool swap = std::abs(rough_j(0, 1)) > std::abs(rough_j(0, 0));
    offset = [=](double i, double j) -> Eigen::Vector2d {
      const Eigen::Vector2d a((i - 0.5 * (gu - 1)) * pitch, (j - 0.5 * (gv - 1)) * pitch);
      return d_centre + (swap ? Eigen::Vector2d(a.y(), a.x()) : a);
    };
  } else {
    const Eigen::Vector2d span = m_config.span_fraction * size;
    offset = [=](double i, double j) -> Eigen::Vector2d {
      const Eigen::Vector2d p = centre + Eigen::Vector2d((i / (gu - 1) - 0.5) * span.x(),
                                                         (j / (gv - 1) - 0.5) * span.y());
      return Eigen::Vector2d(inv * (p - home_px));
    };
  }
  auto station = [&](double i, double j, double layer) {
    const Eigen::Vector2d d = offset(i, j);
    Station st{m_home_um, Eigen::Vector2d(home_px + rough_j * d), true};
    st.target_um[static_cast<std::size_t>(m_config.plane_axes[0])] += d.x();
    st.target_um[static_cast<std::size_t>(m_config.plane_axes[1])] += d.y();
    if (m_config.normal_axis >= 0 && layer != 0.0) {
      st.target_um[static_cast<std::size_t>(m_config.normal_axis)] += layer;
    }
    return st;
  };
  // Every grid point must be seen (the rough Jacobian's prediction inside the view's margin);
  // a grid that leaves the view is refused before the first point is visited.
  {
    Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e300), hi = -lo;
    for (double i : {0.0, double(gu - 1)}) {
      for (double j : {0.0, double(gv - 1)}) {
        const Eigen::Vector2d p = *station(i, j, 0.0).predicted_px;
        lo = lo.cwiseMin(p);
        hi = hi.cwiseMax(p);
      }
    }
    const double m = m_config.view_margin_px;
    if (lo.x() < m || lo.y() < m || hi.x() > size.x() - m || hi.y() > size.y() - m) {
      std::string fit;
      if (m_config.pitch_um > 0.0) {
        const Eigen::Vector2d extent = hi - lo;
        const double scale =
            std::min((size.x() - 2 * m) / extent.x(), (size.y() - 2 * m) / extent.y());
        fit = "; a pitch of at most " +
              formatNumber(std::floor(m_config.pitch_um * scale * 10.0) / 10.0) + " um fits";
      }
      return makeError(
          ErrorCode::OutOfRange,
          "the " + std::to_string(gu) + " x " + std::to_string(gv) + " grid" +
              (m_config.pitch_um > 0.0 ? " at " + formatNumber(m_config.pitch_um) + " um pitch"
                                       : std::string()) +
              " spans (" + formatNumber(std::round(lo.x())) + ", " +
              formatNumber(std::round(lo.y())) + ") to (" + formatNumber(std::round(hi.x())) +
              ", " + formatNumber(std::round(hi.y())) +
              ") px: it leaves the field of view of camera '" + m_config.camera + "' (" +
              std::to_string(m_image_size.width) + " x " + std::to_string(m_image_size.height) +
              " px, margin " + std::to_string(m_config.view_margin_px) + " px)" + fit);
    }
  }
  m_stations.clear();
  for (double layer : m_config.layer_offsets_um) {
    for (int j = 0; j < gv; ++j) {
      for (int k = 0; k < gu; ++k) {
        const int i = (j % 2 == 0) ? k : gu - 1 - k;  // serpentine: short moves
        m_stations.push_back(station(i, j, layer));
      }
    }
  }
  // Held-out points: cell centres spread over the grid (a stride through the cells, row by row),
  // on the first layer.
  const int cells = (gu - 1) * (gv - 1);
  for (int h = 0; h < m_config.heldout_points; ++h) {
    const int cell = static_cast<int>((static_cast<long>(h) * cells + cells / 2) /
                                      std::max(1, m_config.heldout_points)) %
                     cells;
    Station st =
        station(cell % (gu - 1) + 0.5, cell / (gu - 1) + 0.5, m_config.layer_offsets_um[0]);
    st.heldout = true;
    m_stations.push_back(st);
  }
  m_stations.push_back({m_home_um, std::nullopt, false});  // back where it started
  m_bootstrap = false;
  m_next = 0;
  return {};
}

TaskStep VirtualPatternTask::step(const TaskContext& ctx) {
  TaskStep s;
  const double t_s = toSeconds(ctx.now - m_start);
  for (const auto& p : m_points) {
    s.overlays.push_back({Overlay::Shape::Circle,
                          m_config.camera,
                          {{p.image_px.x(), p.image_px.y()}},
                          4.0,
                          1.0,
                          {80, 230, 120, 255},
                          "pattern"});
  }
  for (const auto& p : m_heldout) {
    s.overlays.push_back({Overlay::Shape::Circle,
                          m_config.camera,
                          {{p.image_px.x(), p.image_px.y()}},
                          4.0,
                          1.0,
                          {240, 200, 60, 255},
                          "heldout"});
  }
  const int measured = static_cast<int>(m_points.size() + m_heldout.size() + m_boot_points.size());
  s.telemetry["points_measured"] = static_cast<double>(m_points.size() + m_heldout.size());
  s.progress = std::min(0.95, 0.95 * measured / std::max(1, m_planned_points));
  if (t_s > m_config.timeout_s) {
    return fail(s, "not done after " + formatNumber(m_config.timeout_s) + " s (" +
                       std::to_string(m_points.size()) + " grid points measured)");
  }
  if (m_next >= m_stations.size()) {
    return fail(s, "no station to go to (internal)");
  }
  const Station& st = m_stations[m_next];
  if (!m_visit) {
    StationPlan plan;
    plan.stage = m_config.stage;
    plan.camera = m_config.camera;
    plan.target_um = st.target_um;
    plan.measure = st.measure;
    plan.predicted_px = st.predicted_px;
    plan.frames = m_config.frames_per_point;
    plan.settle_tolerance_um = m_config.settle_tolerance_um;
    plan.search_half_px = m_config.search_half_px;
    if (m_config.approach_um > 0.0 && st.measure) {
      // Along x and y from below; along z (axis 2) from above, away from the glass.
      plan.approach_um.assign(st.target_um.size(), 0.0);
      auto from_one_side = [&](int a) {
        if (a >= 0 && static_cast<std::size_t>(a) < plan.approach_um.size()) {
          plan.approach_um[static_cast<std::size_t>(a)] = approachSide(a) * m_config.approach_um;
        }
      };
      from_one_side(m_config.plane_axes[0]);
      from_one_side(m_config.plane_axes[1]);
      if (m_config.layer_offsets_um.size() > 1) {
        from_one_side(m_config.normal_axis);
      }
    }
    const auto n_heldout = static_cast<std::size_t>(m_config.heldout_points);
    plan.what = m_bootstrap  ? "bootstrap point " + std::to_string(m_next + 1)
                : st.heldout ? "held-out point " + std::to_string(m_heldout.size() + 1) + " of " +
                                   std::to_string(n_heldout)
                : st.measure
                    ? "grid point " + std::to_string(m_points.size() + m_missed.size() + 1) +
                          " of " + std::to_string(m_stations.size() - 1 - n_heldout)
                    : "the start position";
    m_visit.emplace(std::move(plan));
  }
  StationVisit::Step v = m_visit->step(ctx, m_config.locate);
  s.commands = std::move(v.commands);
  s.message = v.message;
  if (v.state == StationVisit::State::Failed) {
    if (!(v.not_found && !m_bootstrap && st.measure && !st.heldout)) {
      return fail(s, v.message);
    }
    // A grid point whose feature is not found (hidden): skipped, counted with the outliers.
    const auto at = ctx.stages.latest(m_config.stage);
    m_missed.emplace_back(worldOf(at ? *at : st.target_um), v.message);
    if (m_missed.size() > maxLost()) {
      std::string why = std::to_string(m_missed.size()) + " grid points not found (at most " +
                        std::to_string(maxLost()) +
                        " may be lost: " + m_config.outliers.describe() + ")";
      for (const auto& [w, m] : m_missed) {
        why += "; " + m;
      }
      return fail(s, why);
    }
    s.events.push_back({"grid_point_missed", v.message, {}});
    m_visit.reset();
    ++m_next;
    return s;
  }
  if (v.state == StationVisit::State::Busy) {
    return s;
  }
  if (!st.measure) {
    m_visit.reset();
    return finish(s, t_s);
  }
  calib::Correspondence c;
  c.image_px = m_visit->imagePx();
  c.world_um = worldOf(m_visit->stageUm());
  (m_bootstrap ? m_boot_points : st.heldout ? m_heldout : m_points).push_back(c);
  m_visit.reset();
  ++m_next;
  if (m_next == m_stations.size() && m_bootstrap) {
    if (Status r = planAfterBootstrap(); !r) {
      return fail(s, r.message());
    }
  }
  return s;
}

TaskStep VirtualPatternTask::finish(TaskStep s, double t_s) {
  calib::CalibrationOptions o;
  o.pixel_um = m_config.pixel_um;
  o.cx_px = 0.5 * (m_image_size.width - 1);
  o.cy_px = 0.5 * (m_image_size.height - 1);
  o.estimate_distortion = m_config.estimate_distortion;
  o.prior_R = m_config.prior_R;
  auto robust = calib::calibrateRejectingOutliers(m_points, o, m_config.outliers);
  if (!robust) {
    return fail(s, "calibration: " + robust.error().message());
  }
  const calib::CalibrationResult* cal = &robust->result;
  std::vector<calib::Correspondence> kept;
  for (std::size_t i : robust->used) {
    kept.push_back(m_points[i]);
  }
  m_dropped = static_cast<int>(robust->outliers.size());
  if (m_missed.size() + robust->outliers.size() > maxLost()) {
    return fail(s, "calibration: " + std::to_string(m_missed.size() + robust->outliers.size()) +
                       " grid points lost (" + std::to_string(m_missed.size()) + " not found, " +
                       std::to_string(robust->outliers.size()) + " outliers; at most " +
                       std::to_string(maxLost()) + ": " + m_config.outliers.describe() + ")");
  }
  m_calibration = *cal;
  Eigen::Vector3d centre = Eigen::Vector3d::Zero();
  for (const auto& p : kept) {
    centre += p.world_um / double(kept.size());
  }
  const Eigen::Matrix<double, 2, 3> j3 = cal->model.jacobianPxPerUm(centre);
  const auto n = static_cast<Eigen::Index>(std::min<std::size_t>(3, m_home_um.size()));
  m_jacobian = ImageJacobian::Zero(2, n);
  m_jacobian.leftCols(n) = j3.leftCols(n);
  if (cal->coplanar) {
    // Only the plane axes are observed by one layer (the normal axis, or a sample stage's theta,
    // moves nothing the pattern saw).
    for (Eigen::Index c = 0; c < n; ++c) {
      if (c != m_config.plane_axes[0] && c != m_config.plane_axes[1]) {
        m_jacobian.col(c).setZero();
      }
    }
  }
  if (m_config.install) {
    s.jacobians.push_back({{m_config.camera, m_config.stage}, m_jacobian});
  }
  const nlohmann::json corr = calib::correspondencesJson(*robust, m_points, m_heldout);
  const calib::ReprojectionStats held = calib::reprojectionErrors(cal->model, m_heldout);
  m_result = {
      {"calibration", cal->toJson()},
      {"jacobian_px_per_um", jacobianToJson(m_jacobian)},
      {"points", m_points.size()},
      {"dropped", m_dropped},
      {"missed", missedJson()},
      {"heldout_points", m_heldout.size()},
      {"heldout_rms_px", m_heldout.empty() ? nlohmann::json() : nlohmann::json(held.rms_px)},
      {"heldout_max_px", m_heldout.empty() ? nlohmann::json() : nlohmann::json(held.max_px)},
      {"outlier_rule", m_config.outliers.describe()},
      {"zoom", m_zoom ? nlohmann::json(*m_zoom) : nlohmann::json()},
      {"bootstrap_step_um", m_bootstrap_step_um},
      {"correspondences", corr},
      {"camera", m_config.camera},
      {"stage", m_config.stage},
      {"method", "virtual-pattern"},
      {"time_s", t_s}};
  if (m_config.accept) {
    auto saved = m_config.accept(*cal, m_jacobian, m_zoom, m_result);
    if (saved) {
      m_result["saved_to"] = *saved;
      s.events.push_back({"calibration_saved", *saved, {{"file", *saved}}});
    } else {
      m_result["not_saved"] = saved.error().message();
      s.events.push_back({"calibration_not_saved", saved.error().message(), {}});
    }
  }
  s.phase = TaskPhase::Succeeded;
  s.progress = 1.0;
  s.message = "calibrated: M = " + formatNumber(std::round(cal->model.M * 1e4) / 1e4) +
              ", reprojection " + formatNumber(std::round(cal->reprojection.mean_px * 1e3) / 1e3) +
              " px mean";
  return s;
}

std::size_t VirtualPatternTask::maxLost() const {
  const auto n_grid = static_cast<double>(m_config.grid_u * m_config.grid_v) *
                      static_cast<double>(m_config.layer_offsets_um.size());
  return static_cast<std::size_t>(std::floor(m_config.outliers.max_fraction * n_grid));
}

nlohmann::json VirtualPatternTask::missedJson() const {
  nlohmann::json out = nlohmann::json::array();
  for (const auto& [w, why] : m_missed) {
    out.push_back({{"world_um", {w.x(), w.y(), w.z()}}, {"why", why}});
  }
  return out;
}

nlohmann::json VirtualPatternTask::result() const {
  return m_result;
}

}  // namespace umanip
