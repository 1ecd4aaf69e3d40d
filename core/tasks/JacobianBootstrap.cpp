// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/JacobianBootstrap.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>

#include <Eigen/Dense>

#include "devices/api/Checks.h"

namespace umanip {

namespace {
constexpr std::string_view kWho = "jacobian bootstrap";
}

Status checkJacobianBootstrapConfig(const JacobianBootstrapConfig& c) {
  for (auto [name, v] : {std::pair{"step_um", c.step_um}, std::pair{"min_px", c.min_px},
                         std::pair{"max_step_um", c.max_step_um},
                         std::pair{"settle_tolerance_um", c.settle_tolerance_um},
                         std::pair{"timeout_s", c.timeout_s}}) {
    if (Status s = checkPositive(kWho, name, v); !s) {
      return s;
    }
  }
  if (c.search_half_px < 4) {
    return makeError(ErrorCode::InvalidArgument, "jacobian bootstrap: search_half_px must be >= 4");
  }
  if (c.frames_per_point < 1) {
    return makeError(ErrorCode::InvalidArgument,
                     "jacobian bootstrap: frames_per_point must be >= 1");
  }
  if (c.max_hidden < 0 || c.max_hidden > 2) {
    return makeError(ErrorCode::InvalidArgument,
                     "jacobian bootstrap: max_hidden must be 0 to 2 (five of the stations left "
                     "must agree)");
  }
  if (c.plane_axes[0] < 0 || c.plane_axes[1] < 0 || c.plane_axes[0] == c.plane_axes[1]) {
    return makeError(ErrorCode::InvalidArgument,
                     "jacobian bootstrap: plane axes " + std::to_string(c.plane_axes[0]) + " and " +
                         std::to_string(c.plane_axes[1]) + " must be two distinct axes");
  }
  if (c.camera.empty() || c.stage.empty()) {
    return makeError(ErrorCode::InvalidArgument,
                     "jacobian bootstrap: camera and stage must be named");
  }
  if (!c.locate) {
    return makeError(ErrorCode::InvalidArgument, "jacobian bootstrap: no feature locator");
  }
  return {};
}

JacobianBootstrap::JacobianBootstrap(JacobianBootstrapConfig config)
    : m_config(std::move(config)) {}

double JacobianBootstrap::progress() const noexcept {
  if (m_result) {
    return 1.0;
  }
  return std::min(0.95, static_cast<double>(m_next) / 10.0);
}

void JacobianBootstrap::fail(const std::string& why) {
  m_result =
      Expected<ImageJacobian>(makeError(ErrorCode::InvalidState, "jacobian bootstrap: " + why));
  m_message = m_result->error().message();
}

Status JacobianBootstrap::start(const TaskContext& ctx) {
  if (Status s = checkJacobianBootstrapConfig(m_config); !s) {
    return s;
  }
  auto home = ctx.stages.latest(m_config.stage);
  if (!home) {
    return makeError(ErrorCode::InvalidState,
                     "jacobian bootstrap: no position of stage '" + m_config.stage + "' yet");
  }
  const int need = std::max(m_config.plane_axes[0], m_config.plane_axes[1]);
  if (static_cast<int>(home->size()) <= need) {
    return makeError(ErrorCode::InvalidArgument, "jacobian bootstrap: stage '" + m_config.stage +
                                                     "' has " + std::to_string(home->size()) +
                                                     " axes; the moves use axis " +
                                                     std::to_string(need));
  }
  m_home_um = *home;
  m_step_um = m_config.step_um;
  m_start = ctx.now;
  m_points.clear();
  m_result.reset();
  m_dropped = 0;
  m_hidden = 0;
  m_next = 0;
  m_visit.reset();
  planStations();
  return {};
}

void JacobianBootstrap::planStations() {
  m_stations.clear();
  m_stations.push_back({m_home_um, true});
  const auto a0 = static_cast<std::size_t>(m_config.plane_axes[0]);
  const auto a1 = static_cast<std::size_t>(m_config.plane_axes[1]);
  // Both ways along each axis, then the four diagonals: nine stations for six unknowns, so one
  // disturbed measurement (a speck or a sphere at the tip) shows in the residuals.
  const double moves[8][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}, {1, 1}, {-1, -1}, {1, -1}, {-1, 1}};
  for (const auto& m : moves) {
    Station st{m_home_um, true};
    st.target_um[a0] += m[0] * m_step_um;
    st.target_um[a1] += m[1] * m_step_um;
    m_stations.push_back(st);
  }
  m_stations.push_back({m_home_um, false});  // back where it started
}

