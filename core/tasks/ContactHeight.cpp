// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/ContactHeight.h"

#include <algorithm>
#include <cmath>

#include "devices/api/Checks.h"

namespace umanip {

namespace {

constexpr std::string_view kWho = "contact height";

}  // namespace

Status checkContactHeightConfig(const ContactHeightConfig& c) {
  if (c.stage.empty() || c.camera.empty() || c.feature.empty()) {
    return makeError(
        ErrorCode::InvalidArgument,
        "contact height: the stage, the side camera and its tip feature must be named");
  }
  for (auto [name, v] : {std::pair{"sphere_diameter_um", c.sphere_diameter_um},
                         {"step_um", c.step_um},
                         {"take_up_um", c.take_up_um},
                         {"settle_um", c.settle_um},
                         {"find_timeout_s", c.find_timeout_s},
                         {"timeout_s", c.timeout_s}}) {
    if (Status s = checkPositive(kWho, name, v); !s) {
      return s;
    }
  }
  if (!std::isfinite(c.height_um) || !std::isfinite(c.tolerance_um)) {
    return makeError(ErrorCode::InvalidArgument,
                     "contact height: height_um and tolerance_um must be finite");
  }
  if (c.height_um >= c.sphere_diameter_um) {
    return makeError(ErrorCode::InvalidArgument,
                     "contact height: height_um=" + formatNumber(c.height_um) +
                         " is not below the sphere's top (diameter " +
                         formatNumber(c.sphere_diameter_um) + " um): the probe would pass over it");
  }
  if (c.frames < 1) {
    return makeError(ErrorCode::InvalidArgument,
                     "contact height: frames=" + std::to_string(c.frames) + " must be at least 1");
  }
  if (!std::isfinite(c.clear_um) || c.clear_um < 0.0) {
    return makeError(ErrorCode::InvalidArgument,
                     "contact height: clear_um=" + formatNumber(c.clear_um) + " must be >= 0");
  }
  return {};
}

nlohmann::json ContactHeightResult::json() const {
  return {{"target_um", target_um},
          {"height_um", height_um},
          {"z_um", z_um},
          {"px_per_um", px_per_um},
          {"equator_v_px", equator_v_px},
          {"spheres", spheres},
          {"matched", matched},
          {"matched_shared", matched_shared},
          {"z_from_x", z_from_x},
          {"side_px_per_um_x", {side_px_per_um_x.x(), side_px_per_um_x.y()}},
          {"side_px_per_um_y", {side_px_per_um_y.x(), side_px_per_um_y.y()}},
          {"moves", moves},
          {"verified", verified},
          {"note", note}};
}

ContactHeightSeek::Step ContactHeightSeek::fail(Step s, const std::string& why) {
  s.state = State::Failed;
  s.message = "z movement: " + why;
  s.commands.clear();
  m_phase = Phase::Done;
  return s;
}

void ContactHeightSeek::moveZ(double z_um, Step& s, const TaskContext& ctx) {
  auto pos = ctx.stages.latest(m_config.stage);
  m_target = *pos;
  m_target[2] = z_um;
  m_phase = Phase::Moving;
  m_last_pos.reset();
  s.commands.push_back({m_config.stage, StageCommand::Kind::MoveAbsolute, m_target});
}

double ContactHeightSeek::heightOf(const Eigen::Vector2d& tip) const {
  // The tip moved down along m_dir by h um meets the equator v = a + b u.
  const double den = m_dir.y() - m_eq_b * m_dir.x();
  const double h_above_equator = (tip.y() - m_eq_a - m_eq_b * tip.x()) / den;
  return 0.5 * m_config.sphere_diameter_um + h_above_equator;
}

Status ContactHeightSeek::findEquator(const TaskContext& ctx, Step& s) {
  auto fr = ctx.frames.find(m_config.camera);
  if (fr == ctx.frames.end() || !fr->second) {
    return makeError(ErrorCode::InvalidArgument, "no frame from camera '" + m_config.camera + "'");
  }
  vision::SphereDetectorParams p = m_config.detector;
  p.expected_radius_px = 0.5 * m_config.sphere_diameter_um * m_scale;
  auto found = vision::detectSpheres(fr->second->image, p);
  if (!found) {
    return found.error().withContext("the spheres in the side view");
  }
  std::vector<Eigen::Vector2d> c;
  for (const vision::Sphere& sp : found->spheres) {
    if (std::abs(sp.radius_px - p.expected_radius_px) <= 0.15 * p.expected_radius_px) {
      c.push_back({sp.u_px, sp.v_px});
      s.overlays.push_back({Overlay::Shape::Circle,
                            m_config.camera,
                            {{sp.u_px, sp.v_px}},
                            sp.radius_px,
                            1.0,
                            Rgba{0, 200, 255, 255},
                            "equator sphere"});
    }
  }
  if (c.empty()) {
    return makeError(ErrorCode::InvalidArgument,
                     "no sphere of " + formatNumber(m_config.sphere_diameter_um) + " um (" +
                         formatNumber(p.expected_radius_px) +
                         " px radius) stands alone in the side view, so the glass's height is not "
                         "known (" +
                         std::to_string(found->spheres.size()) +
                         " found of other sizes or none; the side view must see the spheres)");
  }
  // The median height; with spheres spread over more than four diameters, the line through them
  // (the camera's roll), fitted after dropping those farther than a tenth of a radius from the
  // median line.
  std::vector<double> vs;
  for (const auto& q : c) {
    vs.push_back(q.y());
  }
  std::nth_element(vs.begin(), vs.begin() + static_cast<long>(vs.size() / 2), vs.end());
  const double med = vs[vs.size() / 2];
  m_eq_a = med;
  m_eq_b = 0.0;
  double umin = 1e300, umax = -1e300;
  std::vector<Eigen::Vector2d> kept;
  for (const auto& q : c) {
    if (std::abs(q.y() - med) <= 0.1 * p.expected_radius_px + 1.0) {
      kept.push_back(q);
      umin = std::min(umin, q.x());
      umax = std::max(umax, q.x());
    }
  }
  if (kept.size() >= 2 && umax - umin > 8.0 * p.expected_radius_px) {
    double su = 0, sv = 0, suu = 0, suv = 0;
    for (const auto& q : kept) {
      su += q.x();
      sv += q.y();
      suu += q.x() * q.x();
      suv += q.x() * q.y();
    }
    const double n = static_cast<double>(kept.size());
    const double den = n * suu - su * su;
    m_eq_b = (n * suv - su * sv) / den;
    m_eq_a = (sv - m_eq_b * su) / n;
  }
  m_spheres = static_cast<int>(c.size());
  m_side_spheres = c;
  return {};
}

ContactHeightResult ContactHeightSeek::resultAt(double z_um, double u_px) const {
  ContactHeightResult r;
  r.target_um = targetUm();
  r.height_um = m_predicted_um;
  r.z_um = z_um;
  r.px_per_um = m_scale;
  r.equator_v_px = m_eq_a + m_eq_b * u_px;
  r.spheres = m_spheres;
  r.matched = m_matched;
  r.matched_shared = m_matched_shared;
  r.z_from_x = m_z_from_x;
  r.side_px_per_um_x = m_dir_x;
  r.side_px_per_um_y = m_dir_y;
  r.moves = m_moves;
  return r;
}

double ContactHeightSeek::targetUm() const {
  return m_config.height_um > 0.0 ? m_config.height_um : 0.5 * m_config.sphere_diameter_um;
}

double ContactHeightSeek::toleranceUm() const {
  return m_config.tolerance_um > 0.0 ? m_config.tolerance_um : 0.1 * m_config.sphere_diameter_um;
}

double ContactHeightSeek::heightFromRef(const Eigen::Vector2d& tip) const {
  return m_h_ref + (tip - m_tip_ref).dot(m_dir) / (m_scale * m_scale);
}

bool ContactHeightSeek::allowed(const Eigen::Vector3d& xyz, const TaskContext& ctx) const {
  if (!ctx.check_target) {
    return true;
  }
  std::vector<double> t = *ctx.stages.latest(m_config.stage);
  for (int k = 0; k < 3; ++k) {
    t[static_cast<std::size_t>(k)] = xyz(k);
  }
  return static_cast<bool>(ctx.check_target(m_config.stage, t));
}

void ContactHeightSeek::moveTo(const Eigen::Vector3d& xyz, Step& s, const TaskContext& ctx) {
  m_target = *ctx.stages.latest(m_config.stage);
  for (int k = 0; k < 3; ++k) {
    m_target[static_cast<std::size_t>(k)] = xyz(k);
  }
  m_phase = Phase::Moving;
  m_last_pos.reset();
  s.commands.push_back({m_config.stage, StageCommand::Kind::MoveAbsolute, m_target});
}

std::optional<double> ContactHeightSeek::heightFromDepths(Step& s) {
  const double r_px = 0.5 * m_config.sphere_diameter_um * m_scale;
  const double r_um = 0.5 * m_config.sphere_diameter_um;
  // The equator below the tip at station 1, as a first guess of each sphere's z offset (its
  // column moves little with it).
  const double dz_guess = r_um - m_h1;
  // The tip's height that a side-view sphere at q gives, read as the top view's sphere at o.
  const auto heightFor = [&](const Eigen::Vector2d& q, const Eigen::Vector2d& o) {
    const double dz = (q.y() - m_tip1.y() - m_dir_x.y() * o.x() - m_dir_y.y() * o.y()) / m_dir.y();
    return r_um - dz;
  };
  std::vector<double> sure, shared;
  for (const Eigen::Vector2d& q : m_side_spheres) {
    // The top view's spheres whose predicted column lies within a radius of it. One, within
    // half a radius: that sphere. Several: spheres at one column and different depths, which
    // overlap in the side view (the nearer hides the farther, and which is nearer is not known
    // without the side camera's pose): the mean of their readings, used only when no side-view
    // sphere is sure (still better than none: the tip's own depth is taken out either way).
    std::vector<std::size_t> near;
    double best = 1e300;
    for (std::size_t k = 0; k < m_config.spheres_xy_um.size(); ++k) {
      const Eigen::Vector2d& o = m_config.spheres_xy_um[k];
      const double u =
          m_tip1.x() + m_dir_x.x() * o.x() + m_dir_y.x() * o.y() + m_dir.x() * dz_guess;
      const double du = std::abs(u - q.x());
      best = std::min(best, du);
      if (du <= r_px) {
        near.push_back(k);
      }
    }
    if (near.size() == 1 && best <= 0.5 * r_px) {
      sure.push_back(heightFor(q, m_config.spheres_xy_um[near.front()]));
    } else if (near.size() >= 2) {
      double sum = 0.0;
      for (std::size_t k : near) {
        sum += heightFor(q, m_config.spheres_xy_um[k]);
      }
      shared.push_back(sum / static_cast<double>(near.size()));
    } else {
      continue;
    }
    s.overlays.push_back({Overlay::Shape::Circle,
                          m_config.camera,
                          {{q.x(), q.y()}},
                          r_px + 2.0,
                          1.0,
                          near.size() == 1 ? Rgba{60, 220, 60, 255} : Rgba{255, 200, 0, 255},
                          near.size() == 1 ? "equator sphere, depth from the top view"
                                           : "equator sphere, one of several at its column"});
  }
  m_matched = static_cast<int>(sure.size());
  m_matched_shared = static_cast<int>(shared.size());
  std::vector<double>& h = sure.empty() ? shared : sure;
  if (h.empty()) {
    return std::nullopt;
  }
  std::nth_element(h.begin(), h.begin() + static_cast<long>(h.size() / 2), h.end());
  return h[h.size() / 2];
}

ContactHeightSeek::Step ContactHeightSeek::descend(const TaskContext& ctx, Step s, double z_ref) {
  const double target = targetUm();
  const double z_next = z_ref - (m_h_ref - target);
  if (ctx.check_target) {
    std::vector<double> t = *ctx.stages.latest(m_config.stage);
    t[2] = z_next;
    if (Status st = ctx.check_target(m_config.stage, t); !st) {
      return fail(s, st.message());
    }
  }
  m_tip_u = m_tip_ref.x();
  m_predicted_um = target;
  ++m_moves;
  m_station = 2;
  moveZ(z_next, s, ctx);
  s.message = "z movement: to " + formatNumber(target) + " um above the glass";
  return s;
}

ContactHeightSeek::Step ContactHeightSeek::measured(const TaskContext& ctx, Step s) {
  const Eigen::Vector2d tip = m_acc.tip_sum / m_acc.n;
  const Eigen::Vector3d xyz = m_acc.xyz_sum / m_acc.n;
  const double z = xyz.z();
  const double tol = toleranceUm();
  const double d = m_config.sphere_diameter_um;
  const bool lateral = !m_config.spheres_xy_um.empty() && m_config.lateral_step_um > 0.0;
  if (m_station == 0) {
    m_tip0 = tip;
    m_z0 = z;
    m_station = 1;
    moveZ(m_z0 + m_config.step_um, s, ctx);
    s.message = "z movement: the side view's scale (a step up)";
    return s;
  }
  if (m_station == 1) {
    const double dz = z - m_z0;
    m_dir = (tip - m_tip0) / dz;
    m_scale = m_dir.norm();
    if (!(dz > 0.5 * m_config.step_um) || m_scale * m_config.step_um < 2.0) {
      return fail(s, "the side view did not see the tip move with stage z (" +
                         formatNumber((tip - m_tip0).norm()) + " px for " + formatNumber(dz) +
                         " um): is the probe tip in the side view?");
    }
    if (!(m_dir.y() < -0.7 * m_scale)) {
      return fail(s, "stage z up does not move the tip up in the side view (image direction " +
                         formatNumber(m_dir.x() / m_scale) + ", " +
                         formatNumber(m_dir.y() / m_scale) + ")");
    }
    if (Status st = findEquator(ctx, s); !st) {
      return fail(s, st.message());
    }
    const double h = heightOf(tip);
    s.telemetry["height_um"] = h;
    s.telemetry["side_px_per_um"] = m_scale;
    // The lateral steps pass over the spheres: higher above their tops.
    const double clear = m_config.clear_um + (lateral ? m_config.lateral_clear_um : 0.0);
    if (h < d + clear) {
      // Among or below the spheres' tops the side view's tip may lock onto a ring, so the scale
      // is measured again higher up (the move continues upward: no play).
      if (m_relifted) {
        return fail(s, "the tip does not come clear of the spheres in the side view (" +
                           formatNumber(h) + " um above the glass after a lift)");
      }
      m_relifted = true;
      m_station = 0;
      moveZ(z + (d + clear - h) + m_config.step_um, s, ctx);
      s.message = "z movement: lifting the tip clear of the spheres";
      return s;
    }
    m_tip_ref = tip;
    m_h_ref = h;
    if (lateral) {
      m_xyz1 = xyz;
      m_tip1 = tip;
      m_h1 = h;
      const double l = m_config.lateral_step_um;
      const double step_x = allowed(xyz + Eigen::Vector3d(l, 0.0, 0.0), ctx)    ? l
                            : allowed(xyz + Eigen::Vector3d(-l, 0.0, 0.0), ctx) ? -l
                                                                                : 0.0;
      if (step_x != 0.0) {
        m_station = 3;
        moveTo(xyz + Eigen::Vector3d(step_x, 0.0, 0.0), s, ctx);
        s.message = "z movement: the side view's response to x (a step along x)";
        return s;
      }
      s.message = "z movement: no room for the lateral steps; the equator line alone";
    }
    return descend(ctx, std::move(s), z);
  }
  if (m_station == 3) {
    m_dir_x = (tip - m_tip1) / (xyz.x() - m_xyz1.x());
    m_xyz3 = xyz;
    m_tip3 = tip;
    const double l = m_config.lateral_step_um;
    const double step_y = allowed(xyz + Eigen::Vector3d(0.0, l, 0.0), ctx)    ? l
                          : allowed(xyz + Eigen::Vector3d(0.0, -l, 0.0), ctx) ? -l
                                                                              : 0.0;
    if (step_y == 0.0) {
      m_station = 5;
      moveTo(m_xyz1, s, ctx);
      s.message = "z movement: no room for the step along y; back";
      return s;
    }
    m_station = 4;
    moveTo(xyz + Eigen::Vector3d(0.0, step_y, 0.0), s, ctx);
    s.message = "z movement: the side view's response to y (a step along y)";
    return s;
  }
  if (m_station == 4) {
    m_dir_y = (tip - m_tip3) / (xyz.y() - m_xyz3.y());
    // Weak perspective: the images of stage z and x are near perpendicular and of one length
    // (the tilt aside). A z step read off a misread tip (a ring's edge: once 9 px aside, the
    // scale 3 % low and the tip 35 um too high) disagrees; the x step, five times longer, then
    // gives the z direction and the scale.
    // Either right angle from x's image, the one pointing up; three of the z step's standard
    // deviations (0.15 px of tip noise over 16 px: 1.3 % and 0.01 rad) before it is set aside.
    const Eigen::Vector2d perp(-m_dir_x.y(), m_dir_x.x());
    const Eigen::Vector2d up = perp.y() < 0.0 ? perp : Eigen::Vector2d(-perp);
    const double ratio = m_scale / m_dir_x.norm();
    const double angle = std::acos(std::clamp(up.dot(m_dir) / (up.norm() * m_scale), -1.0, 1.0));
    if (std::abs(ratio - 1.0) > 0.04 || angle > 0.03) {
      m_z_from_x = true;
      m_dir = up;
      m_scale = up.norm();
      m_h1 = heightOf(m_tip1);
      m_h_ref = m_h1;
    }
    s.telemetry["side_v_px_per_um_x"] = m_dir_x.y();
    s.telemetry["side_v_px_per_um_y"] = m_dir_y.y();
    if (auto h = heightFromDepths(s)) {
      m_h_ref = *h;
    }
    m_station = 5;
    moveTo(m_xyz1, s, ctx);
    s.message = "z movement: back over the start";
    return s;
  }
  // The check at the contact height. Among the spheres' rings the side view's tip can lock onto
  // a ring (once 70 um off): a reading that disagrees with the encoders' prediction by more than
  // the tolerance is not believed, and nothing ever moves on it (a correction from one such
  // reading was seen to send the probe into the glass).
  const double h = heightFromRef(tip);
  s.telemetry["height_um"] = h;
  ContactHeightResult r = resultAt(z, tip.x());
  r.verified = std::abs(h - m_predicted_um) <= tol;
  if (r.verified) {
    r.height_um = h;
  } else {
    r.note = "the side view's tip at the contact height (" + formatNumber(h) +
             " um) disagrees with the encoders' " + formatNumber(m_predicted_um) +
             " um: the height rests on the encoders and the measured scale";
  }
  m_result = r;
  m_phase = Phase::Done;
  s.state = State::Done;
  s.message = "z movement: the tip " + formatNumber(r.height_um) + " um above the glass" +
              (r.verified ? "" : " (" + r.note + ")");
  return s;
}

ContactHeightSeek::Step ContactHeightSeek::step(const TaskContext& ctx) {
  Step s;
  if (m_phase == Phase::Done) {
    s.state = m_result ? State::Done : State::Failed;
    return s;
  }
  auto pos = ctx.stages.latest(m_config.stage);
  if (!pos) {
    return fail(s, "stage '" + m_config.stage + "' cannot be read");
  }
  if (m_phase == Phase::Start) {
    if (Status st = checkContactHeightConfig(m_config); !st) {
      return fail(s, st.message());
    }
    if (pos->size() < 3) {
      return fail(s, "stage '" + m_config.stage + "' has no z axis");
    }
    m_t0 = ctx.now;
    moveZ((*pos)[2] + m_config.take_up_um, s, ctx);
    s.message = "z movement: taking up the play";
    return s;
  }
  if (toSeconds(ctx.now - m_t0) > m_config.timeout_s) {
    return fail(s, "not done within " + formatNumber(m_config.timeout_s) + " s");
  }
  if (m_phase == Phase::Moving) {
    s.message = "z movement: moving";
    bool at = true;
    bool still = m_last_pos.has_value();
    for (std::size_t k = 0; k < 3; ++k) {
      at = at && std::abs((*pos)[k] - m_target[k]) <= m_config.settle_um;
      still = still && std::abs((*pos)[k] - (*m_last_pos)[k]) < 0.05;
    }
    m_last_pos = *pos;
    if (at && still && m_station == 5) {
      // Back over the start: the reference is station 1's, at the same x-y and z.
      return descend(ctx, std::move(s), m_xyz1.z());
    }
    if (at && still) {
      m_phase = Phase::Measuring;
      m_settled_t_s = toSeconds(ctx.now);
      m_still_since = ctx.now;
      m_acc = {};
    }
    return s;
  }
  // Measuring: fresh raw detections of the tip in frames exposed after the stage stood still.
  s.message = "z movement: measuring the tip in the side view";
  auto f = ctx.perception.features.find(m_config.feature);
  if (f != ctx.perception.features.end() && f->second.valid &&
      f->second.camera == m_config.camera && f->second.detected &&
      f->second.frame_t_s > m_settled_t_s && f->second.frame_t_s > m_acc.last_frame_t) {
    if (auto at = ctx.stages.positionAt(m_config.stage, fromSeconds(f->second.frame_t_s))) {
      m_acc.tip_sum += Eigen::Vector2d(f->second.measured.u_px, f->second.measured.v_px);
      m_acc.xyz_sum += Eigen::Vector3d((*at)[0], (*at)[1], (*at)[2]);
      m_acc.last_frame_t = f->second.frame_t_s;
      ++m_acc.n;
    }
  }
  if (m_acc.n >= m_config.frames) {
    return measured(ctx, std::move(s));
  }
  // The scale's two measurements also wait for the side view's pipeline to find the tip at all,
  // or again: a template cut low over the slide holds the slide's edge and the spheres' rings,
  // and loses the probe once it moves clear of them (the pipeline then finds it afresh).
  const double wait_s =
      m_station < 2 ? std::max(5.0, m_config.find_timeout_s) : m_config.find_timeout_s;
  if (toSeconds(ctx.now - m_still_since) > wait_s) {
    if (m_station == 3 || m_station == 4) {
      // Lost on a lateral step: back, and the equator line of step 2 alone.
      m_h_ref = m_h1;
      m_tip_ref = m_tip1;
      m_matched = 0;
      m_station = 5;
      moveTo(m_xyz1, s, ctx);
      s.message = "z movement: the tip lost on a lateral step; the equator line alone";
      return s;
    }
    if (m_station < 2) {
      return fail(s, "the tip ('" + m_config.feature + "') is not found in camera '" +
                         m_config.camera + "' (" + std::to_string(m_acc.n) + " of " +
                         std::to_string(m_config.frames) + " frames): is it in the side view?");
    }
    // Among the spheres' rings the side view lost the tip: the move was computed from the clear
    // measurement and the measured scale, so the encoders place it.
    ContactHeightResult r = resultAt((*pos)[2], m_tip_u);
    r.verified = false;
    r.note =
        "the side view lost the tip near the spheres: the height rests on the encoders and "
        "the measured scale";
    m_result = r;
    m_phase = Phase::Done;
    s.state = State::Done;
    s.message = "z movement: " + r.note;
  }
  return s;
}

}  // namespace umanip
