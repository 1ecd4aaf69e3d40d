// SPDX-License-Identifier: GPL-3.0-or-later
// Image-based visual servo laws of thesis 3.1.3, and ours. Every law maps the feature error in
// the image to stage axis velocities (um/s) through the image-to-stage Jacobian J (px per um,
// 2 x n axes; see InteractionMatrix.h), then saturates:
//   proportional (3.4):  v = -lambda J^+ (s - s*)
//   optimal      (3.7):  v = -(T J^T Q T J + L)^-1 T J^T Q (s(k) - s*(k+1))   [(3.7) writes J for
//   L_s] predictive   (ours): v = J^+ [ (s*(k+1) - s*(k)) / T  +  g(|e|) (s*(k) - s_hat(k)) / T ]
// "predictive" is a one-step (deadbeat-like) law with trajectory feed-forward, fed with s_hat, the
// feature position predicted to the present (the measured feature is one frame old; the servo task
// adds the stage's encoder motion since the frame's exposure). Its gain g falls from gain_far to
// gain_near as the error shrinks (ViSP's adaptive gain idea), trading speed far from the target
// for low noise at it.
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
  std::vector<double> v_max_um_s;           ///< per axis saturation; empty = none
};
/// Checks ranges; the error names the field and value.
Status checkGains(const ServoGains& g);

struct ServoInput {
  Eigen::Vector2d s_px{0.0, 0.0};            ///< the feature (measured; predicted for predictive)
  Eigen::Vector2d s_star_px{0.0, 0.0};       ///< desired now, s*(k)
  Eigen::Vector2d s_star_next_px{0.0, 0.0};  ///< desired one period ahead, s*(k+1)
  ImageJacobian jacobian;                    ///< px per um, 2 x n
  double period_s = 1.0 / 30.0;              ///< T
};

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