namespace {

/// The affine fit image = c + J dp (3 x 2: rows c, J col 0, J col 1) of the rows `use`.
Eigen::Matrix<double, 3, 2> fitRows(const Eigen::MatrixXd& A, const Eigen::MatrixXd& B,
                                    const std::vector<Eigen::Index>& use) {
  Eigen::MatrixXd a(static_cast<Eigen::Index>(use.size()), 3);
  Eigen::MatrixXd b(static_cast<Eigen::Index>(use.size()), 2);
  for (std::size_t r = 0; r < use.size(); ++r) {
    a.row(static_cast<Eigen::Index>(r)) = A.row(use[r]);
    b.row(static_cast<Eigen::Index>(r)) = B.row(use[r]);
  }
  return a.colPivHouseholderQr().solve(b);
}

double medianOf(std::vector<double> v) {
  const auto mid = static_cast<long>(v.size() / 2);
  std::nth_element(v.begin(), v.begin() + mid, v.end());
  return v[static_cast<std::size_t>(mid)];
}

}  // namespace

Expected<RobustAffineFit> robustAffineFit(const Eigen::MatrixXd& dp, const Eigen::MatrixXd& px,
                                          double floor_px, int min_inliers) {
  const Eigen::Index n = dp.rows();
  if (dp.cols() != 2 || px.cols() != 2 || px.rows() != n || !dp.allFinite() || !px.allFinite() ||
      !(floor_px > 0.0) || min_inliers < 3) {
    return makeError(ErrorCode::InvalidArgument,
                     "robust affine fit: n x 2 finite stage moves and image points, a floor > 0 "
                     "and at least 3 inliers are needed");
  }
  if (n < min_inliers) {
    return makeError(ErrorCode::InvalidArgument, "robust affine fit: " + std::to_string(n) +
                                                     " stations, at least " +
                                                     std::to_string(min_inliers) + " needed");
  }
  Eigen::MatrixXd A(n, 3);
  A.col(0).setOnes();
  A.rightCols<2>() = dp;
  auto residuals = [&](const Eigen::Matrix<double, 3, 2>& X) {
    const Eigen::MatrixXd R = A * X - px;
    std::vector<double> res(static_cast<std::size_t>(n));
    for (Eigen::Index i = 0; i < n; ++i) {
      res[static_cast<std::size_t>(i)] = R.row(i).norm();
    }
    return res;
  };
  // 1. Every three stations that span the plane fit the map exactly; the least median residual
  // over all of them gives the robust scale.
  double span2 = 0.0;
  for (Eigen::Index i = 0; i < n; ++i) {
    span2 = std::max(span2, (dp.row(i) - dp.row(0)).squaredNorm());
  }
  double best_med = std::numeric_limits<double>::infinity();
  std::vector<Eigen::Matrix<double, 3, 2>> fits;
  std::vector<std::vector<double>> fit_res;
  for (Eigen::Index i = 0; i < n; ++i) {
    for (Eigen::Index j = i + 1; j < n; ++j) {
      for (Eigen::Index k = j + 1; k < n; ++k) {
        const Eigen::Vector2d d1 = (dp.row(j) - dp.row(i)).transpose();
        const Eigen::Vector2d d2 = (dp.row(k) - dp.row(i)).transpose();
        if (std::abs(d1.x() * d2.y() - d1.y() * d2.x()) < 0.05 * span2) {
          continue;  // three stations (nearly) on a line do not fix the map
        }
        fits.push_back(fitRows(A, px, {i, j, k}));
        fit_res.push_back(residuals(fits.back()));
        best_med = std::min(best_med, medianOf(fit_res.back()));
      }
    }
  }
  if (fits.empty()) {
    return makeError(ErrorCode::InvalidArgument,
                     "robust affine fit: the stations do not span the plane");
  }
  // 2. The robust scale and the bound.
  RobustAffineFit out;
  out.scale_px =
      1.4826 * (1.0 + 5.0 / static_cast<double>(std::max<Eigen::Index>(1, n - 3))) * best_med;
  out.bound_px = std::max(floor_px, 2.5 * out.scale_px);
  // 3. The fit with the least truncated cost sum min(r^2, bound^2): the most stations within the
  // bound, the closest. Not the least median itself: a detector whose error grows along one
  // image direction makes five of nine stations agree on a wrong map as closely as six on the
  // right one (the simulator at 4x: 1.1 and 2.1 px off at (0, +1) and (-1, +1) lie on one plane
  // with three good stations), and the median of nine cannot tell five from six.
  std::optional<Eigen::Matrix<double, 3, 2>> X;
  double best_cost = std::numeric_limits<double>::infinity();
  const double b2 = out.bound_px * out.bound_px;
  for (std::size_t f = 0; f < fits.size(); ++f) {
    double cost = 0.0;
    for (double r : fit_res[f]) {
      cost += std::min(r * r, b2);
    }
    if (cost < best_cost) {
      best_cost = cost;
      X = fits[f];
    }
  }
  // 3. Least squares on the stations within the bound, cut again, until the set stops changing.
  std::vector<Eigen::Index> used;
  std::vector<double> res;
  for (int pass = 0; pass < 10; ++pass) {
    res = residuals(*X);
    std::vector<Eigen::Index> in;
    for (Eigen::Index i = 0; i < n; ++i) {
      if (res[static_cast<std::size_t>(i)] <= out.bound_px) {
        in.push_back(i);
      }
    }
    if (static_cast<int>(in.size()) < min_inliers) {
      std::string off;
      for (Eigen::Index i = 0; i < n; ++i) {
        if (res[static_cast<std::size_t>(i)] > out.bound_px) {
          off += (off.empty() ? "" : ", ") + std::to_string(i + 1) + " (" +
                 formatNumber(std::round(res[static_cast<std::size_t>(i)] * 100.0) / 100.0) +
                 " px)";
        }
      }
      return makeError(ErrorCode::InvalidState,
                       "only " + std::to_string(in.size()) + " of " + std::to_string(n) +
                           " stations agree on one affine map within " +
                           formatNumber(std::round(out.bound_px * 1000.0) / 1000.0) +
                           " px; off it: stations " + off + " (is something at the feature?)");
    }
    if (in == used) {
      break;
    }
    used = in;
    X = fitRows(A, px, used);
  }
  res = residuals(*X);
  out.offset_px = X->row(0).transpose();
  out.jacobian.col(0) = X->row(1).transpose();
  out.jacobian.col(1) = X->row(2).transpose();
  out.inlier.assign(static_cast<std::size_t>(n), false);
  for (Eigen::Index i : used) {
    out.inlier[static_cast<std::size_t>(i)] = true;
    out.residual_max_px = std::max(out.residual_max_px, res[static_cast<std::size_t>(i)]);
  }
  out.dropped = static_cast<int>(n) - static_cast<int>(used.size());
  return out;
}

