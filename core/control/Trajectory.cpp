// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/control/Trajectory.h"

#include <cmath>
#include <numbers>

#include "devices/api/Checks.h"

namespace umanip {

std::string_view pathKindName(PathKind k) noexcept {
  switch (k) {
    case PathKind::Step:
      return "step";
    case PathKind::Circle:
      return "circle";
    case PathKind::Square:
      return "square";
    case PathKind::Sine:
      return "sine";
  }
  return "?";
}

Expected<PathKind> parsePathKind(std::string_view name) {
  for (PathKind k : {PathKind::Step, PathKind::Circle, PathKind::Square, PathKind::Sine}) {
    if (pathKindName(k) == name) {
      return k;
    }
  }
  return makeError(ErrorCode::InvalidArgument,
                   "path=" + std::string(name) + " is not one of step, circle, square, sine");
}

Expected<Trajectory> Trajectory::create(const TrajectorySpec& spec) {
  constexpr std::string_view who = "trajectory";
  for (auto [name, v] :
       {std::pair{"origin_u_px", spec.origin_px.x()}, std::pair{"origin_v_px", spec.origin_px.y()},
        std::pair{"direction_u_px", spec.direction_px.x()},
        std::pair{"direction_v_px", spec.direction_px.y()},
        std::pair{"length_px", spec.length_px}}) {
    if (Status s = checkFinite(who, name, v); !s) {
      return s;
    }
  }
  if (spec.kind != PathKind::Step) {
    if (Status s = checkPositive(who, "size_px", spec.size_px); !s) {
      return s;
    }
    if (Status s = checkPositive(who, "period_s", spec.period_s); !s) {
      return s;
    }
  }
  if (spec.kind == PathKind::Sine && spec.direction_px.norm() <= 0.0) {
    return makeError(ErrorCode::InvalidArgument, "trajectory: sine direction_px is zero");
  }
  return Trajectory(spec);
}

Trajectory Trajectory::constant(const Eigen::Vector2d& point_px) {
  TrajectorySpec s;
  s.kind = PathKind::Step;
  s.origin_px = point_px;
  s.direction_px = Eigen::Vector2d::Zero();
  s.size_px = 0.0;
  return Trajectory(s);
}

namespace {
constexpr double kTwoPi = 2.0 * std::numbers::pi;
}

Eigen::Vector2d Trajectory::positionPx(double t_s) const {
  const TrajectorySpec& s = m_spec;
  const double t = std::max(0.0, t_s);
  switch (s.kind) {
    case PathKind::Step:
      return s.origin_px + s.direction_px;
    case PathKind::Circle: {
      // Starts at the origin, centre one radius to the left (-u), counter-clockwise in the image.
      const double phi = kTwoPi * t / s.period_s;
      const Eigen::Vector2d centre = s.origin_px - Eigen::Vector2d(s.size_px, 0.0);
      return centre + s.size_px * Eigen::Vector2d(std::cos(phi), std::sin(phi));
    }
    case PathKind::Square: {
      // Corners origin, +u, +u+v, +v; constant speed, one lap per period.
      const double lap = std::fmod(t / s.period_s, 1.0) * 4.0;
      const int edge = std::min(3, static_cast<int>(lap));
      const double f = lap - edge;
      const double a = s.size_px;
      Eigen::Vector2d p;
      switch (edge) {
        case 0:
          p = {f * a, 0.0};
          break;
        case 1:
          p = {a, f * a};
          break;
        case 2:
          p = {a - f * a, a};
          break;
        default:
          p = {0.0, a - f * a};
          break;
      }
      return s.origin_px + p;
    }
    case PathKind::Sine: {
      const Eigen::Vector2d d = s.direction_px.normalized();
      const Eigen::Vector2d n(-d.y(), d.x());
      return s.origin_px + d * (s.length_px * t / s.period_s) +
             n * (s.size_px * std::sin(kTwoPi * t / s.period_s));
    }
  }
  return s.origin_px;
}

Eigen::Vector2d Trajectory::velocityPxS(double t_s) const {
  const TrajectorySpec& s = m_spec;
  if (t_s < 0.0) {
    return Eigen::Vector2d::Zero();
  }
  switch (s.kind) {
    case PathKind::Step:
      return Eigen::Vector2d::Zero();
    case PathKind::Circle: {
      const double w = kTwoPi / s.period_s;
      const double phi = w * t_s;
      return s.size_px * w * Eigen::Vector2d(-std::sin(phi), std::cos(phi));
    }
    case PathKind::Square: {
      const double lap = std::fmod(t_s / s.period_s, 1.0) * 4.0;
      const int edge = std::min(3, static_cast<int>(lap));
      const double speed = 4.0 * s.size_px / s.period_s;
      static const Eigen::Vector2d dirs[4] = {{1, 0}, {0, 1}, {-1, 0}, {0, -1}};
      return speed * dirs[edge];
    }
    case PathKind::Sine: {
      const Eigen::Vector2d d = s.direction_px.normalized();
      const Eigen::Vector2d n(-d.y(), d.x());
      const double w = kTwoPi / s.period_s;
      return d * (s.length_px / s.period_s) + n * (s.size_px * w * std::cos(w * t_s));
    }
  }
  return Eigen::Vector2d::Zero();
}

}  // namespace umanip
