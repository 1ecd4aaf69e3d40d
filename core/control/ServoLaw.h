// SPDX-License-Identifier: GPL-3.0-or-later
// Image-based visual servo laws of thesis 3.1.3, and ours. Every law maps the feature error in
// the image to stage axis velocities (um/s) through the image-to-stage Jacobian J (px per um,
// 2 x n axes; see InteractionMatrix.h), then saturates:
//   proportional (3.4): v = -lambda J^+ (s - s*)
//   optimal      (3.7): v = -(1/T) (J^T Q J + L)^-1 J^T Q (s(k) - s*(k+1))   [(3.7) writes J for
//   L_s] predictive   (ours): see below.
// Units of (3.7) (our reading, tested in ServoLawTest): (3.6) penalises the image error in px and
// the control; with the control taken as the stage DISPLACEMENT over one period, u = T v in um,
// (3.5) reads s(k+1) = s(k) + J u(k) and minimising (3.6) gives u = -(J^T Q J + L)^-1 J^T Q e,
// i.e. the law above with L in px^2 per um^2. That is the only reading in which the thesis's
// L = diag(0.025, 0.05) is neither negligible nor dominant at its magnifications: J^T Q J is
// 0.06 px^2/um^2 at 1x and 0.96 at 4x here, so the law moves 70 % (1x) and 97 % (4x) of the
// error per frame. Taken literally with v in um/s, T J^T Q T J is 7e-5 and L dominates (a 12 s
// time constant at 1x); with v in mm/s, L is 1e-4 of J^T Q J and the law is a deadbeat one.
// Check against table 5.1: with one frame of measurement latency, e(k+1) = e(k) - g e(k-1) has
// poles of modulus sqrt(g); at 1x (g = 0.71, modulus 0.84) a 50 px step is within 1 px after 20
// frames, 0.67 s on an ideal plant (thesis: 0.80 s); at 4x (g = 0.97) it needs ~10 s (thesis:
// 0.45 s), so the thesis's 4x scale or gains must have differed. On the simulated stage (about
// 1.5 frames of effective latency with the exposure and the acceleration ramp, and a law asking
// for 4 mm/s against the stage's 1.5 mm/s) it does not settle: see README, servo-step.
// "predictive" (ours) works in stage space: d = J^+ (s*(k) - s_hat(k)) per axis, with s_hat the
// feature predicted to the present (the measured feature is one frame old; the servo task adds the
// stage's encoder motion since the frame's exposure), and commands per axis
//   v = J^+ (s*(k+1) - s*(k)) / T  +  sign(d) min( g(|e|) |d| / T,  v_brake(|d|, v_now) )
// where the linear term is a one-step (deadbeat-like) gain g that falls from gain_far to gain_near
// as the error shrinks (ViSP's adaptive gain idea: speed far from the target, low noise at it),
// and v_brake is the largest command after which the stage can still stop at the target with the
// deceleration accel_um_s2 (a time-optimal "square-root" profile, so the acceleration limit of the
// stage does not turn a fast law into overshoot). accel_um_s2 = 0: no braking term. With
// stage_accel_um_s2 known, v_brake uses the stage's own motion over the period (ramp to the
// command at that rate, then hold it) and the distance left is counted from the stage's
// reference, stage_lag_s * v ahead of the measured position; otherwise a linear speed ramp over
// the period.
#pragma once

#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "core/control/InteractionMatrix.h"
#include "devices/api/Status.h"

namespace umanip {

enum class ServoLawKind { Proportional, Optimal, Predictive };
std::string_view servoLawName(ServoLawKind k) noexcept;
/// "proportional", "optimal", "predictive"; InvalidArgument naming the value otherwise.
Expected<ServoLawKind> parseServoLaw(std::string_view name);

struct ServoGains {
  double lambda_per_s = 4.0;                ///< proportional gain of (3.4)
  Eigen::Vector2d q_diag{0.9, 0.9};         ///< Q of (3.6), thesis 5.1.1
  std::vector<double> l_diag{0.025, 0.05};  ///< L of (3.6), per stage axis; the last entry repeats
  double gain_far = 0.85;                   ///< predictive: g for large errors
  double gain_near = 0.35;                  ///< predictive: g at the target
  double gain_scale_px = 4.0;               ///< predictive: |e| where g is half way
  double accel_um_s2 = 0.0;  ///< predictive: deceleration to plan the braking with; 0 = none
  /// predictive: the stage's own velocity ramp (its rated acceleration): a new velocity command
  /// is reached at this rate, then held. 0 = unknown: the speed is taken to ramp linearly over the
  /// period.
  double stage_accel_um_s2 = 0.0;
  /// predictive: the stage's position lag behind its own reference (first order, s): the
  /// reference is v * lag ahead of the measured position. 0 = none.
  double stage_lag_s = 0.0;
  std::vector<double> v_max_um_s;  ///< per axis saturation; empty = none
};
/// Checks ranges; the error names the field and value.
Status checkGains(const ServoGains& g);

struct ServoInput {
  Eigen::Vector2d s_px{0.0, 0.0};            ///< the feature (measured; predicted for predictive)
  Eigen::Vector2d s_star_px{0.0, 0.0};       ///< desired now, s*(k)
  Eigen::Vector2d s_star_next_px{0.0, 0.0};  ///< desired one period ahead, s*(k+1)
  ImageJacobian jacobian;                    ///< px per um, 2 x n
  double period_s = 1.0 / 30.0;              ///< T
  /// The stage's velocity now, one per Jacobian column; empty = at rest. The servo task passes the
  /// last command ramped at gains.stage_accel_um_s2 (rampVelocity), or the last command itself.
  Eigen::VectorXd v_now_um_s;
};

/// The velocity a stage reaches after dt when it ramps from `from` towards the command `to` at
/// accel_um_s2 per axis (0 = at once).
Eigen::VectorXd rampVelocity(const Eigen::VectorXd& from, const Eigen::VectorXd& to,
                             double accel_um_s2, double dt_s);

/// Scales v uniformly so that no axis exceeds its maximum (keeps the direction). Empty = no limit.
Eigen::VectorXd saturateVelocity(const Eigen::VectorXd& v_um_s,
                                 const std::vector<double>& v_max_um_s);

/// Stateless apart from its gains; one thread at a time (the engine thread).
class ServoLaw {
 public:
  virtual ~ServoLaw() = default;
  virtual ServoLawKind kind() const noexcept = 0;
  /// Whether the law wants s_px predicted to the present (latency compensation).
  virtual bool wantsPrediction() const noexcept = 0;
  /// Stage velocities (um/s, one per Jacobian column), saturated. Refuses a bad Jacobian, a
  /// non-positive period, or non-finite features.
  Expected<Eigen::VectorXd> velocityUmS(const ServoInput& in) const;
  const ServoGains& gains() const noexcept { return m_gains; }

 protected:
  explicit ServoLaw(ServoGains gains) : m_gains(std::move(gains)) {}
  virtual Eigen::VectorXd compute(const ServoInput& in) const = 0;
  ServoGains m_gains;
};

/// Refuses bad gains (InvalidArgument naming the field).
Expected<std::unique_ptr<ServoLaw>> makeServoLaw(ServoLawKind kind, const ServoGains& gains);

}  // namespace umanip
