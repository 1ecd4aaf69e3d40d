// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/CompressTask.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "core/vision/ContactFlow.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

constexpr std::string_view kWho = "compress";

double dot(const std::vector<double>& a, const std::vector<double>& b) {
  double s = 0.0;
  for (std::size_t i = 0; i < std::min(a.size(), b.size()); ++i) {
    s += a[i] * b[i];
  }
  return s;
}

double norm(const std::vector<double>& a) {
  return std::sqrt(dot(a, a));
}

std::string listNumbers(const std::vector<double>& v) {
  std::string s = "(";
  for (std::size_t i = 0; i < v.size(); ++i) {
    s += (i ? ", " : "") + formatNumber(v[i]);
  }
  return s + ")";
}

nlohmann::json orNull(double v, bool ok) {
  return ok && std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr);
}

}  // namespace

Status checkCompressConfig(const CompressConfig& c) {
  if (c.stage.empty() || c.sensor.empty()) {
    return makeError(ErrorCode::InvalidArgument, "compress: stage and sensor must be named");
  }
  if (Status s = checkPositive(kWho, "speed_um_s", c.speed_um_s); !s) {
    return s;
  }
  if (Status s = checkPositive(kWho, "max_force_uN", c.max_force_uN); !s) {
    return s;
  }
  if (Status s = checkPositive(kWho, "max_indentation_um", c.max_indentation_um); !s) {
    return s;
  }
  if (Status s = checkPositive(kWho, "max_approach_um", c.max_approach_um); !s) {
    return s;
  }
  if (Status s = checkPositive(kWho, "baseline_s", c.baseline_s); !s) {
    return s;
  }
  if (Status s = checkPositive(kWho, "contact_sigma", c.contact_sigma); !s) {
    return s;
  }
  if (Status s = checkPositive(kWho, "stale_s", c.stale_s); !s) {
    return s;
  }
  if (Status s = checkPositive(kWho, "return_tolerance_um", c.return_tolerance_um); !s) {
    return s;
  }
  if (Status s = checkNonNegative(kWho, "timeout_s", c.timeout_s); !s) {
    return s;
  }
  if (Status s = checkInRange(kWho, "online_lambda", c.online_lambda, 1e-6, 1.0); !s) {
    return s;
  }
  if (auto v = est::parseMembraneVariant(c.variant); !v) {
    return makeError(ErrorCode::InvalidArgument, "compress: " + v.error().message());
  }
  if (Status s = checkNonNegative(kWho, "force_safe_sigma", c.force_safe_sigma); !s) {
    return s;
  }
  if (Status s =
          checkInRange(kWho, "force_safe_min_fraction", c.force_safe_min_fraction, 1e-4, 0.5);
      !s) {
    return s;
  }
  if (Status s = est::checkLocalPolyOptions(c.derivative); !s) {
    return s.withContext("compress");
  }
  for (const auto* v : {&c.direction, &c.toward_um, &c.sensor_axis}) {
    for (double x : *v) {
      if (!std::isfinite(x)) {
        return makeError(ErrorCode::InvalidArgument,
                         "compress: a direction, toward_um or sensor_axis entry is not finite");
      }
    }
  }
  if (!c.direction.empty() && norm(c.direction) < 1e-9) {
    return makeError(ErrorCode::InvalidArgument, "compress: direction is the zero vector");
  }
  if (c.direction.empty() && c.toward_um.size() < 2) {
    return makeError(ErrorCode::InvalidArgument,
                     "compress: give a direction or toward_um (at least x and y)");
  }
  if (!c.sensor_axis.empty() && norm(c.sensor_axis) < 1e-9) {
    return makeError(ErrorCode::InvalidArgument, "compress: sensor_axis is the zero vector");
  }
  if (c.deformation != "encoders" && c.deformation != "vision") {
    return makeError(ErrorCode::InvalidArgument, "compress: deformation '" + c.deformation +
                                                     "' is not one of encoders, vision");
  }
  if (c.deformation == "vision" && c.vision_camera.empty()) {
    return makeError(ErrorCode::InvalidArgument,
                     "compress: deformation 'vision' needs vision_camera (the camera to track "
                     "the contact point in)");
  }
  if (!c.vision_camera.empty() && !c.align && (!c.direction.empty() || c.toward_um.size() < 2)) {
    return makeError(ErrorCode::InvalidArgument,
                     "compress: vision needs toward_um (the body's centre), not a direction, or "
                     "the alignment (align)");
  }
  if (c.learn_play &&
      (!std::isfinite(c.play_stroke_um) || c.play_stroke_um <= 0.0 || c.play_cycles < 1 ||
       c.play_frames < 1 || !std::isfinite(c.play_timeout_s) || c.play_timeout_s <= 0.0)) {
    return makeError(ErrorCode::InvalidArgument,
                     "compress: learn_play needs play_stroke_um > 0 (" +
                         formatNumber(c.play_stroke_um) + "), play_cycles >= 1 (" +
                         std::to_string(c.play_cycles) + "), play_frames >= 1 (" +
                         std::to_string(c.play_frames) + ") and play_timeout_s > 0 (" +
                         formatNumber(c.play_timeout_s) + ")");
  }
  if (c.align) {
    if (c.direction.empty()) {
      return makeError(ErrorCode::InvalidArgument,
                       "compress: align needs direction (the probe's axis, along which it pushes)");
    }
    EmbryoAlignConfig a = c.alignment;
    a.direction = c.direction;
    if (Status s = checkEmbryoAlignConfig(a); !s) {
      return s.withContext("compress");
    }
  }
  return {};
}

CompressTask::CompressTask(CompressConfig config) : m_config(std::move(config)) {}

Expected<std::vector<PlannedTarget>> CompressTask::start(const TaskContext& ctx) {
  if (Status s = checkCompressConfig(m_config); !s) {
    return s;
  }
  auto pos = ctx.stages.latest(m_config.stage);
  if (!pos || pos->empty()) {
    return makeError(ErrorCode::InvalidState,
                     "compress: stage '" + m_config.stage + "' has no position yet");
  }
  m_result = nlohmann::json::object();
  if (m_config.align) {
    EmbryoAlignConfig a = m_config.alignment;
    a.stage = m_config.stage;
    a.direction = m_config.direction;
    m_align.emplace(a);
    m_phase = Phase::Align;
    m_start = ctx.now;
    // Where it goes is found as it goes: each move is checked against the soft limits then.
    return std::vector<PlannedTarget>{};
  }
  auto far = prepare(ctx, *pos);
  if (!far) {
    return far.error();
  }
  beginPlay(ctx);
  return std::vector<PlannedTarget>{{m_config.stage, *far}};
}

