// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/JacobianBootstrap.h"

#include <algorithm>
#include <cmath>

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
  if (c.frames_per_point < 1) {
    return makeError(ErrorCode::InvalidArgument,
                     "jacobian bootstrap: frames_per_point must be >= 1");
  }
  if (c.plane_axes[0] < 0 || c.plane_axes[1] < 0 || c.plane_axes[0] == c.plane_axes[1]) {
    return makeError(ErrorCode::InvalidArgument,
                     "jacobian bootstrap: plane axes " + std::to_string(c.plane_axes[0]) + " and " +
                         std::to_string(c.plane_axes[1]) + " must be two distinct axes");
  }
  if (c.camera.empty() || c.stage.empty() || c.feature.empty()) {
    return makeError(ErrorCode::InvalidArgument,
                     "jacobian bootstrap: camera, stage and feature must be named");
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
  m_next = 0;
  m_phase = Phase::Move;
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

void JacobianBootstrap::solve() {
  // image = c + J p over the stations, p relative to home (least squares, 3 x 2 unknowns). A
  // station whose residual is more than four times the median and more than 0.15 px (the
  // detector's noise is a few hundredths) was disturbed: it is dropped, the worst first, while
  // six remain.
  const auto n = static_cast<Eigen::Index>(m_home_um.size());
  const int a0 = m_config.plane_axes[0], a1 = m_config.plane_axes[1];
  std::vector<std::size_t> used(m_points.size());
  for (std::size_t i = 0; i < used.size(); ++i) {
    used[i] = i;
  }
  Eigen::MatrixXd X;
  for (;;) {
    Eigen::MatrixXd A(static_cast<Eigen::Index>(used.size()), 3);
    Eigen::MatrixXd B(static_cast<Eigen::Index>(used.size()), 2);
    for (std::size_t r = 0; r < used.size(); ++r) {
      const auto i = static_cast<Eigen::Index>(r);
      const auto& p = m_points[used[r]].first;
      A(i, 0) = 1.0;
      A(i, 1) = p[static_cast<std::size_t>(a0)] - m_home_um[static_cast<std::size_t>(a0)];
      A(i, 2) = p[static_cast<std::size_t>(a1)] - m_home_um[static_cast<std::size_t>(a1)];
      B.row(i) = m_points[used[r]].second.transpose();
    }
    X = A.colPivHouseholderQr().solve(B);  // 3 x 2
    const Eigen::MatrixXd R = A * X - B;
    std::vector<double> res(used.size());
    for (std::size_t r = 0; r < used.size(); ++r) {
      res[r] = R.row(static_cast<Eigen::Index>(r)).norm();
    }
    std::vector<double> sorted = res;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<long>(sorted.size() / 2),
                     sorted.end());
    const double limit = std::max(0.15, 4.0 * sorted[sorted.size() / 2]);
    const auto worst =
        static_cast<std::size_t>(std::max_element(res.begin(), res.end()) - res.begin());
    m_residual_px = res[worst];
    if (res[worst] <= limit || used.size() <= 6) {
      break;
    }
    ++m_dropped;
    used.erase(used.begin() + static_cast<long>(worst));
  }
  Eigen::Matrix2d j2;
  j2.col(0) = X.row(1).transpose();
  j2.col(1) = X.row(2).transpose();
  if (!j2.allFinite() || std::abs(j2.determinant()) < 1e-6 * j2.squaredNorm()) {
    fail("stage axes " + std::to_string(a0) + " and " + std::to_string(a1) +
         " move the feature along one line in camera '" + m_config.camera + "'");
    return;
  }
  ImageJacobian j = ImageJacobian::Zero(2, n);
  j.col(a0) = j2.col(0);
  j.col(a1) = j2.col(1);
  m_solved = j;
}