void JacobianBootstrap::solve() {
  // image = c + J dp over the stations, dp relative to home: robustAffineFit's stated rule
  // (JacobianBootstrap.h), a floor of 0.15 px (a few times the detector's noise of a few
  // hundredths, and the lead screw's periodic error over a step) and at least five stations.
  // Why not least squares and the worst station dropped while it stands out (the rule before):
  // when several stations are off (at 4x with a 60 px search window the probe-tip detector's apex
  // lay 1.1-2.6 px off along the probe's axis at four of nine, seed 1) least squares spreads them
  // over every residual, none stood out by four times the median, and J came out 1.2 % off.
  const int a0 = m_config.plane_axes[0], a1 = m_config.plane_axes[1];
  const auto n = static_cast<Eigen::Index>(m_points.size());
  Eigen::MatrixXd dp(n, 2);
  Eigen::MatrixXd px(n, 2);
  for (Eigen::Index i = 0; i < n; ++i) {
    const auto& p = m_points[static_cast<std::size_t>(i)].first;
    dp(i, 0) = p[static_cast<std::size_t>(a0)] - m_home_um[static_cast<std::size_t>(a0)];
    dp(i, 1) = p[static_cast<std::size_t>(a1)] - m_home_um[static_cast<std::size_t>(a1)];
    px.row(i) = m_points[static_cast<std::size_t>(i)].second.transpose();
  }
  auto fit = robustAffineFit(dp, px, 0.15, 5);
  if (!fit) {
    fail(fit.error().message());
    return;
  }
  m_dropped = fit->dropped;
  m_residual_px = fit->residual_max_px;
  const Eigen::Matrix2d j2 = fit->jacobian;
  if (!j2.allFinite() || std::abs(j2.determinant()) < 1e-6 * j2.squaredNorm()) {
    fail("stage axes " + std::to_string(a0) + " and " + std::to_string(a1) +
         " move the feature along one line in camera '" + m_config.camera + "'");
    return;
  }
  ImageJacobian j = ImageJacobian::Zero(2, static_cast<Eigen::Index>(m_home_um.size()));
  j.col(a0) = j2.col(0);
  j.col(a1) = j2.col(1);
  m_solved = j;
}