Expected<std::vector<double>> CompressTask::prepare(const TaskContext& ctx,
                                                    const std::vector<double>& position) {
  const std::vector<double>* pos = &position;
  m_start_um = *pos;
  const std::size_t axes = pos->size();
  m_dir.assign(axes, 0.0);
  if (!m_config.direction.empty()) {
    if (m_config.direction.size() > axes) {
      return makeError(ErrorCode::InvalidArgument, "compress: direction has " +
                                                       std::to_string(m_config.direction.size()) +
                                                       " entries, the stage '" + m_config.stage +
                                                       "' " + std::to_string(axes) + " axes");
    }
    std::copy(m_config.direction.begin(), m_config.direction.end(), m_dir.begin());
  } else {
    if (axes < 2) {
      return makeError(ErrorCode::InvalidArgument, "compress: toward_um needs an x-y stage");
    }
    m_dir[0] = m_config.toward_um[0] - m_start_um[0];
    m_dir[1] = m_config.toward_um[1] - m_start_um[1];
    if (std::hypot(m_dir[0], m_dir[1]) < 1e-6) {
      return makeError(ErrorCode::InvalidArgument, "compress: the stage is already at toward_um " +
                                                       listNumbers(m_config.toward_um) +
                                                       " in x-y: no direction");
    }
  }
  const double n = norm(m_dir);
  for (double& d : m_dir) {
    d /= n;
  }
  m_cos = 1.0;
  if (!m_config.sensor_axis.empty()) {
    std::vector<double> ax(axes, 0.0);
    std::copy_n(m_config.sensor_axis.begin(), std::min(axes, m_config.sensor_axis.size()),
                ax.begin());
    m_cos = dot(ax, m_dir) / norm(m_config.sensor_axis);
    if (m_cos < 0.2) {
      return makeError(ErrorCode::InvalidArgument,
                       "compress: the sensing axis " + listNumbers(m_config.sensor_axis) +
                           " makes a cosine of " + formatNumber(m_cos) + " with the direction " +
                           listNumbers(m_dir) + " (< 0.2: the sensor would not see the push)");
    }
  }
  auto vl = ctx.velocity_limits_um_s.find(m_config.stage);
  if (vl != ctx.velocity_limits_um_s.end()) {
    for (std::size_t i = 0; i < std::min(axes, vl->second.size()); ++i) {
      if (std::abs(m_dir[i]) * m_config.speed_um_s > vl->second[i]) {
        return makeError(ErrorCode::InvalidArgument,
                         "compress: speed_um_s=" + formatNumber(m_config.speed_um_s) +
                             " exceeds the velocity limit of axis " + std::to_string(i) + " (" +
                             formatNumber(vl->second[i]) + " um/s)");
      }
    }
  }
  if (auto stop = ctx.force_stop_uN.find(m_config.sensor); stop != ctx.force_stop_uN.end()) {
    if (m_config.max_force_uN >= stop->second) {
      return makeError(ErrorCode::InvalidArgument,
                       "compress: max_force_uN=" + formatNumber(m_config.max_force_uN) +
                           " is not below the safety stop of sensor '" + m_config.sensor + "' (" +
                           formatNumber(stop->second) + " uN)");
    }
  }
  m_max_travel_um = m_config.max_approach_um + m_config.max_indentation_um;
  std::vector<double> far = m_start_um;
  for (std::size_t i = 0; i < axes; ++i) {
    far[i] += m_dir[i] * m_max_travel_um;
  }
  m_timeout_s = m_config.timeout_s > 0.0
                    ? m_config.timeout_s
                    : 1.5 * (m_config.max_approach_um + 2.0 * m_config.max_indentation_um) /
                              m_config.speed_um_s +
                          m_config.baseline_s + 10.0;
  auto online = est::OnlineMembraneEstimator::create(1.0 / ctx.period_s, m_config.derivative,
                                                     m_config.online_lambda);
  if (!online) {
    return online.error();
  }
  m_online = std::move(*online);
  m_variant = *est::parseMembraneVariant(m_config.variant);
  readPlay(ctx);
  m_start = ctx.now;
  m_phase = Phase::Baseline;
  return far;
}

void CompressTask::readPlay(const TaskContext& ctx) {
  const std::size_t axes = m_start_um.size();
  m_play_um.clear();
  m_slide_off_um.clear();
  m_play_source = "none";
  if (!m_config.play_feature.empty()) {
    auto f = ctx.perception.features.find(m_config.play_feature);
    if (f != ctx.perception.features.end() && !f->second.play_um.empty()) {
      if (auto off = slideOffsetNow(f->second, ctx.stages, m_config.stage)) {
        m_play_um.assign(axes, 0.0);
        m_slide_off_um.assign(axes, 0.0);
        for (std::size_t i = 0; i < axes && i < off->size(); ++i) {
          m_play_um[i] = std::max(0.0, f->second.play_um[i]);
          m_slide_off_um[i] = (*off)[i];
        }
        m_play_source = m_config.play_feature;
      }
    }
  }
  const auto now_um = ctx.stages.latest(m_config.stage);
  m_play_pos_um = now_um && now_um->size() == axes ? *now_um : m_start_um;
  m_play_prev_off_um = m_slide_off_um;
  m_play_prev_pos_um = m_play_pos_um;
  m_contact_play_um = 0.0;
}

void CompressTask::beginPlay(const TaskContext& ctx) {
  m_play_note.clear();
  if (!m_config.learn_play) {
    return;
  }
  if (m_config.play_feature.empty()) {
    m_play_note = "the play is not learnt: no play feature";
    return;
  }
  auto f = ctx.perception.features.find(m_config.play_feature);
  if (f == ctx.perception.features.end() || !f->second.valid || f->second.camera.empty()) {
    m_play_note = "the play is not learnt: '" + m_config.play_feature + "' is not tracked";
    return;
  }
  const std::string& camera = f->second.camera;
  if (ctx.jacobians.find({camera, m_config.stage}) == ctx.jacobians.end()) {
    m_play_note = "the play is not learnt: no Jacobian of camera '" + camera + "' for stage '" +
                  m_config.stage + "' (calibrate or bootstrap it first)";
    return;
  }
  m_play_targets.clear();
  std::vector<double> back = m_start_um;
  for (std::size_t i = 0; i < back.size() && i < m_dir.size(); ++i) {
    back[i] -= m_config.play_stroke_um * m_dir[i];
  }
  for (int k = 0; k < m_config.play_cycles; ++k) {
    m_play_targets.push_back(back);
    m_play_targets.push_back(m_start_um);
  }
  m_play_index = 0;
  m_play_commanded = false;
  m_play_reached_t_s.reset();
  m_play_seen = 0;
  m_play_t0 = ctx.now;
  m_phase = Phase::Play;
}