std::vector<StageCommand> JacobianBootstrap::step(const TaskContext& ctx) {
  std::vector<StageCommand> cmds;
  if (m_result) {
    return cmds;
  }
  if (toSeconds(ctx.now - m_start) > m_config.timeout_s) {
    fail("not done after " + formatNumber(m_config.timeout_s) + " s");
    return cmds;
  }
  const Station& st = m_stations[m_next];
  const std::string where =
      st.measure ? "station " + std::to_string(m_next + 1) + " of 9" : "the start position";
  switch (m_phase) {
    case Phase::Move:
      if (ctx.check_target) {
        if (Status r = ctx.check_target(m_config.stage, st.target_um); !r) {
          fail(where + ": " + r.message());
          return cmds;
        }
      }
      cmds.push_back({m_config.stage, StageCommand::Kind::MoveAbsolute, st.target_um});
      m_move_started = ctx.now;
      m_last_pos.reset();
      m_phase = Phase::Settle;
      m_message = "measuring the image Jacobian: moving to " + where;
      return cmds;
    case Phase::Settle: {
      auto pos = ctx.stages.latest(m_config.stage);
      if (!pos || pos->size() != st.target_um.size()) {
        return cmds;
      }
      bool there = true, still = m_last_pos.has_value();
      for (std::size_t i = 0; i < pos->size(); ++i) {
        there = there && std::abs((*pos)[i] - st.target_um[i]) <= m_config.settle_tolerance_um;
        still =
            still && std::abs((*pos)[i] - (*m_last_pos)[i]) <= 0.25 * m_config.settle_tolerance_um;
      }
      m_last_pos = pos;
      if (!(there && still)) {
        if (toSeconds(ctx.now - m_move_started) > 10.0) {
          fail("stage '" + m_config.stage + "' did not reach " + where + " within 10 s");
        }
        return cmds;
      }
      if (!st.measure) {
        m_result = m_solved ? Expected<ImageJacobian>(*m_solved)
                            : Expected<ImageJacobian>(
                                  makeError(ErrorCode::Internal, "jacobian bootstrap: not solved"));
        m_message = "image Jacobian measured";
        return cmds;
      }
      m_arrived = ctx.now;
      m_samples_px.clear();
      m_samples_um.clear();
      m_phase = Phase::Measure;
      m_message = "measuring the image Jacobian at " + where;
      return cmds;
    }
    case Phase::Measure: {
      auto fit = ctx.perception.features.find(m_config.feature);
      auto frame = ctx.frames.find(m_config.camera);
      const double exposure_s =
          frame != ctx.frames.end() && frame->second ? 0.5e-6 * frame->second->exposure_us : 0.0;
      if (fit == ctx.perception.features.end() || !fit->second.detected ||
          fit->second.camera != m_config.camera || fit->second.frame_t_s == m_last_frame_t_s ||
          fit->second.frame_t_s - exposure_s < toSeconds(*m_arrived)) {
        if (toSeconds(ctx.now - *m_arrived) > 3.0) {
          fail(where + ": the feature '" + m_config.feature + "' was not detected in camera '" +
               m_config.camera + "' for 3 s");
        }
        return cmds;
      }
      m_last_frame_t_s = fit->second.frame_t_s;
      auto at = ctx.stages.positionAt(m_config.stage, fromSeconds(fit->second.frame_t_s));
      m_samples_px.emplace_back(fit->second.measured.u_px, fit->second.measured.v_px);
      m_samples_um.push_back(at ? *at : st.target_um);
      if (static_cast<int>(m_samples_px.size()) < m_config.frames_per_point) {
        return cmds;
      }
      Eigen::Vector2d px = Eigen::Vector2d::Zero();
      std::vector<double> um(m_samples_um.front().size(), 0.0);
      for (std::size_t k = 0; k < m_samples_px.size(); ++k) {
        px += m_samples_px[k] / double(m_samples_px.size());
        for (std::size_t i = 0; i < um.size() && i < m_samples_um[k].size(); ++i) {
          um[i] += m_samples_um[k][i] / double(m_samples_um.size());
        }
      }
      m_points.emplace_back(um, px);
      m_phase = Phase::Move;
      if (m_next == 1) {
        // The first step: big enough to measure? Else four times larger, from home again.
        const double moved = (m_points[1].second - m_points[0].second).norm();
        if (moved < m_config.min_px) {
          if (m_step_um >= m_config.max_step_um) {
            fail("the feature moved only " + formatNumber(moved) + " px for a " +
                 formatNumber(m_step_um) + " um move of stage '" + m_config.stage +
                 "': is it the stage camera '" + m_config.camera + "' sees?");
            return cmds;
          }
          // Aim at a third more than min_px from what this step moved; x4 when it moved too
          // little to measure (a larger jump could carry the tool into something).
          m_step_um *= moved >= 3.0 ? std::clamp(1.3 * m_config.min_px / moved, 1.5, 8.0) : 4.0;
          m_step_um = std::min(m_step_um, m_config.max_step_um);
          m_points.resize(1);
          planStations();
          m_next = 1;
          return cmds;
        }
      }
      ++m_next;
      if (m_next == m_stations.size() - 1) {
        solve();
      }
      return cmds;
    }
  }
  return cmds;
}

nlohmann::json jacobianToJson(const ImageJacobian& j) {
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
  nlohmann::json j = {{"camera", m_boot.config().camera},
                      {"stage", m_boot.config().stage},
                      {"step_um", m_boot.stepUm()},
                      {"residual_max_px", m_boot.residualPx()},
                      {"stations_dropped", m_boot.dropped()}};
  if (m_boot.done() && *m_boot.result()) {
    j["jacobian_px_per_um"] = jacobianToJson(**m_boot.result());
  } else if (m_boot.done()) {
    j["error"] = m_boot.result()->error().message();
  }
  return j;
}

}  // namespace umanip
