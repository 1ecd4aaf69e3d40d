// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/PushTask.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include <Eigen/LU>
#include <opencv2/imgproc.hpp>

#include "core/planning/Geometry.h"
#include "core/tasks/ImageStageMap.h"

namespace umanip {

namespace {

/// A push's end is reached this close along its line.
constexpr double kPushEndUm = 0.05;
/// A push's sphere counts as in contact when seen this far along (at most half the push), the
/// probe's encoders no more than kContactSlackUm behind the contact point.
constexpr double kContactProgressUm = 0.6;
constexpr double kContactSlackUm = 2.5;
/// The in-contact reading's bias (see m_contact_bias_um) is held within this (um).
constexpr double kMaxContactBiasUm = 1.5;

bool finite(const PointPx& p) {
  return std::isfinite(p.u_px) && std::isfinite(p.v_px);
}

std::string fmt(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

}  // namespace

Expected<std::shared_ptr<PushTask>> PushTask::create(PushTaskConfig config) {
  if (!finite(config.sphere_px) || !finite(config.target_px)) {
    return makeError(ErrorCode::InvalidArgument, "push task: sphere_px or target_px not finite");
  }
  const std::pair<const char*, double> positive[] = {
      {"search_radius_px", config.search_radius_px},
      {"sphere_diameter_um", config.sphere_diameter_um},
      {"travel_v_um_s", config.travel_v_um_s},
      {"push_v_um_s", config.push_v_um_s},
      {"overrun_v_um_s", config.overrun_v_um_s},
      {"long_push_v_um_s", config.long_push_v_um_s},
      {"gain_per_s", config.gain_per_s},
      {"push_gain_per_s", config.push_gain_per_s},
      {"waypoint_tolerance_um", config.waypoint_tolerance_um},
      {"pass_tolerance_um", config.pass_tolerance_um},
      {"backoff_um", config.backoff_um},
      {"force_limit_uN", config.force_limit_uN},
      {"tolerance_um", config.tolerance_um},
      {"timeout_s", config.timeout_s},
      {"brake_um_s2", config.brake_um_s2}};
  for (const auto& [name, v] :
       {std::pair<const char*, double>{"push_overrun_um", config.push_overrun_um},
        {"steer_gain", config.steer_gain},
        {"final_leg_um", config.final_leg_um},
        {"settle_s", config.settle_s}}) {
    if (!std::isfinite(v) || v < 0.0) {
      return makeError(ErrorCode::InvalidArgument, std::string("push task: ") + name + "=" +
                                                       fmt(v) + " must be finite and >= 0");
    }
  }
  if (!std::isfinite(config.line_tolerance_um) || config.line_tolerance_um < 0.0) {
    return makeError(ErrorCode::InvalidArgument,
                     "push task: line_tolerance_um=" + fmt(config.line_tolerance_um) +
                         " must be finite and >= 0");
  }
  for (const auto& [name, v] : positive) {
    if (!std::isfinite(v) || v <= 0.0) {
      return makeError(ErrorCode::InvalidArgument, std::string("push task: ") + name + "=" +
                                                       fmt(v) + " must be finite and > 0");
    }
  }
  if (!std::isfinite(config.lift_um) || config.lift_um < 0.0 || config.max_pushes < 1 ||
      (config.push_z_um && !std::isfinite(*config.push_z_um))) {
    return makeError(ErrorCode::InvalidArgument,
                     "push task: lift_um must be >= 0, max_pushes >= 1, push_z_um finite");
  }
  config.planner.sphere_radius_um = config.sphere_diameter_um / 2.0;
  if (Status s = plan::validateConfig(config.planner); !s) {
    return s.withContext("push task");
  }
  return std::shared_ptr<PushTask>(new PushTask(std::move(config)));
}

Eigen::Vector2d PushTask::toStage(const PointPx& p) const {
  return m_map->toStage(p);
}

PointPx PushTask::toImage(const Eigen::Vector2d& xy_um) const {
  return m_map ? m_map->toImage(xy_um) : m_config.sphere_px;
}

std::optional<PointPx> PushTask::detectNear(const TaskContext& ctx, const PointPx& near) const {
  auto it = ctx.frames.find(m_config.camera);
  if (it == ctx.frames.end() || !it->second) {
    return std::nullopt;
  }
  const cv::Mat& img = it->second->image;
  const double r = m_config.detector.expected_radius_px;
  const int half = static_cast<int>(std::ceil(2.0 * r + m_config.search_radius_px));
  cv::Rect roi(static_cast<int>(std::lround(near.u_px)) - half,
               static_cast<int>(std::lround(near.v_px)) - half, 2 * half, 2 * half);
  roi &= cv::Rect(0, 0, img.cols, img.rows);
  if (roi.area() <= 0) {
    return std::nullopt;
  }
  auto d = vision::detectSpheres(img, m_config.detector, roi);
  if (!d) {
    return std::nullopt;
  }
  // Never farther than 3/4 of a diameter: every other sphere's centre is at least a diameter
  // from the pushed one, so a neighbour is never taken for it (at 1x, 40 px is 155 um).
  std::optional<PointPx> best;
  double best_d = std::min(m_config.search_radius_px, 1.5 * r);
  for (const vision::Sphere& s : d->spheres) {
    const double dist = std::hypot(s.u_px - near.u_px, s.v_px - near.v_px);
    if (dist <= best_d) {
      best_d = dist;
      best = PointPx{s.u_px, s.v_px};
    }
  }
  return best;
}

Eigen::Vector2d PushTask::backoffPoint(const Eigen::Vector2d& from, const Eigen::Vector2d& dir,
                                       double free_um) const {
  // As far as backoff_um if that is clear of the other spheres (the planner checked the push line
  // back to the approach point only), else as far back as the probe came along the line.
  std::vector<plan::Disk> disks;
  for (const Eigen::Vector2d& o : m_others_um) {
    disks.push_back({o, m_config.planner.probe_radius_um + m_config.planner.sphere_radius_um +
                            m_config.planner.clearance_um});
  }
  const Eigen::Vector2d back = from - m_config.backoff_um * dir;
  if (plan::segmentClear(from, back, disks)) {
    return back;
  }
  return from - std::min(m_config.backoff_um, std::max(free_um, 0.0)) * dir;
}

std::optional<PointPx> PushTask::findAlongLeg(const TaskContext& ctx,
                                              const Eigen::Vector2d& expected_um) const {
  auto it = ctx.frames.find(m_config.camera);
  if (it == ctx.frames.end() || !it->second) {
    return std::nullopt;
  }
  auto all = vision::detectSpheres(it->second->image, m_config.detector);
  if (!all) {
    return std::nullopt;
  }
  const double d = m_config.sphere_diameter_um;
  std::optional<PointPx> best;
  double best_d = 1.5 * d;
  for (const vision::Sphere& s : all->spheres) {
    const Eigen::Vector2d xy = toStage({s.u_px, s.v_px});
    bool other = false;
    for (const Eigen::Vector2d& o : m_others_um) {
      other = other || (xy - o).norm() < 0.5 * d;
    }
    const double dist = plan::pointSegmentDistance(xy, m_leg_from_um, expected_um);
    if (!other && dist < best_d) {
      best_d = dist;
      best = PointPx{s.u_px, s.v_px};
    }
  }
  return best;
}

std::optional<PointPx> PushTask::fitNear(const TaskContext& ctx, const PointPx& near) const {
  auto it = ctx.frames.find(m_config.camera);
  if (it == ctx.frames.end() || !it->second || it->second->image.type() != CV_8UC1) {
    return std::nullopt;
  }
  const cv::Mat& img = it->second->image;
  const double r = m_config.detector.expected_radius_px;
  const int half = static_cast<int>(std::ceil(2.0 * r + 4.0));
  cv::Rect roi(static_cast<int>(std::lround(near.u_px)) - half,
               static_cast<int>(std::lround(near.v_px)) - half, 2 * half + 1, 2 * half + 1);
  if ((roi & cv::Rect(0, 0, img.cols, img.rows)) != roi || r < 2.0) {
    return std::nullopt;
  }
  cv::Mat smoothed;
  const double sigma = m_config.detector.smoothing_sigma_px;
  if (sigma > 0.0) {
    cv::GaussianBlur(img(roi), smoothed, cv::Size(5, 5), sigma);
  } else {
    smoothed = img(roi).clone();
  }
  auto c = vision::refineSphere(smoothed, near.u_px - roi.x, near.v_px - roi.y, r);
  // A circle of the sphere's size, fitted well, near where it was looked for.
  if (!c || std::abs(c->radius_px - r) > 0.15 * r + 0.3 || c->fit_rms_px > 0.5 ||
      std::hypot(c->u_px + roi.x - near.u_px, c->v_px + roi.y - near.v_px) > 0.5 * r) {
    return std::nullopt;
  }
  return PointPx{c->u_px + roi.x, c->v_px + roi.y};
}

double PushTask::approachSpeed(double d_um, double cap_um_s, double gain_per_s) const {
  const double d = std::max(d_um, 0.0);
  return std::min({cap_um_s, std::sqrt(2.0 * m_config.brake_um_s2 * d), gain_per_s * d});
}

bool PushTask::checkPushLine(const TaskContext& ctx, const Eigen::Vector3d& p, TaskStep& out) {
  auto it = ctx.frames.find(m_config.camera);
  if (it == ctx.frames.end() || !it->second || it->second->sequence == m_line_frame) {
    return false;
  }
  m_line_frame = it->second->sequence;
  // Where the probe's contact puts the sphere on the line; before contact there is nothing to see.
  const double contact = m_config.planner.probe_radius_um + m_config.planner.sphere_radius_um;
  const double along = (p.head<2>() - m_leg_from_um).dot(m_leg_dir) + contact;
  if (along < 0.0) {
    return false;
  }
  const Eigen::Vector2d predicted = m_leg_from_um + along * m_leg_dir;
  const PointPx guess = toImage(predicted);
  auto seen = detectNear(ctx, guess);
  if (!seen) {
    // In contact, the sphere's outline merges with the probe's and the detector rejects the pair
    // as a cluster: the circle is fitted to the sphere's own edge alone, starting where the line
    // puts it (the rays that run into the probe are the fit's outliers).
    seen = fitNear(ctx, guess);
  }
  if (!seen) {
    return false;  // hidden this frame: the next frame may show it
  }
  const Eigen::Vector2d xy = toStage(*seen);
  const Eigen::Vector2d d = xy - m_leg_from_um;
  const Eigen::Vector2d normal(-m_leg_dir.y(), m_leg_dir.x());
  const double signed_lateral = d.dot(normal);
  const double lateral = std::abs(signed_lateral);
  out.telemetry["line_offset_um"] = lateral;
  if (m_config.line_tolerance_um > 0.0 && lateral > m_config.line_tolerance_um) {
    // Off the line: back off from here and measure; the next leg is planned from where it is.
    m_waypoints.clear();
    m_push_beyond_um.reset();
    const Eigen::Vector2d back = backoffPoint(p.head<2>(), m_leg_dir, along);
    m_waypoints.push_back({{back.x(), back.y(), m_z_push_um}, m_config.travel_v_um_s, false, true});
    m_expected_um = xy;
    m_leg_off_line = true;
    ++m_line_corrections;
    out.events.push_back({"push_off_line",
                          "the sphere left the push line by " + fmt(lateral) + " um: backing off",
                          {{"offset_um", lateral}, {"push", m_pushes}}});
    return true;
  }
  if (m_waypoints.empty() || !m_waypoints.front().pushing) {
    return false;
  }
  // The sphere's progress along the line: once it has moved (well past the detector's and the
  // edge fit's error), it moves with the probe and the image says where to stop.
  // Less the in-contact reading's bias, learnt from this sphere's earlier pushes.
  const double progress = d.dot(m_leg_dir) - m_contact_bias_um;
  // Contact: the sphere seen to have moved, with the probe (its encoders) no farther behind the
  // contact point than their error (backlash, drift). The image alone is not enough: the edge fit
  // of a sphere a few um ahead of the probe blends their outlines (it read the sphere 0.6 um ahead
  // of where it lay, 8 um before contact). The force sensor is no help: it senses along the probe's
  // axis, and a push across that axis presses it with nothing.
  const double goal = (m_leg_to_um - m_leg_from_um).dot(m_leg_dir);
  const double probe_ahead = (p.head<2>() - m_leg_from_um).dot(m_leg_dir) + contact;
  m_leg_contact = m_leg_contact || (probe_ahead > -kContactSlackUm &&
                                    progress > std::min(kContactProgressUm, 0.5 * goal));
  if (!m_leg_contact) {
    return false;
  }
  // The probe's advance since the frame's exposure, from its encoders (one direction of travel:
  // the play and the drift stand still over that time), carries the sphere's progress to now.
  double advanced = 0.0;
  if (auto pe = ctx.stages.positionAt(m_config.stage, it->second->timestamp);
      pe && pe->size() >= 2) {
    advanced = (p.head<2>() - (Eigen::Vector2d((*pe)[0], (*pe)[1]) + m_play_now)).dot(m_leg_dir);
  }
  const double remaining = goal - (progress + advanced);
  const Eigen::Vector2d origin = m_leg_from_um - contact * m_leg_dir;
  const double a_now = (p.head<2>() - origin).dot(m_leg_dir);
  const double a_end = std::clamp(a_now + remaining, a_now, m_leg_end_max);
  // The lateral aim turns the sphere back onto the line (see steer_gain).
  const double aim = m_config.steer_gain > 0.0 ? (1.0 + m_config.steer_gain) * signed_lateral : 0.0;
  Waypoint& w = m_waypoints.front();
  const Eigen::Vector2d end = origin + a_end * m_leg_dir + aim * normal;
  w.p_um.x() = end.x();
  w.p_um.y() = end.y();
  m_image_stops += w.image_set ? 0 : 1;
  w.image_set = true;
  out.telemetry["push_remaining_um"] = remaining;
  return false;
}

Status PushTask::queueNextLeg(const Eigen::Vector2d& probe_xy_um) {
  std::vector<Eigen::Vector2d> spheres = m_others_um;
  spheres.push_back(m_sphere_um);
  const int idx = static_cast<int>(spheres.size()) - 1;
  auto p = plan::planPush(m_config.planner, spheres, idx, m_target_um, probe_xy_um);
  if (!p) {
    return p.error().withContext("push task: planning push " + std::to_string(m_pushes + 1));
  }
  if (p->legs.empty()) {
    return makeError(ErrorCode::Internal, "push task: the planner returned no leg");
  }
  plan::PushLeg leg = p->legs.front();
  m_legs_planned = static_cast<int>(p->legs.size());
  // A long last leg stops final_leg_um short of the target: the sphere drifts across a long push
  // (0.5 % of it, from the probe's lateral error), and the last few um are then pushed along a
  // line from where the sphere is seen free, not corrected sideways afterwards.
  const double leg_um = (leg.sphere_to_um - leg.sphere_from_um).norm();
  bool last = p->legs.size() == 1;
  if (last && m_config.final_leg_um > 0.0 && leg_um > 2.0 * m_config.final_leg_um) {
    leg.sphere_to_um -= m_config.final_leg_um * leg.direction;
    leg.probe_end_um -= m_config.final_leg_um * leg.direction;
    last = false;
  }
  // Only the push that ends at the target needs the careful speed: the others are measured again.
  const double push_v =
      last ? m_config.push_v_um_s : std::max(m_config.push_v_um_s, m_config.long_push_v_um_s);
  const double z = m_z_push_um;
  for (std::size_t i = 1; i < leg.probe_path.points_um.size(); ++i) {
    const Eigen::Vector2d& w = leg.probe_path.points_um[i];
    const bool corner = i + 1 < leg.probe_path.points_um.size();  // the last: the approach point
    m_waypoints.push_back({{w.x(), w.y(), z}, m_config.travel_v_um_s, false, corner});
  }
  // The probe may go past the planned end while the image says the sphere is short (see
  // push_overrun_um); once it sees the sphere move the image sets the end.
  // A push that did not move the sphere at all went that much short (the probe's error against
  // its encoders): the next one may go on by as much more.
  const double overrun =
      std::min(m_config.push_overrun_um, (leg.sphere_to_um - leg.sphere_from_um).norm()) +
      m_extra_overrun_um;
  const Eigen::Vector2d far_end = leg.probe_end_um + overrun * leg.direction;
  m_waypoints.push_back({{leg.probe_end_um.x(), leg.probe_end_um.y(), z}, push_v, true});
  m_push_beyond_um.reset();
  if (overrun > 0.0) {
    m_push_beyond_um = Eigen::Vector3d(far_end.x(), far_end.y(), z);
  }
  // Back off along the push line so the sphere is seen apart from the probe.
  const Eigen::Vector2d back =
      backoffPoint(leg.probe_end_um, leg.direction, (leg.probe_end_um - leg.approach_um).norm());
  m_waypoints.push_back({{back.x(), back.y(), z}, m_config.travel_v_um_s, false, true});
  m_expected_um = leg.sphere_to_um;
  m_leg_from_um = leg.sphere_from_um;
  m_leg_to_um = leg.sphere_to_um;
  m_leg_dir = leg.direction;
  m_leg_contact = false;
  m_leg_off_line = false;
  m_leg_end_max =
      (far_end -
       (leg.sphere_from_um -
        (m_config.planner.probe_radius_um + m_config.planner.sphere_radius_um) * leg.direction))
          .dot(leg.direction);
  m_probe_travel_um += leg.probe_path.length_um + (leg.probe_end_um - leg.approach_um).norm();
  std::ostringstream s;
  s << "push " << m_pushes + 1 << ": leg 1 of " << p->legs.size() << ", sphere to ("
    << leg.sphere_to_um.x() << ", " << leg.sphere_to_um.y() << ") um";
  m_last_plan = s.str();
  ++m_pushes;
  return {};
}

Expected<std::vector<PlannedTarget>> PushTask::start(const TaskContext& ctx) {
  auto map = ImageStageMap::fromContext(ctx, m_config.camera, m_config.stage, "push task");
  if (!map) {
    return map.error();
  }
  if (auto st = ctx.force_stop_uN.find(m_config.force_sensor);
      st != ctx.force_stop_uN.end() && m_config.force_limit_uN >= st->second) {
    return makeError(ErrorCode::InvalidArgument,
                     "push task: force_limit_uN=" + fmt(m_config.force_limit_uN) +
                         " is not below the supervisor's stop threshold for '" +
                         m_config.force_sensor + "' (" + fmt(st->second) + " uN)");
  }
  m_map = *map;
  auto fit = ctx.perception.features.find(m_config.feature);
  if (fit == ctx.perception.features.end() || !fit->second.valid) {
    return makeError(ErrorCode::InvalidArgument,
                     "push task: feature '" + m_config.feature + "' is not tracked");
  }
  if (!ctx.stages.latest(m_config.stage) || ctx.stages.latest(m_config.stage)->size() < 3) {
    return makeError(ErrorCode::InvalidArgument,
                     "push task: no x-y-z position for stage '" + m_config.stage + "'");
  }
  m_start = ctx.now;
  m_phase = Phase::Anchor;
  // The targets are planned once the stage stands still; each is checked then.
  return std::vector<PlannedTarget>{};
}

Status PushTask::anchor(const TaskContext& ctx, const FeatureState& tip,
                        const std::vector<double>& at_um) {
  if (tip.slide_offset_um.size() >= 2 && tip.play_um.size() == tip.slide_offset_um.size()) {
    m_slide_offset0_um = Eigen::Vector2d(tip.slide_offset_um[0], tip.slide_offset_um[1]);
  }
  auto now = ctx.stages.latest(m_config.stage);
  m_z_push_um = m_config.push_z_um.value_or((*now)[2]);
  m_map->anchor(ctx, {tip.position.u_px, tip.position.v_px}, {at_um[0], at_um[1], at_um[2]},
                m_z_push_um);
  const double px_per_um = m_map->pxPerUm();
  m_config.detector.expected_radius_px = 0.5 * m_config.sphere_diameter_um * px_per_um;
  m_workspace_from_view = !m_config.planner.workspace_um;
  if (m_workspace_from_view) {
    // Every sphere centre and probe point the plan visits stays in view, the sphere whole.
    m_config.planner.workspace_um = m_map->viewBox(m_config.detector.expected_radius_px + 2.0);
  }

  // The sphere map, from the whole frame (thesis step 2).
  auto it = ctx.frames.find(m_config.camera);
  if (it == ctx.frames.end() || !it->second) {
    return makeError(ErrorCode::InvalidArgument,
                     "push task: no frame from '" + m_config.camera + "'");
  }
  auto all = vision::detectSpheres(it->second->image, m_config.detector);
  if (!all) {
    return all.error().withContext("push task: detecting spheres");
  }
  std::optional<std::size_t> pushed;
  double best = m_config.search_radius_px;
  for (std::size_t i = 0; i < all->spheres.size(); ++i) {
    const auto& s = all->spheres[i];
    const double d = std::hypot(s.u_px - m_config.sphere_px.u_px, s.v_px - m_config.sphere_px.v_px);
    if (d <= best) {
      best = d;
      pushed = i;
    }
  }
  if (!pushed && !m_config.sphere_known) {
    return makeError(ErrorCode::InvalidArgument, "push task: no sphere detected within " +
                                                     fmt(m_config.search_radius_px) + " px of (" +
                                                     fmt(m_config.sphere_px.u_px) + ", " +
                                                     fmt(m_config.sphere_px.v_px) + ")");
  }
  std::vector<Eigen::Vector2d> seen;
  for (std::size_t i = 0; i < all->spheres.size(); ++i) {
    const Eigen::Vector2d xy = toStage({all->spheres[i].u_px, all->spheres[i].v_px});
    seen.push_back(xy);
    if (pushed && i == *pushed) {
      m_sphere_um = xy;
    } else {
      m_others_um.push_back(xy);
    }
  }
  if (!pushed) {
    m_sphere_um = toStage(m_config.sphere_px);  // hidden (under the probe): where it was mapped
    seen.push_back(m_sphere_um);
  }
  // The caller's spheres this frame does not show (under the probe's body) are obstacles too.
  for (const PointPx& k : m_config.known_spheres_px) {
    const Eigen::Vector2d xy = toStage(k);
    bool shown = false;
    for (const Eigen::Vector2d& q : seen) {
      shown = shown || (q - xy).norm() < 0.5 * m_config.sphere_diameter_um;
    }
    if (!shown) {
      m_others_um.push_back(xy);
    }
  }
  m_target_um = toStage(m_config.target_px);
  m_error_um = (m_target_um - m_sphere_um).norm();
  m_initial_error_um = m_error_um;
  if (m_error_um <= m_config.tolerance_um) {
    // Already there (a pattern's check found it a little off, this frame finds it within
    // tolerance): nothing to push; lift.
    m_phase = Phase::Lift;
    m_waypoints.push_back(
        {{(*now)[0], (*now)[1], m_z_push_um + m_config.lift_um}, m_config.travel_v_um_s, false});
    return {};
  }
  // Down (or up) to the pushing height first, where the probe is.
  m_waypoints.push_back({{(*now)[0], (*now)[1], m_z_push_um}, m_config.travel_v_um_s, false});
  if (Status s = queueNextLeg({(*now)[0], (*now)[1]}); !s) {
    return s;
  }
  std::vector<std::vector<double>> planned;
  for (const Waypoint& w : m_waypoints) {
    planned.push_back({w.p_um.x(), w.p_um.y(), w.p_um.z()});
  }
  planned.push_back({m_target_um.x(), m_target_um.y(), m_z_push_um + m_config.lift_um});
  for (const auto& p : planned) {
    if (ctx.check_target) {
      if (Status s = ctx.check_target(m_config.stage, p); !s) {
        return s;
      }
    }
  }
  return {};
}

Eigen::Vector2d PushTask::playShift(const TaskContext& ctx) const {
  auto fit = ctx.perception.features.find(m_config.feature);
  if (!m_slide_offset0_um || fit == ctx.perception.features.end()) {
    return Eigen::Vector2d::Zero();
  }
  const auto off = slideOffsetNow(fit->second, ctx.stages, m_config.stage);
  if (!off || off->size() < 2) {
    return Eigen::Vector2d::Zero();
  }
  return Eigen::Vector2d((*off)[0], (*off)[1]) - *m_slide_offset0_um;
}

Eigen::Vector2d PushTask::playTakeUp(const TaskContext& ctx, const Eigen::Vector2d& e) const {
  Eigen::Vector2d lead = Eigen::Vector2d::Zero();
  auto fit = ctx.perception.features.find(m_config.feature);
  if (!m_slide_offset0_um || fit == ctx.perception.features.end() ||
      fit->second.play_um.size() < 2) {
    return lead;
  }
  const auto off = slideOffsetNow(fit->second, ctx.stages, m_config.stage);
  if (!off || off->size() < 2) {
    return lead;
  }
  for (int i = 0; i < 2; ++i) {
    // Moving along +e_i, the slide rides at -h of its motor once the play is taken up.
    if (std::abs(e[i]) > m_config.waypoint_tolerance_um) {
      const double h = 0.5 * fit->second.play_um[static_cast<std::size_t>(i)];
      lead[i] = (*off)[static_cast<std::size_t>(i)] + std::copysign(h, e[i]);
    }
  }
  return lead;
}

TaskStep PushTask::step(const TaskContext& ctx) {
  TaskStep out;
  const std::vector<double> zero(3, 0.0);
  const auto stop = [&](TaskPhase phase, std::string msg) {
    out.phase = phase;
    out.message = std::move(msg);
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    return out;
  };
  const double t = toSeconds(ctx.now - m_start);
  if (t > m_config.timeout_s) {
    return stop(TaskPhase::Failed, "not done within " + fmt(m_config.timeout_s) + " s");
  }
  // Force first: whatever the phase, above the limit the probe stops.
  if (auto f = ctx.forces.find(m_config.force_sensor); f != ctx.forces.end()) {
    for (const ForceSample& s : f->second) {
      m_max_force_uN = std::max(m_max_force_uN, std::abs(s.force_uN));
    }
  }
  if (m_max_force_uN > m_config.force_limit_uN) {
    return stop(TaskPhase::Failed, "force " + fmt(m_max_force_uN) +
                                       " uN above force_limit_uN=" + fmt(m_config.force_limit_uN));
  }
  auto pos = ctx.stages.latest(m_config.stage);
  if (!pos || pos->size() < 3) {
    out.message = "waiting for the stage's position";
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    return out;
  }
  // The probe in the anchor's mapping: the encoders, and the slides' play since the anchor (the
  // push ends, its line and the back-off are where the probe is, not its motors).
  Eigen::Vector3d p((*pos)[0], (*pos)[1], (*pos)[2]);
  // While pushing the play stands still (one direction of travel), and the tip the fusion learns
  // it from is in contact with the sphere (its detection off by pixels): the play is held from the
  // push's start. Learnt on through a push, it walked the probe 2 um off its line in a 40 um push
  // and the sphere left the line.
  const bool pushing =
      m_phase == Phase::Move && !m_waypoints.empty() && m_waypoints.front().pushing;
  if (!pushing || !m_play_held) {
    m_play_now = playShift(ctx);
  }
  m_play_held = pushing;
  p.head<2>() += m_play_now;
  // The engine's Jacobian now (the online recalibration's after a zoom change): the stage plan
  // stands, the image is read through the new mapping once the zoom is still and it is in.
  if (m_phase != Phase::Anchor && m_map->follow(ctx)) {
    m_config.detector.expected_radius_px = 0.5 * m_config.sphere_diameter_um * m_map->pxPerUm();
    if (m_workspace_from_view) {
      m_config.planner.workspace_um = m_map->viewBox(m_config.detector.expected_radius_px + 2.0);
    }
    m_measure_after = std::max(m_measure_after, ctx.now);
    ++m_jacobian_follows;
    out.events.push_back({"push_jacobian_followed",
                          "the image-to-stage mapping follows the engine's new jacobian",
                          {{"px_per_um", m_map->pxPerUm()}, {"push", m_pushes}}});
  }
  const bool seeing = m_phase == Phase::Anchor || m_map->current(ctx);
  // Where the time goes: this tick counts for the phase it is spent in.
  if (m_phase == Phase::Anchor || m_phase == Phase::Measure) {
    m_time.measure_s += ctx.period_s;
  } else if (m_phase == Phase::Lift) {
    m_time.lift_s += ctx.period_s;
  } else if (m_phase == Phase::Move) {
    if (!m_waypoints.empty() && m_waypoints.front().pushing) {
      m_in_push = true;
    }
    (m_in_push ? m_time.push_s : m_time.approach_s) += ctx.period_s;
  }
  if (m_phase == Phase::Anchor) {
    if (ctx.optics && ctx.optics->zoom_moving) {
      out.message = "waiting for the zoom to stop";
      out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
      return out;
    }
    const StillFeatureWait::Step w = m_still.step(ctx, t);
    out.message = w.message;
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    if (w.state == StillFeatureWait::State::Failed) {
      return stop(TaskPhase::Failed, w.message);
    }
    if (w.state != StillFeatureWait::State::Ready) {
      return out;
    }
    if (Status s = anchor(ctx, w.feature, w.stage_um); !s) {
      return stop(TaskPhase::Failed, s.message());
    }
    if (m_phase == Phase::Anchor) {
      m_phase = Phase::Move;
    }
    out.commands.clear();
    out.message = m_last_plan;
    return out;
  }
  out.overlays.push_back({Overlay::Shape::Circle,
                          m_config.camera,
                          {m_config.target_px},
                          m_config.detector.expected_radius_px,
                          1.5,
                          {255, 60, 60, 255},
                          "push target"});
  out.progress = std::clamp(1.0 - m_error_um / std::max(m_initial_error_um, 1e-9), 0.0, 1.0);

  if (m_phase == Phase::Measure) {
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    auto it = ctx.frames.find(m_config.camera);
    if (!seeing) {
      out.message = "measuring the sphere: " + m_map->staleReason(ctx);
      return out;
    }
    if (it == ctx.frames.end() || !it->second ||
        it->second->timestamp - fromSeconds(0.5e-6 * it->second->exposure_us) < m_measure_after) {
      out.message = "measuring the sphere";
      return out;
    }
    const Eigen::Vector2d expected = m_expected_um.value_or(m_sphere_um);
    auto seen = detectNear(ctx, toImage(expected));
    if (!seen) {
      // Left within a few pixels of a neighbour (a leg that ends beside an obstacle, at low
      // zoom), their outlines merge and the detector rejects the pair: fit its own edge.
      seen = fitNear(ctx, toImage(expected));
    }
    if (!seen) {
      seen = findAlongLeg(ctx, expected);  // it slipped off the probe somewhere on the way
    }
    if (!seen) {
      return stop(TaskPhase::Failed, "the pushed sphere is not seen near where it should be");
    }
    const double moved = (toStage(*seen) - m_leg_from_um).dot(m_leg_dir);
    if (m_leg_contact && !m_leg_off_line && m_expected_um) {
      // The image set this leg's end from the sphere seen in contact with the probe, where their
      // outlines blend and the sphere reads ahead of where it lies (0.3-0.6 um at 2x: four
      // corrections of 0.45 um in a row each stopped with the sphere unmoved). Seen free now, the
      // sphere says by how much: the leg's goal less what it moved, on top of the bias used.
      const double goal = (m_leg_to_um - m_leg_from_um).dot(m_leg_dir);
      m_contact_bias_um = std::clamp(m_contact_bias_um + goal - moved, 0.0, kMaxContactBiasUm);
    }
    if (m_expected_um && moved < 0.3) {
      // Not touched: the probe fell short by more than the leg and its overrun.
      m_extra_overrun_um =
          std::min(m_extra_overrun_um + (m_leg_to_um - m_leg_from_um).norm() + 1.0, 10.0);
    } else {
      m_extra_overrun_um = 0.0;
    }
    m_sphere_um = toStage(*seen);
    m_error_um = (m_target_um - m_sphere_um).norm();
    out.events.push_back({"push_measured",
                          "the sphere " + fmt(m_error_um) + " um from the target",
                          {{"push", m_pushes},
                           {"error_um", m_error_um},
                           {"short_of_leg_um", (m_leg_to_um - m_sphere_um).dot(m_leg_dir)},
                           {"image_stop", m_leg_contact},
                           {"contact_bias_um", m_contact_bias_um}}});
    out.overlays.push_back({Overlay::Shape::Point,
                            m_config.camera,
                            {*seen},
                            0.0,
                            2.0,
                            {60, 255, 60, 255},
                            "pushed sphere"});
    if (m_error_um <= m_config.tolerance_um) {
      m_phase = Phase::Lift;
      m_waypoints.push_back(
          {{p.x(), p.y(), m_z_push_um + m_config.lift_um}, m_config.travel_v_um_s, false});
      out.commands.clear();  // on at once (with no lift, done this tick)
    } else if (m_pushes >= m_config.max_pushes) {
      return stop(TaskPhase::Failed, "still " + fmt(m_error_um) + " um from the target after " +
                                         std::to_string(m_pushes) + " pushes");
    } else {
      if (Status s = queueNextLeg(p.head<2>()); !s) {
        return stop(TaskPhase::Failed, s.message());
      }
      // On at once: this tick's command is the next leg's first.
      m_phase = Phase::Move;
      out.commands.clear();
    }
  }
  if (m_phase == Phase::Move || m_phase == Phase::Lift) {
    const Eigen::Vector3d dir3(m_leg_dir.x(), m_leg_dir.y(), 0.0);
    const auto reached = [&](const Waypoint& w) {
      if (w.pushing) {
        // A push ends when the probe has come as far along its line as its end (the lateral
        // aim is the steering's, not a place to reach).
        return (w.p_um - p).dot(dir3) <= kPushEndUm;
      }
      return (w.p_um - p).norm() <=
             (w.pass ? m_config.pass_tolerance_um : m_config.waypoint_tolerance_um);
    };
    while (!m_waypoints.empty() && reached(m_waypoints.front())) {
      Waypoint& w = m_waypoints.front();
      if (w.pushing && !w.image_set && m_push_beyond_um) {
        // At the planned end and the image has not set it: on into the overrun, slowly.
        w.p_um = *m_push_beyond_um;
        m_push_beyond_um.reset();
        w.v_um_s = std::min(w.v_um_s, m_config.overrun_v_um_s);
        continue;
      }
      m_waypoints.pop_front();
    }
    if (m_waypoints.empty()) {
      if (m_phase == Phase::Lift) {
        m_phase = Phase::Done;
        out.progress = 1.0;
        return stop(TaskPhase::Succeeded, "sphere within " + fmt(m_error_um) + " um of the target");
      }
      m_phase = Phase::Measure;
      m_in_push = false;
      // A frame exposed after the stage has come to rest (a few frame periods on).
      // A frame whose exposure began once the stage has settled (its servo lag).
      m_measure_after = ctx.now + fromSeconds(m_config.settle_s);
      out.message = "measuring the sphere";
      out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
      return out;
    }
    if (m_waypoints.front().pushing && seeing && checkPushLine(ctx, p, out)) {
      out.message = "the sphere left the push line: backing off";
    }
    const Waypoint& w = m_waypoints.front();
    const Eigen::Vector3d e = w.p_um - p;
    Eigen::Vector3d v = Eigen::Vector3d::Zero();
    if (w.pushing) {
      // Along the push line at the push speed, braking to its end; across it (and in z) the
      // probe is held on its aim.
      const double a = e.dot(dir3);
      v = approachSpeed(a, w.v_um_s, m_config.push_gain_per_s) * dir3 +
          m_config.push_gain_per_s * (e - a * dir3);
    } else if (e.norm() > 0.0) {
      // The motors' way: the probe's, and the play still to take up along it (the probe stands
      // while its motor crosses the play; on the probe's distance alone the law crept across it
      // at the gain's speed, a few ticks at every reversal).
      Eigen::Vector3d m = e;
      m.head<2>() += playTakeUp(ctx, e.head<2>());
      v = approachSpeed(m.norm(), w.v_um_s, m_config.gain_per_s) * m.normalized();
    }
    v *= ctx.velocity_scale;
    if (!out.message.empty()) {
      // the line check's message stands
    } else if (w.pushing) {
      out.message = "pushing: " + m_last_plan;
    } else {
      out.message = m_phase == Phase::Lift ? "lifting the probe" : "approaching";
    }
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, {v.x(), v.y(), v.z()}});
    return out;
  }
  return stop(TaskPhase::Succeeded, "");
}

nlohmann::json PushTask::result() const {
  return {{"pushes", m_pushes},
          {"jacobian_follows", m_jacobian_follows},
          {"line_corrections", m_line_corrections},
          {"image_stops", m_image_stops},
          {"contact_bias_um", m_contact_bias_um},
          {"time_approach_s", m_time.approach_s},
          {"time_push_s", m_time.push_s},
          {"time_measure_s", m_time.measure_s},
          {"time_lift_s", m_time.lift_s},
          {"error_um", m_error_um},
          {"max_force_uN", m_max_force_uN},
          {"probe_travel_um", m_probe_travel_um},
          {"legs_in_last_plan", m_legs_planned}};
}

}  // namespace umanip