TaskStep CompressTask::stepPlay(const TaskContext& ctx) {
  TaskStep s;
  s.progress = 0.0;
  if (m_cancel) {
    m_cancelled = true;  // nothing pressed: end where it is (at most a stroke back)
    m_phase = Phase::Done;
    s.phase = TaskPhase::Cancelled;
    s.message = "compress: cancelled while learning the play";
    s.commands.push_back({m_config.stage, StageCommand::Kind::Halt, {}});
    return s;
  }
  s.message = "learning the play: stroke " + std::to_string(m_play_index + 1) + " of " +
              std::to_string(m_play_targets.size());
  if (toSeconds(ctx.now - m_play_t0) > m_config.play_timeout_s) {
    return fail(s, "the play's strokes were not done after " +
                       formatNumber(m_config.play_timeout_s) + " s");
  }
  auto pos = ctx.stages.latest(m_config.stage);
  if (!pos) {
    return fail(s, "stage '" + m_config.stage + "' cannot be read");
  }
  const std::vector<double>& target = m_play_targets[m_play_index];
  if (!m_play_commanded) {
    if (ctx.check_target) {
      if (Status st = ctx.check_target(m_config.stage, target); !st) {
        return fail(s, "the play's stroke: " + st.message());
      }
    }
    s.commands.push_back({m_config.stage, StageCommand::Kind::MoveAbsolute, target});
    m_play_commanded = true;
    return s;
  }
  double err = 0.0;
  for (std::size_t i = 0; i < target.size() && i < pos->size(); ++i) {
    err = std::max(err, std::abs((*pos)[i] - target[i]));
  }
  if (err > m_config.return_tolerance_um) {
    return s;
  }
  if (!m_play_reached_t_s) {
    m_play_reached_t_s = toSeconds(ctx.now);
    m_play_last_frame_t_s = *m_play_reached_t_s;
    m_play_seen = 0;
  }
  // Fresh detections of the tool standing there: the fusion sees the lost motion in them.
  auto f = ctx.perception.features.find(m_config.play_feature);
  if (f != ctx.perception.features.end() && f->second.valid && f->second.detected &&
      f->second.frame_t_s > m_play_last_frame_t_s) {
    m_play_last_frame_t_s = f->second.frame_t_s;
    ++m_play_seen;
  }
  if (m_play_seen < m_config.play_frames) {
    return s;
  }
  m_play_commanded = false;
  m_play_reached_t_s.reset();
  if (++m_play_index < m_play_targets.size()) {
    return s;
  }
  // Back at the start: the compression's geometry is unchanged, its play model the fusion's now.
  m_play_learnt = true;
  readPlay(ctx);
  m_start = ctx.now;
  m_phase = Phase::Baseline;
  return s;
}

TaskStep CompressTask::fail(TaskStep s, const std::string& why) {
  s.phase = TaskPhase::Failed;
  s.message = "compress: " + why;
  s.commands.clear();
  m_phase = Phase::Done;
  m_result["error"] = s.message;
  m_result["samples"] = m_samples.size();
  m_result["max_force_uN"] = m_max_force_uN;
  m_result["max_indentation_um"] = m_max_indentation_um;
  return s;
}

std::optional<double> CompressTask::travelAt(const TaskContext& ctx, Timestamp t) const {
  auto p = ctx.stages.positionAt(m_config.stage, t);
  if (!p) {
    return std::nullopt;
  }
  std::vector<double> d(p->size());
  for (std::size_t i = 0; i < p->size() && i < m_start_um.size(); ++i) {
    d[i] = (*p)[i] - m_start_um[i];
  }
  return dot(d, m_dir);
}

double CompressTask::playOffsetAt(const TaskContext& ctx, Timestamp t) const {
  if (m_play_um.empty()) {
    return 0.0;
  }
  auto p = ctx.stages.positionAt(m_config.stage, t);
  if (!p) {
    return 0.0;
  }
  double along = 0.0;
  for (std::size_t i = 0; i < m_play_um.size() && i < p->size() && i < m_dir.size(); ++i) {
    const double h = 0.5 * m_play_um[i];
    along +=
        m_dir[i] * std::clamp(m_play_prev_off_um[i] - ((*p)[i] - m_play_prev_pos_um[i]), -h, h);
  }
  return along;
}

void CompressTask::updatePlay(const TaskContext& ctx) {
  if (m_play_um.empty()) {
    return;
  }
  auto p = ctx.stages.latest(m_config.stage);
  if (!p) {
    return;
  }
  m_play_prev_off_um = m_slide_off_um;
  m_play_prev_pos_um = m_play_pos_um;
  for (std::size_t i = 0; i < m_play_um.size() && i < p->size(); ++i) {
    const double h = 0.5 * m_play_um[i];
    m_slide_off_um[i] = std::clamp(m_slide_off_um[i] - ((*p)[i] - m_play_pos_um[i]), -h, h);
    m_play_pos_um[i] = (*p)[i];
  }
}

std::vector<double> CompressTask::velocity(double sign, const TaskContext& ctx) const {
  std::vector<double> v(m_dir.size());
  for (std::size_t i = 0; i < v.size(); ++i) {
    v[i] = sign * m_config.speed_um_s * ctx.velocity_scale * m_dir[i];
  }
  return v;
}

std::vector<double> CompressTask::velocityAt(double speed_um_s) const {
  std::vector<double> v(m_dir.size());
  for (std::size_t i = 0; i < v.size(); ++i) {
    v[i] = speed_um_s * m_dir[i];
  }
  return v;
}

double CompressTask::safeSpeed(const TaskContext& ctx, const std::vector<ForceSample>& tick,
                               double x_um) {
  // The force now: a line through the tick's samples (along the motion), at the tick's time.
  const double n = static_cast<double>(tick.size());
  double tm = 0.0, fm = 0.0;
  for (const ForceSample& f : tick) {
    tm += toSeconds(f.t - ctx.now) / n;
    fm += (f.force_uN - m_baseline_uN) / m_cos / n;
  }
  double stt = 0.0, stf = 0.0;
  for (const ForceSample& f : tick) {
    const double dt = toSeconds(f.t - ctx.now) - tm;
    stt += dt * dt;
    stf += dt * ((f.force_uN - m_baseline_uN) / m_cos - fm);
  }
  const double slope = stt > 0.0 ? stf / stt : 0.0;  // uN/s
  m_force_now_uN = fm - slope * tm;                  // at t = now (tm <= 0)
  // Its standard deviation, from the baseline's raw spread.
  const double sigma_raw = m_sigma_raw_uN / m_cos;
  const double sigma_now =
      sigma_raw * std::sqrt(1.0 / std::max(n, 1.0) + (stt > 0.0 ? tm * tm / stt : 0.0));
  // dF/dx: the live model's, or the measured one when larger (the RLS starts at its prior).
  double k_eff = 0.0;
  if (m_online && m_online->updates() > 0) {
    const auto p = m_online->params();
    k_eff = p.k1_uN_per_um + 3.0 * p.k2_uN_per_um3 * x_um * x_um;
  }
  if (m_speed_now_um_s > 0.2 * m_config.speed_um_s) {
    k_eff = std::max(k_eff, slope / m_speed_now_um_s);
  }
  const double horizon_s = 2.0 * ctx.period_s;
  const double room =
      m_config.max_force_uN - m_config.force_safe_sigma * sigma_now - m_force_now_uN;
  if (room <= 0.0) {
    return 0.0;
  }
  if (!(k_eff > 0.0)) {
    return std::numeric_limits<double>::infinity();  // nothing predicts a rise
  }
  return room / (k_eff * horizon_s);
}