std::vector<StageCommand> JacobianBootstrap::step(const TaskContext& ctx) {
  if (m_result) {
    return {};
  }
  if (toSeconds(ctx.now - m_start) > m_config.timeout_s) {
    fail("not done after " + formatNumber(m_config.timeout_s) + " s");
    return {};
  }
  const Station& st = m_stations[m_next];
  if (!m_visit) {
    StationPlan plan;
    plan.stage = m_config.stage;
    plan.camera = m_config.camera;
    plan.target_um = st.target_um;
    plan.measure = st.measure;
    plan.frames = m_config.frames_per_point;
    plan.search_half_px = m_config.search_half_px;
    plan.settle_tolerance_um = m_config.settle_tolerance_um;
    plan.settle_timeout_s = 10.0;
    if (m_config.approach_um > 0.0) {
      plan.approach_um.assign(st.target_um.size(), 0.0);
      plan.approach_um[static_cast<std::size_t>(m_config.plane_axes[0])] = m_config.approach_um;
      plan.approach_um[static_cast<std::size_t>(m_config.plane_axes[1])] = m_config.approach_um;
    }
    plan.what =
        st.measure ? "station " + std::to_string(m_next + 1) + " of 9" : "the start position";
    // Where the feature should be: home's position plus the move through the rough Jacobian of
    // the stations so far (none for the first two).
    if (!m_points.empty()) {
      plan.predicted_px = m_points.front().second;
    }
    m_visit.emplace(std::move(plan));
  }
  StationVisit::Step v = m_visit->step(ctx, m_config.locate);
  m_message = "measuring the image Jacobian: " + v.message;
  if (v.state == StationVisit::State::Failed) {
    if (v.not_found && st.measure && m_next >= 2 && m_hidden < m_config.max_hidden) {
      // Hidden here (the tip beside a sphere): on to the next station, the stage at this one.
      ++m_hidden;
      m_visit.reset();
      ++m_next;
      if (m_next == m_stations.size() - 1) {
        solve();
      }
      m_message = "measuring the image Jacobian: passed over " + v.message;
      return std::move(v.commands);
    }
    fail(v.message);
    return {};
  }
  if (v.state == StationVisit::State::Busy) {
    return std::move(v.commands);
  }
  if (!st.measure) {
    m_visit.reset();
    m_result = m_solved ? Expected<ImageJacobian>(*m_solved)
                        : Expected<ImageJacobian>(
                              makeError(ErrorCode::Internal, "jacobian bootstrap: not solved"));
    m_message = "image Jacobian measured";
    return std::move(v.commands);
  }
  m_points.emplace_back(m_visit->stageUm(), m_visit->imagePx());
  m_visit.reset();
  if (m_next == 1) {
    // The first step: big enough to measure? Else larger, from home again.
    const double moved = (m_points[1].second - m_points[0].second).norm();
    if (moved < m_config.min_px) {
      if (m_step_um >= m_config.max_step_um) {
        fail("the feature moved only " + formatNumber(moved) + " px for a " +
             formatNumber(m_step_um) + " um move of stage '" + m_config.stage +
             "': is it the stage camera '" + m_config.camera + "' sees?");
        return std::move(v.commands);
      }
      // Aim at a third more than min_px from what this step moved; x4 when it moved too little
      // to measure (a larger jump could carry the tool into something).
      m_step_um *= moved >= 3.0 ? std::clamp(1.3 * m_config.min_px / moved, 1.5, 8.0) : 4.0;
      m_step_um = std::min(m_step_um, m_config.max_step_um);
      m_points.resize(1);
      planStations();
      m_next = 1;
      return std::move(v.commands);
    }
  }
  ++m_next;
  if (m_next == m_stations.size() - 1) {
    solve();
  }
  return std::move(v.commands);
}

