// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/ServoTask.h"

#include <algorithm>
#include <cmath>

namespace umanip {

namespace {
constexpr std::size_t kTravelledPoints = 300;
constexpr double kPlannedSamples = 64;

Eigen::Vector2d toVec(const PointPx& p) {
  return {p.u_px, p.v_px};
}
PointPx toPoint(const Eigen::Vector2d& v) {
  return {v.x(), v.y()};
}
}  // namespace

Expected<std::shared_ptr<ServoTask>> ServoTask::create(ServoTaskConfig config) {
  if (!config.target && !config.path) {
    return makeError(ErrorCode::InvalidArgument, "servo task: needs a target point or a path");
  }
  if (config.target &&
      (!std::isfinite(config.target->u_px) || !std::isfinite(config.target->v_px))) {
    return makeError(ErrorCode::InvalidArgument, "servo task: target is not finite");
  }
  if (!(config.tolerance_px > 0.0) || !(config.timeout_s > 0.0) || !(config.hold_s >= 0.0)) {
    return makeError(ErrorCode::InvalidArgument,
                     "servo task: tolerance_px, timeout_s must be > 0 and hold_s >= 0");
  }
  auto law = makeServoLaw(config.law, config.gains);
  if (!law) {
    return law.error();
  }
  return std::shared_ptr<ServoTask>(new ServoTask(std::move(config), std::move(*law)));
}

std::optional<Eigen::Vector2d> ServoTask::estimate(const TaskContext& ctx, const FeatureState& f,
                                                   const ImageJacobian& j) const {
  if (!f.valid) {
    return std::nullopt;
  }
  Eigen::Vector2d s = toVec(f.position);
  if (!m_law->wantsPrediction()) {
    return s;
  }
  auto now = ctx.stages.latest(m_config.stage);
  auto then = ctx.stages.positionAt(m_config.stage, fromSeconds(f.frame_t_s));
  if (!now || !then) {
    return s;
  }
  // The tool moves with the slide, not the encoder: through the feature's play model (the slide
  // at the frame carried to the encoder now; without one the slide follows the encoder).
  const auto off_now = slideOffsetNow(f, ctx.stages, m_config.stage);
  Eigen::VectorXd dp(j.cols());
  for (Eigen::Index i = 0; i < j.cols(); ++i) {
    const auto k = static_cast<std::size_t>(i);
    if (k >= now->size() || k >= then->size()) {
      dp(i) = 0.0;
      continue;
    }
    dp(i) = (*now)[k] - (*then)[k];
    if (off_now && k < off_now->size()) {
      dp(i) += (*off_now)[k] - f.slide_offset_um[k];
    }
  }
  return s + j * dp;
}

Eigen::VectorXd ServoTask::playToTakeUp(const TaskContext& ctx, const FeatureState& f,
                                        const Eigen::Vector2d& s, const Eigen::Vector2d& target,
                                        const Eigen::Vector2d& target_next) {
  const Eigen::Index n = m_jacobian.cols();
  Eigen::VectorXd take = Eigen::VectorXd::Zero(n);
  if (m_press.size() != n) {
    m_press = Eigen::VectorXi::Zero(n);
  }
  const auto un = static_cast<std::size_t>(n);
  if (!m_config.compensate_backlash || !m_law->wantsPrediction() || f.play_um.size() < un ||
      f.slide_offset_um.size() < un) {
    return take;
  }
  const auto off_now = slideOffsetNow(f, ctx.stages, m_config.stage);
  if (!off_now || off_now->size() < un) {
    return take;
  }
  const Eigen::MatrixXd jp = pseudoInverse(m_jacobian);
  const Eigen::VectorXd path = jp * (target_next - target);  // the path's own motion (no noise)
  const Eigen::VectorXd need = jp * (target_next - s);       // what the tool must move
  for (Eigen::Index i = 0; i < n; ++i) {
    const auto k = static_cast<std::size_t>(i);
    const double b = f.play_um[k];
    const double px_per_um = m_jacobian.col(i).norm();
    if (!(b > 0.0) || !(px_per_um > 0.0)) {
      continue;
    }
    const double reverse_um = m_config.backlash_reverse_px / px_per_um;
    int& side = m_press(i);
    if (need(i) > reverse_um) {
      side = 1;
    } else if (need(i) < -reverse_um) {
      side = -1;
    } else if (path(i) != 0.0) {
      side = path(i) > 0.0 ? 1 : -1;  // the path turns back: take the play up as it does
    }
    if (side == 0) {
      continue;  // not moved yet: the side pressed is not known
    }
    // From where the slide sits in the play now to pressed on the side the tool moves, where the
    // encoder leads it by b/2.
    take(i) = (*off_now)[k] + side * 0.5 * b;
  }
  return take;
}

Expected<std::vector<PlannedTarget>> ServoTask::start(const TaskContext& ctx) {
  auto fit = ctx.perception.features.find(m_config.feature);
  if (fit == ctx.perception.features.end() || !fit->second.valid) {
    return makeError(ErrorCode::InvalidArgument,
                     "servo task: feature '" + m_config.feature + "' is not tracked");
  }
  auto jit = ctx.jacobians.find({m_config.camera, m_config.stage});
  if (jit == ctx.jacobians.end()) {
    if (!m_config.bootstrap_if_missing || !m_config.bootstrap.locate) {
      return makeError(ErrorCode::InvalidArgument,
                       "servo task: no image-to-stage jacobian for camera '" + m_config.camera +
                           "' and stage '" + m_config.stage + "' (calibrate first)");
    }
    JacobianBootstrapConfig bc = m_config.bootstrap;
    bc.camera = m_config.camera;
    bc.stage = m_config.stage;
    m_boot.emplace(bc);
    if (Status s = m_boot->start(ctx); !s) {
      return s;
    }
    return std::vector<PlannedTarget>{};  // the path is checked once the Jacobian is known
  }
  return begin(ctx, jit->second);
}

Expected<std::vector<PlannedTarget>> ServoTask::begin(const TaskContext& ctx,
                                                      const ImageJacobian& j) {
  if (Status s = checkJacobian(j); !s) {
    return s;
  }
  m_jacobian = j;
  auto fit = ctx.perception.features.find(m_config.feature);
  if (fit == ctx.perception.features.end() || !fit->second.valid) {
    return makeError(ErrorCode::InvalidArgument,
                     "servo task: feature '" + m_config.feature + "' is not tracked");
  }
  auto s = estimate(ctx, fit->second, m_jacobian);
  auto p = ctx.stages.latest(m_config.stage);
  if (!s || !p) {
    return makeError(ErrorCode::InvalidArgument,
                     "servo task: no position for stage '" + m_config.stage + "'");
  }
  // Saturate at the supervisor's velocity limits (the law never asks for more than allowed).
  auto vit = ctx.velocity_limits_um_s.find(m_config.stage);
  if (vit != ctx.velocity_limits_um_s.end()) {
    std::vector<double> lim(
        vit->second.begin(),
        vit->second.begin() +
            std::min<std::ptrdiff_t>(static_cast<std::ptrdiff_t>(vit->second.size()),
                                     m_jacobian.cols()));
    if (m_config.gains.v_max_um_s.empty()) {
      m_config.gains.v_max_um_s = lim;
    } else {
      for (std::size_t i = 0; i < lim.size() && i < m_config.gains.v_max_um_s.size(); ++i) {
        m_config.gains.v_max_um_s[i] = std::min(m_config.gains.v_max_um_s[i], lim[i]);
      }
    }
    auto law = makeServoLaw(m_config.law, m_config.gains);
    if (!law) {
      return law.error();
    }
    m_law = std::move(*law);
  }
  if (m_config.path) {
    TrajectorySpec spec = *m_config.path;
    spec.origin_px = *s;
    auto t = Trajectory::create(spec);
    if (!t) {
      return t.error();
    }
    m_trajectory = *t;
    m_anchor_path = true;
  } else {
    m_trajectory = Trajectory::constant(toVec(*m_config.target));
  }
  m_start = ctx.now;
  m_initial_error_px = (m_trajectory->positionPx(0.0) - *s).norm();
  // Where the stage would be at each point of the path: J^+ maps the image offset to the stage.
  const Eigen::MatrixXd jp = pseudoInverse(m_jacobian);
  std::vector<PlannedTarget> planned;
  const int samples = m_trajectory->isStatic() ? 1 : static_cast<int>(kPlannedSamples);
  for (int i = 0; i < samples; ++i) {
    const double t = m_trajectory->isStatic() ? 0.0 : m_config.timeout_s * i / (samples - 1.0);
    Eigen::VectorXd d = jp * (m_trajectory->positionPx(t) - *s);
    PlannedTarget pt{m_config.stage, *p};
    for (Eigen::Index k = 0; k < d.size() && static_cast<std::size_t>(k) < pt.position_um.size();
         ++k) {
      pt.position_um[static_cast<std::size_t>(k)] += d(k);
    }
    planned.push_back(std::move(pt));
  }
  return planned;
}

TaskStep ServoTask::step(const TaskContext& ctx) {
  if (!m_boot) {
    return servo(ctx);
  }
  TaskStep out;
  out.commands = m_boot->step(ctx);
  out.message = m_boot->message();
  out.progress = 0.0;
  if (!m_boot->done()) {
    return out;
  }
  const Expected<ImageJacobian> measured = *m_boot->result();  // a copy: m_boot goes next
  m_boot.reset();
  if (!measured) {
    out.phase = TaskPhase::Failed;
    out.message = measured.error().message();
    return out;
  }
  const ImageJacobian j = *measured;
  out.jacobians.push_back({{m_config.camera, m_config.stage}, j});
  out.events.push_back({"jacobian_bootstrapped",
                        m_config.camera + "/" + m_config.stage + " measured by small moves",
                        {{"jacobian_px_per_um", jacobianToJson(j)}}});
  auto planned = begin(ctx, j);
  if (!planned) {
    out.phase = TaskPhase::Failed;
    out.message = planned.error().message();
    return out;
  }
  for (const auto& p : *planned) {
    if (ctx.check_target) {
      if (Status s = ctx.check_target(p.stage, p.position_um); !s) {
        out.phase = TaskPhase::Failed;
        out.message = s.message();
        return out;
      }
    }
  }
  out.message = "servoing";
  return out;
}

TaskStep ServoTask::servo(const TaskContext& ctx) {
  TaskStep out;
  const std::size_t n_axes =
      ctx.stages.latest(m_config.stage).value_or(std::vector<double>{}).size();
  std::vector<double> zero(n_axes, 0.0);
  // The engine's Jacobian now: one installed while the task runs (the online recalibration after a
  // zoom change, the calibration keeper) replaces the one the task started with.
  if (auto jit = ctx.jacobians.find({m_config.camera, m_config.stage});
      jit != ctx.jacobians.end() && jit->second.cols() == m_jacobian.cols() &&
      jit->second.allFinite() && !jit->second.isApprox(m_jacobian, 1e-12)) {
    m_jacobian = jit->second;
  }
  auto fit = ctx.perception.features.find(m_config.feature);
  std::optional<Eigen::Vector2d> s;
  if (fit != ctx.perception.features.end()) {
    s = estimate(ctx, fit->second, m_jacobian);
  }
  // A path starts where the feature is at its first step: start() saw the previous tick's
  // perception (the engine applies commands before it perceives), a frame older.
  if (m_anchor_path && s && m_config.path) {
    TrajectorySpec spec = *m_config.path;
    spec.origin_px = *s;
    if (auto tr = Trajectory::create(spec)) {
      m_trajectory = *tr;
    }
    m_start = ctx.now;
    m_anchor_path = false;
  }
  const double t = toSeconds(ctx.now - m_start);
  const Eigen::Vector2d target = m_trajectory->positionPx(t);
  out.telemetry["target_u_px"] = target.x();
  out.telemetry["target_v_px"] = target.y();
  if (!s) {
    ++m_lost;
    m_last_v_um_s = Eigen::VectorXd::Zero(m_jacobian.cols());
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    out.telemetry["lost_ticks"] = m_lost;
    if (m_lost > m_config.max_lost_frames) {
      out.phase = TaskPhase::Failed;
      out.message =
          "feature '" + m_config.feature + "' lost for " + std::to_string(m_lost) + " ticks";
    } else {
      out.message = "feature lost";
    }
    return out;
  }
  m_lost = 0;
  ServoInput in;
  in.s_px = *s;
  in.s_star_px = target;
  in.s_star_next_px = m_trajectory->positionPx(t + ctx.period_s);
  // A reversing axis: the encoder must first cross the play before the tool moves; that crossing is
  // added to the next period's motion (the law's feedforward), so the tool turns with the path.
  const Eigen::VectorXd take = playToTakeUp(ctx, fit->second, *s, in.s_star_px, in.s_star_next_px);
  in.s_star_next_px += m_jacobian * take;
  in.jacobian = m_jacobian;
  in.period_s = ctx.period_s;
  // The stage's velocity now: the last command, reached at the stage's rated acceleration when
  // the law knows it (the command of one period ago may still be ramping).
  const Eigen::VectorXd last_cmd = m_last_v_um_s.size() == m_jacobian.cols()
                                       ? m_last_v_um_s
                                       : Eigen::VectorXd(Eigen::VectorXd::Zero(m_jacobian.cols()));
  if (m_model_v_um_s.size() != m_jacobian.cols()) {
    m_model_v_um_s = Eigen::VectorXd::Zero(m_jacobian.cols());
  }
  m_model_v_um_s =
      rampVelocity(m_model_v_um_s, last_cmd, m_law->gains().stage_accel_um_s2, ctx.period_s);
  in.v_now_um_s = m_model_v_um_s;
  auto v = m_law->velocityUmS(in);
  if (!v) {
    out.phase = TaskPhase::Failed;
    out.message = v.error().message();
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    return out;
  }
  std::vector<double> cmd = zero;
  m_last_v_um_s = Eigen::VectorXd::Zero(m_jacobian.cols());
  for (Eigen::Index i = 0; i < v->size() && static_cast<std::size_t>(i) < cmd.size(); ++i) {
    cmd[static_cast<std::size_t>(i)] = (*v)(i)*ctx.velocity_scale;
    m_last_v_um_s(i) = cmd[static_cast<std::size_t>(i)];
    m_max_v_um_s = std::max(m_max_v_um_s, std::abs(cmd[static_cast<std::size_t>(i)]));
  }
  const double err = (target - *s).norm();
  m_last_error_px = err;
  if (err <= m_config.tolerance_px) {
    if (!m_within_since_s) {
      m_within_since_s = t;
    }
  } else {
    m_within_since_s.reset();
  }
  const bool settled = m_within_since_s && t - *m_within_since_s >= m_config.hold_s;
  if (settled && !m_settle_time_s) {
    m_settle_time_s = *m_within_since_s;
  }
  if (!settled) {
    m_settle_time_s.reset();
  }

  out.telemetry["measured_u_px"] = fit->second.position.u_px;
  out.telemetry["measured_v_px"] = fit->second.position.v_px;
  out.telemetry["predicted_u_px"] = s->x();
  out.telemetry["predicted_v_px"] = s->y();
  out.telemetry["error_px"] = err;
  out.telemetry["settled"] = settled ? 1.0 : 0.0;
  double v_abs_max = 0.0;
  for (std::size_t i = 0; i < cmd.size(); ++i) {
    out.telemetry["v" + std::to_string(i) + "_um_s"] = cmd[i];
    v_abs_max = std::max(v_abs_max, std::abs(cmd[i]));
  }
  out.telemetry["v_max_um_s"] = v_abs_max;
  for (Eigen::Index i = 0; i < take.size(); ++i) {
    out.telemetry["play_take_up" + std::to_string(i) + "_um"] = take(i);
  }

  m_travelled.push_back(toPoint(*s));
  if (m_travelled.size() > kTravelledPoints) {
    m_travelled.pop_front();
  }
  Overlay path{
      Overlay::Shape::Polyline, m_config.camera, {m_travelled.begin(), m_travelled.end()}, 0.0, 1.0,
      {0, 200, 255, 255},       "path"};
  out.overlays.push_back(std::move(path));
  out.overlays.push_back({Overlay::Shape::Circle,
                          m_config.camera,
                          {toPoint(target)},
                          6.0,
                          1.5,
                          {255, 60, 60, 255},
                          "target"});
  out.overlays.push_back({Overlay::Shape::Point,
                          m_config.camera,
                          {toPoint(*s)},
                          0.0,
                          2.0,
                          {60, 255, 60, 255},
                          m_config.feature});

  const bool is_path = m_config.path.has_value();
  if (is_path) {
    out.progress = std::min(1.0, t / m_config.timeout_s);
    if (t >= m_config.timeout_s) {
      out.phase = TaskPhase::Succeeded;
      out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
      return out;
    }
  } else {
    out.progress =
        m_initial_error_px > 0.0
            ? std::clamp(1.0 - (err - m_config.tolerance_px) / m_initial_error_px, 0.0, 1.0)
            : 1.0;
    if (settled && m_config.finish_when_settled) {
      out.phase = TaskPhase::Succeeded;
      out.progress = 1.0;
      out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
      return out;
    }
    if (t >= m_config.timeout_s) {
      out.phase = (settled || m_settle_time_s) ? TaskPhase::Succeeded : TaskPhase::Failed;
      out.message =
          settled ? "" : "not settled within " + std::to_string(m_config.timeout_s) + " s";
      out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
      return out;
    }
  }
  out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, cmd});
  return out;
}

nlohmann::json ServoTask::result() const {
  nlohmann::json r = {{"law", std::string(servoLawName(m_config.law))},
                      {"final_error_px", m_last_error_px},
                      {"max_velocity_um_s", m_max_v_um_s}};
  r["settling_time_s"] = m_settle_time_s ? nlohmann::json(*m_settle_time_s) : nlohmann::json();
  return r;
}

}  // namespace umanip