void CompressTask::trackVision(const TaskContext& ctx, TaskStep& s) {
  const std::string& cam = m_config.vision_camera;
  if (cam.empty() || !m_vision_error.empty()) {
    return;
  }
  auto fr = ctx.frames.find(cam);
  if (fr == ctx.frames.end() || !fr->second) {
    return;  // no frame yet
  }
  const Frame& f = *fr->second;
  if (m_flow && f.sequence <= m_flow_seq) {
    return;  // nothing new
  }
  const double ft = toSeconds(f.timestamp - m_start);
  auto lose = [&](const std::string& why) {
    m_vision_error = why;
    m_flow.reset();
    s.events.push_back({"vision_lost", "compress: deformation from vision stopped: " + why, {}});
  };
  if (!m_flow) {
    auto tip = ctx.perception.features.find("probe_tip");
    if (tip == ctx.perception.features.end() || !tip->second.valid || tip->second.camera != cam) {
      return lose("the probe tip is not found in camera '" + cam + "'");
    }
    auto jit = ctx.jacobians.find({cam, m_config.stage});
    const bool aligned_here = m_align_jacobian && cam == m_config.alignment.top_camera;
    if (!aligned_here && jit == ctx.jacobians.end()) {
      return lose("no Jacobian for camera '" + cam + "' and stage '" + m_config.stage + "'");
    }
    const Eigen::MatrixXd J = aligned_here ? *m_align_jacobian : Eigen::MatrixXd(jit->second);
    auto pos = ctx.stages.latest(m_config.stage);
    if (!pos) {
      return lose("stage '" + m_config.stage + "' cannot be read");
    }
    Eigen::VectorXd dir = Eigen::VectorXd::Zero(J.cols()), to_centre = dir;
    for (Eigen::Index i = 0; i < J.cols() && i < static_cast<Eigen::Index>(m_dir.size()); ++i) {
      const auto k = static_cast<std::size_t>(i);
      dir(i) = m_dir[k];
      if (k < m_config.toward_um.size() && k < pos->size()) {
        to_centre(i) = m_config.toward_um[k] - (*pos)[k];
      }
    }
    const Eigen::Vector2d dir_px = J * dir;
    if (dir_px.norm() < 1e-6) {
      return lose("the push is not seen in camera '" + cam + "'");
    }
    m_um_per_px = 1.0 / dir_px.norm();
    const Eigen::Vector2d tip_px(tip->second.position.u_px, tip->second.position.v_px);
    const Eigen::Vector2d centre_px = tip_px + J * to_centre;
    auto flow = std::make_shared<vision::ContactFlow>();
    if (Status st = flow->start(f.image, {tip_px.x(), tip_px.y()}, {centre_px.x(), centre_px.y()},
                                {dir_px.x(), dir_px.y()});
        !st) {
      return lose(st.message());
    }
    m_flow = std::move(flow);
    m_flow_seq = f.sequence;
    m_vision.emplace_back(ft, 0.0);
    s.events.push_back({"vision_started",
                        "compress: tracking " + std::to_string(m_flow->contactPoints().size()) +
                            " points on the probe and " +
                            std::to_string(m_flow->bodyPoints().size()) +
                            " in the body in camera '" + cam + "'",
                        {}});
    return;
  }
  auto r = m_flow->track(f.image);
  if (!r) {
    return lose(r.error().message());
  }
  m_flow_seq = f.sequence;
  m_vision.emplace_back(ft, r->deformation_px * m_um_per_px);
  s.telemetry["vision_points"] = r->contact_points + r->body_points;
  for (const auto* set : {&m_flow->contactPoints(), &m_flow->bodyPoints()}) {
    Overlay o;
    o.shape = Overlay::Shape::Point;
    o.camera = cam;
    o.label = set == &m_flow->contactPoints() ? "flow_contact" : "flow_body";
    o.colour = set == &m_flow->contactPoints() ? Rgba{255, 140, 0, 255} : Rgba{60, 200, 90, 255};
    for (const cv::Point2f& q : *set) {
      o.points.push_back({q.x, q.y});
    }
    s.overlays.push_back(std::move(o));
  }
}

std::optional<double> CompressTask::visionAt(double t_s) const {
  if (m_vision.empty()) {
    return std::nullopt;
  }
  if (m_vision.size() == 1) {
    return m_vision.front().second;
  }
  auto hi = std::lower_bound(m_vision.begin(), m_vision.end(), t_s,
                             [](const auto& e, double t) { return e.first < t; });
  if (hi == m_vision.begin()) {
    ++hi;
  } else if (hi == m_vision.end()) {
    --hi;
  }
  const auto lo = hi - 1;
  const double span = hi->first - lo->first;
  if (!(span > 0.0)) {
    return hi->second;
  }
  return lo->second + (hi->second - lo->second) * (t_s - lo->first) / span;
}

// The contact instant: a change point on the raw samples of the detection tick and the one before,
// between "the baseline" and "a jump c plus a ramp s (t - t_k)" (least squares over k).
void CompressTask::refineContact(const TaskContext& ctx, const std::vector<ForceSample>& w) {
  const std::size_t n = w.size();
  std::size_t best_k = n - 1;
  double best = std::numeric_limits<double>::infinity();
  std::vector<double> f(n), t(n);
  for (std::size_t i = 0; i < n; ++i) {
    f[i] = w[i].force_uN - m_baseline_uN;
    t[i] = toSeconds(w[i].t - m_start);
  }
  std::vector<double> pre(n + 1, 0.0);  // sum of f^2 before k
  for (std::size_t i = 0; i < n; ++i) {
    pre[i + 1] = pre[i] + f[i] * f[i];
  }
  for (std::size_t k = 1; k + 1 < n; ++k) {
    // f = c + s tau on [k, n), tau = t - t_k.
    double S1 = 0, St = 0, Stt = 0, Sf = 0, Stf = 0, Sff = 0;
    for (std::size_t i = k; i < n; ++i) {
      const double tau = t[i] - t[k];
      S1 += 1;
      St += tau;
      Stt += tau * tau;
      Sf += f[i];
      Stf += tau * f[i];
      Sff += f[i] * f[i];
    }
    const double det = S1 * Stt - St * St;
    double sse = Sff;
    if (det > 0) {
      const double c = (Stt * Sf - St * Stf) / det;
      const double s = (S1 * Stf - St * Sf) / det;
      sse = Sff - c * Sf - s * Stf;
    }
    const double total = pre[k] + sse;
    if (total < best) {
      best = total;
      best_k = k;
    }
  }
  // Between the last baseline sample and the first loaded one.
  const Timestamp tc =
      best_k > 0 ? w[best_k - 1].t + (w[best_k].t - w[best_k - 1].t) / 2 : w[best_k].t;
  m_contact_t_s = toSeconds(tc - m_start);
  m_contact_travel_um = travelAt(ctx, tc).value_or(m_contact_travel_um);
  m_contact_play_um = playOffsetAt(ctx, tc);
}