nlohmann::json jacobianToJson(const Eigen::Ref<const Eigen::MatrixXd>& j) {
  nlohmann::json rows = nlohmann::json::array();
  for (Eigen::Index r = 0; r < j.rows(); ++r) {
    nlohmann::json row = nlohmann::json::array();
    for (Eigen::Index c = 0; c < j.cols(); ++c) {
      row.push_back(j(r, c));
    }
    rows.push_back(row);
  }
  return rows;
}

Expected<std::vector<PlannedTarget>> JacobianBootstrapTask::start(const TaskContext& ctx) {
  if (Status s = m_boot.start(ctx); !s) {
    return s;
  }
  return std::vector<PlannedTarget>{};  // each station is checked before it is commanded
}

TaskStep JacobianBootstrapTask::step(const TaskContext& ctx) {
  TaskStep s;
  s.commands = m_boot.step(ctx);
  s.progress = m_boot.progress();
  s.message = m_boot.message();
  if (m_boot.done()) {
    const auto& r = *m_boot.result();
    if (r) {
      s.phase = TaskPhase::Succeeded;
      s.jacobians.push_back({{m_boot.config().camera, m_boot.config().stage}, *r});
    } else {
      s.phase = TaskPhase::Failed;
      s.message = r.error().message();
    }
  }
  return s;
}

nlohmann::json JacobianBootstrapTask::result() const {
  nlohmann::json j = {
      {"camera", m_boot.config().camera},     {"stage", m_boot.config().stage},
      {"step_um", m_boot.stepUm()},           {"residual_max_px", m_boot.residualPx()},
      {"stations_dropped", m_boot.dropped()}, {"stations_hidden", m_boot.hidden()}};
  if (m_boot.done() && *m_boot.result()) {
    j["jacobian_px_per_um"] = jacobianToJson(**m_boot.result());
  } else if (m_boot.done()) {
    j["error"] = m_boot.result()->error().message();
  }
  return j;
}

}  // namespace umanip
