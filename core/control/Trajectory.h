// SPDX-License-Identifier: GPL-3.0-or-later
// Desired image trajectories of thesis 5.1.1 (step, circle, square, sinusoid; figs 5.2-5.6) as
// functions of time. Every path starts at its origin at t = 0 (no jump at the start except the
// step itself), so the tracking error measures the follower, not a discontinuity.
#pragma once

#include <string>
#include <string_view>

#include <Eigen/Core>

#include "devices/api/Status.h"

namespace umanip {

enum class PathKind { Step, Circle, Square, Sine };
std::string_view pathKindName(PathKind k) noexcept;
/// "step", "circle", "square", "sine"; InvalidArgument naming the value otherwise.
Expected<PathKind> parsePathKind(std::string_view name);

struct TrajectorySpec {
  PathKind kind = PathKind::Step;
  Eigen::Vector2d origin_px{0.0, 0.0};  ///< where the path starts (image px)
  /// Step: the displacement. Sine: the direction of travel (normalised). Others: unused.
  Eigen::Vector2d direction_px{1.0, 0.0};
  double size_px = 50.0;   ///< circle radius, square side, sine amplitude (step: |direction|)
  double period_s = 4.0;   ///< one revolution / one lap / one sine period
  double length_px = 0.0;  ///< sine: distance travelled along direction per period
};

/// Immutable after construction; any thread.
class Trajectory {
 public:
  /// Refuses non-finite values, a size_px <= 0 or a period_s <= 0 (for moving paths).
  static Expected<Trajectory> create(const TrajectorySpec& spec);
  static Trajectory constant(const Eigen::Vector2d& point_px);

  Eigen::Vector2d positionPx(double t_s) const;
  /// Time derivative of positionPx (px/s); 0 for the step (the jump is not a velocity).
  Eigen::Vector2d velocityPxS(double t_s) const;
  const TrajectorySpec& spec() const noexcept { return m_spec; }
  bool isStatic() const noexcept { return m_spec.kind == PathKind::Step; }

 private:
  explicit Trajectory(TrajectorySpec spec) : m_spec(std::move(spec)) {}
  TrajectorySpec m_spec;
};

}  // namespace umanip