TaskStep CompressTask::step(const TaskContext& ctx) {
  TaskStep s;
  if (m_phase == Phase::Done) {
    s.phase = m_cancelled ? TaskPhase::Cancelled : TaskPhase::Succeeded;
    s.progress = 1.0;
    return s;
  }
  if (m_phase == Phase::Align) {
    if (m_cancel) {
      m_cancelled = true;  // nothing pressed yet: end where it is
      m_phase = Phase::Done;
      s.phase = TaskPhase::Cancelled;
      s.message = "compress: cancelled while aligning";
      s.commands.push_back({m_config.stage, StageCommand::Kind::Halt, {}});
      return s;
    }
    AlignStep a = m_align->step(ctx);
    s.commands = std::move(a.commands);
    s.overlays = std::move(a.overlays);
    s.message = a.message;
    s.progress = 0.0;
    if (a.state == AlignStep::State::Failed) {
      return fail(s, a.message);
    }
    if (a.state == AlignStep::State::Running) {
      return s;
    }
    const EmbryoAlignResult& r = *m_align->result();
    m_result["alignment"] = r.json();
    m_config.toward_um = r.centre_um;
    m_align_jacobian = r.top_jacobian;
    s.events.push_back({"aligned", a.message, r.json()});
    auto far = prepare(ctx, r.position_um);
    if (!far) {
      return fail(s, far.error().message());
    }
    if (ctx.check_target) {
      if (Status st = ctx.check_target(m_config.stage, *far); !st) {
        return fail(s, "the compression's farthest point: " + st.message());
      }
    }
    beginPlay(ctx);
    return s;  // the play's strokes or the baseline begin at the next tick
  }
  if (m_phase == Phase::Play) {
    return stepPlay(ctx);
  }
  if (!m_play_reported) {
    // How the compression takes the play, once, as it begins.
    m_play_reported = true;
    nlohmann::json d = {{"source", m_play_source}, {"play_um", m_play_um}};
    if (!m_play_note.empty()) {
      d["note"] = m_play_note;
    }
    s.events.push_back(
        {"play", m_play_note.empty() ? "play model: " + m_play_source : m_play_note, d});
  }
  const double t_s = toSeconds(ctx.now - m_start);
  if (t_s > m_timeout_s) {
    return fail(s, "not done after " + formatNumber(std::round(m_timeout_s)) + " s");
  }
  auto pos = ctx.stages.latest(m_config.stage);
  if (!pos) {
    return fail(s, "stage '" + m_config.stage + "' cannot be read");
  }
  std::vector<double> d(pos->size());
  for (std::size_t i = 0; i < d.size() && i < m_start_um.size(); ++i) {
    d[i] = (*pos)[i] - m_start_um[i];
  }
  const double travel = dot(d, m_dir);
  updatePlay(ctx);

  static const std::vector<ForceSample> kNone;
  auto fit = ctx.forces.find(m_config.sensor);
  const std::vector<ForceSample>& samples = fit == ctx.forces.end() ? kNone : fit->second;
  if (!samples.empty()) {
    m_last_sample_t = samples.back().t;
  }
  const double age = m_last_sample_t ? toSeconds(ctx.now - *m_last_sample_t) : t_s + ctx.period_s;
  if (age > m_config.stale_s) {
    return fail(s, "force sensor '" + m_config.sensor + "' is stale: no sample for " +
                       formatNumber(std::round(age * 1000) / 1000) + " s (limit " +
                       formatNumber(m_config.stale_s) + " s)");
  }
  double mean = 0.0, t_mean = 0.0, peak = -std::numeric_limits<double>::infinity();
  for (const ForceSample& f : samples) {
    if (f.saturated) {
      return fail(s, "force sensor '" + m_config.sensor + "' saturated (reading " +
                         formatNumber(f.force_uN) + " uN at its range limit)");
    }
    mean += f.force_uN;
    t_mean += toSeconds(f.t - m_start);
    peak = std::max(peak, f.force_uN);
  }
  if (!samples.empty()) {
    mean /= static_cast<double>(samples.size());
    t_mean /= static_cast<double>(samples.size());
  }

  if (m_cancel && !m_cancelled &&
      (m_phase == Phase::Baseline || m_phase == Phase::Approach || m_phase == Phase::Compress)) {
    m_cancelled = true;
    if (m_recording && !m_reversal_row && !m_samples.empty()) {
      m_reversal_row = m_samples.size() - 1;
      if (m_online) {
        m_online->excludeRecent(m_config.derivative.half_window + 1);
      }
    }
    m_speed_now_um_s = -m_config.speed_um_s * ctx.velocity_scale;
    m_phase = Phase::Return;
  }

  // A row of the record (during and after the compression).
  auto record = [&]() {
    if (!m_recording) {
      return;
    }
    // Vision: the tracker starts on the first frame at contact (before it, the probe's window
    // would hold the chorion standing still while the probe comes: a changing appearance); the
    // deformation's origin at the contact instant is taken once two frames are tracked
    // (extrapolated back by their slope when the first came after it).
    trackVision(ctx, s);
    if (!m_vision_origin_um && m_vision.size() >= 2) {
      m_vision_origin_um = visionAt(m_contact_t_s);
    }
    CompressSample r;
    Timestamp at;
    if (samples.empty()) {
      r.held = true;
      r.t_s = m_samples.empty() ? t_s : m_samples.back().t_s + ctx.period_s;
      r.reading_uN = m_samples.empty() ? 0.0 : m_samples.back().reading_uN;
      at = m_start + fromSeconds(r.t_s);
    } else {
      r.t_s = t_mean;
      r.reading_uN = mean - m_baseline_uN;
      at = m_start + fromSeconds(t_mean);
      // The tick's averaging window straddles the contact instant: not fitted.
      if (toSeconds(samples.front().t - m_start) <= m_contact_t_s) {
        r.held = true;
      }
    }
    r.force_uN = r.reading_uN / m_cos;
    if (!samples.empty()) {
      m_peak_sample_uN = std::max(m_peak_sample_uN, (peak - m_baseline_uN) / m_cos);
    }
    r.x_motor_um = travelAt(ctx, at).value_or(travel) - m_contact_travel_um;
    r.x_encoder_um = r.x_motor_um + playOffsetAt(ctx, at) - m_contact_play_um;
    m_max_play_shift_um = std::max(m_max_play_shift_um, std::abs(r.x_encoder_um - r.x_motor_um));
    r.x_um = r.x_encoder_um;
    if (m_flow && m_vision_origin_um) {
      if (auto xv = visionAt(r.t_s)) {
        r.x_vision_um = *xv - *m_vision_origin_um;
        s.telemetry["x_vision_um"] = r.x_vision_um;
      }
    }
    r.loading = !m_reversal_row.has_value();
    m_max_force_uN = std::max(m_max_force_uN, r.force_uN);
    m_max_indentation_um = std::max(m_max_indentation_um, r.x_um);
    if (m_online) {
      // Rows within half_window + 1 after the reversal are not fitted live either (see the fit).
      const bool near_reversal =
          m_reversal_row &&
          m_samples.size() <
              *m_reversal_row + static_cast<std::size_t>(m_config.derivative.half_window + 2);
      if (!r.held) {
        (void)m_online->update(r.force_uN, r.x_um, !near_reversal);
      }
    }
    m_samples.push_back(r);
    m_row_speed_um_s.push_back(m_speed_now_um_s);
    if (m_online) {
      const est::MembraneParams p = m_online->params();
      const double model = r.x_um > 0.0 ? est::predictForce(p, r.x_um, m_speed_now_um_s, 0.0) : 0.0;
      // The live model's reconstruction of every row so far, with its parameters now.
      double live_sse = 0.0, live_sff = 0.0;
      for (std::size_t i = 0; i < m_samples.size(); ++i) {
        const CompressSample& q = m_samples[i];
        if (!q.held && q.x_um > 0.0) {
          const double e = q.force_uN - est::predictForce(p, q.x_um, m_row_speed_um_s[i], 0.0);
          live_sse += e * e;
          live_sff += q.force_uN * q.force_uN;
        }
      }
      s.telemetry["t_s"] = r.t_s;
      s.telemetry["force_uN"] = r.force_uN;
      s.telemetry["x_um"] = r.x_um;
      s.telemetry["model_uN"] = model;
      s.telemetry["limit_uN"] = m_config.max_force_uN;
      s.telemetry["speed_um_s"] = m_speed_now_um_s;
      const auto th = p.vector();
      const auto se = m_online->standardErrors();
      for (std::size_t j = 0; j < 4; ++j) {
        const std::string name = est::kMembraneParamNames[j];
        s.telemetry[name] = th(static_cast<Eigen::Index>(j));
        if (std::isfinite(se[j])) {
          s.telemetry["se_" + name] = se[j];
        }
      }
      if (live_sff > 0.0) {
        s.telemetry["fit_error_pct"] = 100.0 * std::sqrt(live_sse / live_sff);
      }
    }
    if (m_reversal_row && r.x_um <= 0.0) {
      if (++m_out_of_contact_rows > m_config.derivative.half_window) {
        m_recording = false;  // off the membrane, a window's worth of rows past it
      }
    } else {
      m_out_of_contact_rows = 0;
    }
  };

  // The free return (off the membrane by a margin) and the hold at the start: the end baseline.
  if ((m_phase == Phase::Return || m_phase == Phase::Settle || m_phase == Phase::Hold) &&
      m_reversal_row &&
      travel + playOffsetAt(ctx, ctx.now) - m_contact_play_um <
          m_contact_travel_um - std::max(1.0, 2.0 * m_config.speed_um_s * ctx.period_s)) {
    for (const ForceSample& f : samples) {
      m_post_sum += f.force_uN;
      m_post_t_sum += toSeconds(f.t - m_start);
      ++m_post_n;
    }
  }
  switch (m_phase) {
    case Phase::Baseline: {
      for (const ForceSample& f : samples) {
        m_baseline_raw.push_back(f.force_uN);
        m_baseline_t_s += toSeconds(f.t - m_start);
      }
      if (!samples.empty()) {
        m_baseline_means.push_back(mean);
      }
      s.message = "baseline";
      s.progress = 0.02 * std::min(1.0, t_s / m_config.baseline_s);
      if (t_s < m_config.baseline_s || m_baseline_means.size() < 5) {
        break;
      }
      auto stats = [](const std::vector<double>& v) {
        const double m = std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size());
        double ss = 0.0;
        for (double x : v) {
          ss += (x - m) * (x - m);
        }
        return std::pair{
            m, std::sqrt(ss / static_cast<double>(std::max<std::size_t>(1, v.size() - 1)))};
      };
      const auto [m_raw, s_raw] = stats(m_baseline_raw);
      const auto [m_means, s_means] = stats(m_baseline_means);
      (void)m_means;
      m_baseline_uN = m_raw;
      m_baseline_t_s /= static_cast<double>(m_baseline_raw.size());
      m_sigma_raw_uN = s_raw;
      const double per_tick =
          static_cast<double>(m_baseline_raw.size()) / static_cast<double>(m_baseline_means.size());
      // A tick mean's spread: measured, but not below what the raw spread implies (a short
      // baseline under-estimates it about as often as not).
      m_sigma_mean_uN = std::max(s_means, s_raw / std::sqrt(per_tick));
      m_threshold_uN = std::max(m_config.contact_sigma * m_sigma_mean_uN, 1e-9);
      m_phase = Phase::Approach;
      s.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, velocity(1.0, ctx)});
      s.message = "approach";
      break;
    }
    case Phase::Approach: {
      if (!samples.empty() && mean - m_baseline_uN > m_threshold_uN) {
        std::vector<ForceSample> w = m_prev_tick;
        w.insert(w.end(), samples.begin(), samples.end());
        m_contact_travel_um = travel;
        m_contact_t_s = t_mean;
        m_contact_play_um = playOffsetAt(ctx, ctx.now);
        if (w.size() >= 3) {
          refineContact(ctx, w);
        }
        m_recording = true;
        m_phase = Phase::Compress;
        m_speed_now_um_s = m_config.speed_um_s * ctx.velocity_scale;
        record();
        s.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, velocity(1.0, ctx)});
        s.message = "contact at " + formatNumber(std::round(m_contact_travel_um * 100) / 100) +
                    " um of travel";
        s.progress = 0.1;
        break;
      }
      if (travel > m_config.max_approach_um) {
        return fail(
            s, "no contact within max_approach_um=" + formatNumber(m_config.max_approach_um) +
                   " um of travel (the force stayed within " +
                   formatNumber(std::round(m_threshold_uN * 1000) / 1000) + " uN of the baseline)");
      }
      s.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, velocity(1.0, ctx)});
      s.message = "approach: " + formatNumber(std::round(travel)) + " um";
      s.progress = 0.1 * std::clamp(travel / m_config.max_approach_um, 0.0, 1.0);
      break;
    }
    case Phase::Compress: {
      record();
      const double x = m_samples.empty() ? 0.0 : m_samples.back().x_um;
      // The limit is on the force along the motion (baseline subtracted), as the record's. Off
      // force-safe control, the first sample at the limit reverses; with it, the speed shaping
      // reverses before, and a sample is only a backstop when it stands 4 sigma of the sensor's
      // noise past the limit (the estimate was wrong: the noise alone crosses the limit).
      const double backstop = m_config.force_safe ? 4.0 * m_sigma_raw_uN / m_cos : 0.0;
      const bool force_reached =
          !samples.empty() && (peak - m_baseline_uN) / m_cos >= m_config.max_force_uN + backstop;
      const double set_speed = m_config.speed_um_s * ctx.velocity_scale;
      double speed = set_speed;
      bool shaped_out = false;
      if (m_config.force_safe && !samples.empty()) {
        // Once shaping began the speed never rises again: a rise would add b dv at once, which
        // the prediction leaves out (slowing down only lowers the force by b dv).
        const double safe = m_shaped_ticks > 0
                                ? std::min(safeSpeed(ctx, samples, x), m_speed_now_um_s)
                                : safeSpeed(ctx, samples, x);
        if (safe < speed) {
          speed = safe;
          ++m_shaped_ticks;
          m_min_shaped_um_s = m_shaped_ticks == 1 ? speed : std::min(m_min_shaped_um_s, speed);
        }
        shaped_out = speed < m_config.force_safe_min_fraction * m_config.speed_um_s;
      }
      if (force_reached || shaped_out || x >= m_config.max_indentation_um) {
        m_reversal_row = m_samples.size() - 1;
        if (m_online) {
          m_online->excludeRecent(m_config.derivative.half_window + 1);
        }
        m_phase = Phase::Return;
        s.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, velocity(-1.0, ctx)});
        m_speed_now_um_s = -set_speed;
        const char* why = force_reached ? "max_force"
                          : shaped_out  ? "force_safe"
                                        : "max_indentation";
        s.message = std::string("reversing: ") + (force_reached ? "max force reached"
                                                  : shaped_out
                                                      ? "the force limit is one control period away"
                                                      : "max indentation reached");
        s.progress = 0.5;
        m_result["stopped_by"] = why;
        break;
      }
      m_speed_now_um_s = speed;
      s.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, velocityAt(speed)});
      const auto p = m_online ? m_online->params() : est::MembraneParams{};
      s.message = "compressing: " + formatNumber(std::round(m_samples.back().force_uN)) +
                  " uN at " + formatNumber(std::round(x * 10) / 10) + " um (live k1 " +
                  formatNumber(std::round(p.k1_uN_per_um * 100) / 100) + " uN/um)";
      s.progress = 0.1 + 0.4 * std::clamp(std::max(peak / m_config.max_force_uN,
                                                   x / m_config.max_indentation_um),
                                          0.0, 1.0);
      break;
    }
    case Phase::Return: {
      record();
      const double step_um = m_config.speed_um_s * ctx.period_s;
      if (travel <= step_um) {
        m_phase = Phase::Settle;
        s.commands.push_back({m_config.stage, StageCommand::Kind::MoveAbsolute, m_start_um});
        s.message = "back at the start";
      } else {
        s.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, velocity(-1.0, ctx)});
        s.message = std::string(m_cancelled ? "cancelled: " : "") +
                    "returning: " + formatNumber(std::round(travel)) + " um to go";
      }
      const double from =
          std::max(travel, std::max(m_contact_travel_um + m_max_indentation_um, 1.0));
      s.progress = 0.5 + 0.45 * std::clamp(1.0 - travel / from, 0.0, 1.0);
      break;
    }
    case Phase::Settle: {
      record();
      double err = 0.0;
      for (std::size_t i = 0; i < pos->size() && i < m_start_um.size(); ++i) {
        err = std::max(err, std::abs((*pos)[i] - m_start_um[i]));
      }
      s.progress = 0.95;
      if (err > m_config.return_tolerance_um) {
        s.message = "settling at the start";
        break;
      }
      if (m_cancelled) {
        return finish(s, ctx);
      }
      m_phase = Phase::Hold;
      m_hold_start_s = t_s;
      s.message = "end baseline";
      break;
    }
    case Phase::Hold: {
      s.progress = 0.97;
      s.message = "end baseline";
      if (t_s - m_hold_start_s < m_config.baseline_s) {
        break;
      }
      return finish(s, ctx);
    }
    case Phase::Align:  // handled above
    case Phase::Play:
    case Phase::Done:
      break;
  }
  m_prev_tick = samples;
  return s;
}

TaskStep CompressTask::finish(TaskStep s, const TaskContext& ctx) {
  m_phase = Phase::Done;
  m_result["samples"] = m_samples.size();
  m_result["max_force_uN"] = m_max_force_uN;
  m_result["max_indentation_um"] = m_max_indentation_um;
  m_result["contact_travel_um"] = m_contact_travel_um;
  m_result["contact_time_s"] = m_contact_t_s;
  m_result["baseline_uN"] = m_baseline_uN;
  m_result["baseline_sigma_uN"] = m_sigma_raw_uN;
  m_result["tick_sigma_uN"] = m_sigma_mean_uN;
  m_result["threshold_uN"] = m_threshold_uN;
  m_result["force_axis_cosine"] = m_cos;
  m_result["direction"] = m_dir;
  m_result["start_um"] = m_start_um;
  m_result["speed_um_s"] = m_config.speed_um_s;
  m_result["start_t_s"] = toSeconds(m_start);
  m_result["time_s"] = toSeconds(ctx.now - m_start);
  if (m_cancelled) {
    s.phase = TaskPhase::Cancelled;
    s.progress = 1.0;
    s.message = "cancelled: returned to the start";
    m_result["cancelled"] = true;
    return s;
  }
  if (!m_recording && m_samples.empty()) {
    return fail(s, "nothing recorded");
  }
  // Drift: the sensor's offset moves between the two baselines (linearly, assumed); correct the
  // rows for it. Without an end baseline (a contact at the start point) the rows keep the first.
  double drift = 0.0;
  if (m_post_n >= std::max<std::size_t>(10, m_baseline_raw.size() / 4)) {
    const double post = m_post_sum / static_cast<double>(m_post_n);
    const double t_post = m_post_t_sum / static_cast<double>(m_post_n);
    if (t_post > m_baseline_t_s) {
      drift = (post - m_baseline_uN) / (t_post - m_baseline_t_s);
    }
    m_result["end_baseline_uN"] = post;
  }
  m_result["drift_uN_per_s"] = drift;
  m_max_force_uN = 0.0;
  for (CompressSample& r : m_samples) {
    if (!r.held) {
      r.reading_uN -= drift * (r.t_s - m_baseline_t_s);
      r.force_uN = r.reading_uN / m_cos;
    }
    m_max_force_uN = std::max(m_max_force_uN, r.force_uN);
  }
  m_result["max_force_uN"] = m_max_force_uN;
  // The deformation the fit uses: vision when asked for and tracked over every row.
  std::string used = "encoders";
  if (!m_config.vision_camera.empty()) {
    // From the whole history now (the rows' live values lagged the newest frame).
    const double last_t = m_vision.empty() ? -1.0 : m_vision.back().first;
    const auto origin = m_vision.size() >= 2 ? visionAt(m_contact_t_s) : std::nullopt;
    for (CompressSample& r : m_samples) {
      r.x_vision_um = origin && r.t_s <= last_t + ctx.period_s
                          ? *visionAt(r.t_s) - *origin
                          : std::numeric_limits<double>::quiet_NaN();
    }
    double se = 0.0;
    std::size_t nv = 0;
    bool all = origin.has_value() && !m_samples.empty();
    for (const CompressSample& r : m_samples) {
      if (std::isfinite(r.x_vision_um)) {
        se += (r.x_vision_um - r.x_encoder_um) * (r.x_vision_um - r.x_encoder_um);
        ++nv;
      } else if (r.x_encoder_um > 0.0) {
        all = false;  // a row in contact (by the encoders) the tracker did not reach
      }
    }
    m_result["vision_rows"] = nv;
    m_result["vision_vs_encoders_rms_um"] =
        nv > 0 ? nlohmann::json(std::sqrt(se / static_cast<double>(nv))) : nlohmann::json();
    m_result["vision_um_per_px"] = m_um_per_px;
    if (!m_vision_error.empty()) {
      m_result["vision_error"] = m_vision_error;
    }
    if (m_config.deformation == "vision" && all) {
      used = "vision";
      m_max_indentation_um = 0.0;
      for (CompressSample& r : m_samples) {
        // Past the tracker's end (it was lost off the membrane): out of contact by the encoders.
        r.x_um = std::isfinite(r.x_vision_um) ? r.x_vision_um : r.x_encoder_um;
        m_max_indentation_um = std::max(m_max_indentation_um, r.x_um);
      }
      m_result["max_indentation_um"] = m_max_indentation_um;
    }
  }
  m_result["deformation_used"] = used;
  m_result["play_source"] = m_play_source;
  m_result["play_learnt"] = m_play_learnt;
  if (!m_play_note.empty()) {
    m_result["play_note"] = m_play_note;
  }
  m_result["play_um"] = m_play_um;
  m_result["play_shift_um"] = m_max_play_shift_um;
  const std::size_t n = m_samples.size();
  std::vector<double> f(n), x(n);
  std::vector<bool> use(n);
  const auto guard = static_cast<std::size_t>(m_config.derivative.half_window + 1);
  for (std::size_t i = 0; i < n; ++i) {
    f[i] = m_samples[i].force_uN;
    x[i] = m_samples[i].x_um;
    const bool near_reversal =
        m_reversal_row && (i + guard > *m_reversal_row && i < *m_reversal_row + guard + 1);
    use[i] = !m_samples[i].held && x[i] > 0.0 && !near_reversal;
  }
  est::MembraneFitOptions o;
  o.derivative = m_config.derivative;
  est::CycleSeries cycle;
  cycle.rate_hz = 1.0 / ctx.period_s;
  cycle.force_uN = f;
  cycle.x_um = x;
  cycle.fit = use;
  for (std::size_t i = 0; i < n; ++i) {
    cycle.t_s.push_back(m_samples[i].t_s - m_contact_t_s);
    cycle.loading.push_back(m_samples[i].loading);
    cycle.scored.push_back(!m_samples[i].held && x[i] > 0.0);
  }
  m_cycle = cycle;
  auto vfit = est::fitMembraneVariant(cycle, m_variant, o);
  if (!vfit) {
    return fail(s, "fit (" + m_config.variant + "): " + vfit.error().message());
  }
  const est::MembraneFit* fit = &vfit->fit;
  for (std::size_t i = 0; i < n; ++i) {
    m_samples[i].used = use[i];
    m_samples[i].predicted_uN = vfit->predicted_uN[i];
  }
  const auto th = vfit->params.vector();
  const std::array<const char*, 4> keys = {"m_uN_s2_per_um", "b_uN_s_per_um", "k1_uN_per_um",
                                           "k2_uN_per_um3"};
  nlohmann::json params = nlohmann::json::object(), se = nlohmann::json::object(),
                 observable = nlohmann::json::object();
  for (std::size_t j = 0; j < 4; ++j) {
    params[keys[j]] = orNull(th(static_cast<Eigen::Index>(j)), vfit->observable[j]);
    se[keys[j]] = orNull(vfit->se[j], vfit->observable[j]);
    observable[keys[j]] = vfit->observable[j];
  }
  m_result["variant"] = m_config.variant;
  m_result["params"] = params;
  m_result["se"] = se;
  m_result["observable"] = observable;
  m_result["notes"] = vfit->notes;
  m_result["fit_samples"] = vfit->fit_samples;
  m_result["force_rms_uN"] = fit->residual_rms_uN;
  m_result["measured_rms_uN"] = fit->force_rms_uN;
  m_result["reconstruction_rms_uN"] = vfit->residual_rms_uN;
  m_result["force_error_pct"] = orNull(vfit->force_error_pct, true);
  m_result["condition"] = fit->condition;
  m_result["position_noise_um"] = fit->position_noise_um;
  if (m_variant == est::MembraneVariant::Offset) {
    m_result["offset_um"] = vfit->offset_um;
    m_result["offset_rate_per_s"] = vfit->offset_rate_per_s;
  }
  if (o.relaxation_aware) {
    m_result["set_fraction"] = vfit->set_fraction;
    m_result["relax_k_uN_per_um"] = vfit->relax_k_uN_per_um;
    m_result["relax_tau_s"] = vfit->relax_tau_s;
    m_result["onset_uN"] = vfit->onset_uN;
    m_result["vibration_hz"] = vfit->vibration_hz;
    m_result["vibration_uN"] = vfit->vibration_uN;
  }
  m_result["force_safe"] = m_config.force_safe;
  m_result["max_force_limit_uN"] = m_config.max_force_uN;
  m_result["peak_sample_uN"] = m_peak_sample_uN;
  m_result["limit_overshoot_measured_uN"] = std::max(0.0, m_peak_sample_uN - m_config.max_force_uN);
  m_result["shaped_ticks"] = m_shaped_ticks;
  if (m_online) {
    const auto p = m_online->params();
    m_result["online"] = {{"m_uN_s2_per_um", p.m_uN_s2_per_um},
                          {"b_uN_s_per_um", p.b_uN_s_per_um},
                          {"k1_uN_per_um", p.k1_uN_per_um},
                          {"k2_uN_per_um3", p.k2_uN_per_um3},
                          {"updates", m_online->updates()}};
  }
  m_fit = *fit;
  m_variant_fit = std::move(*vfit);
  s.phase = TaskPhase::Succeeded;
  s.progress = 1.0;
  s.message = "compressed to " + formatNumber(std::round(m_max_force_uN)) +
              " uN, k1 = " + formatNumber(std::round(th(2) * 1000) / 1000) + " uN/um";
  return s;
}

bool CompressTask::stop(const TaskContext& ctx, StopReason why) {
  (void)ctx;
  if (why != StopReason::Cancelled || m_phase == Phase::Done) {
    return false;
  }
  m_cancel = true;  // the next step turns back (or keeps returning)
  return true;
}

nlohmann::json CompressTask::result() const {
  return m_result;
}

}  // namespace umanip
