// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/control/ServoLaw.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>

#include "devices/api/Checks.h"

namespace umanip {

std::string_view servoLawName(ServoLawKind k) noexcept {
  switch (k) {
    case ServoLawKind::Proportional:
      return "proportional";
    case ServoLawKind::Optimal:
      return "optimal";
    case ServoLawKind::Predictive:
      return "predictive";
  }
  return "?";
}

Expected<ServoLawKind> parseServoLaw(std::string_view name) {
  for (auto k : {ServoLawKind::Proportional, ServoLawKind::Optimal, ServoLawKind::Predictive}) {
    if (servoLawName(k) == name) {
      return k;
    }
  }
  return makeError(
      ErrorCode::InvalidArgument,
      "controller=" + std::string(name) + " is not one of proportional, optimal, predictive");
}

Status checkGains(const ServoGains& g) {
  constexpr std::string_view who = "servo gains";
  if (Status s = checkPositive(who, "lambda_per_s", g.lambda_per_s); !s) {
    return s;
  }
  for (int i = 0; i < 2; ++i) {
    if (Status s = checkPositive(who, "q_diag", g.q_diag(i)); !s) {
      return s;
    }
  }
  if (g.l_diag.empty()) {
    return makeError(ErrorCode::InvalidArgument, "servo gains: l_diag is empty");
  }
  for (double l : g.l_diag) {
    if (Status s = checkPositive(who, "l_diag", l); !s) {
      return s;
    }
  }
  if (Status s = checkInRange(who, "gain_far", g.gain_far, 1e-6, 1.0); !s) {
    return s;
  }
  if (Status s = checkInRange(who, "gain_near", g.gain_near, 1e-6, 1.0); !s) {
    return s;
  }
  if (Status s = checkPositive(who, "gain_scale_px", g.gain_scale_px); !s) {
    return s;
  }
  for (auto [name, x] : {std::pair<std::string_view, double>{"accel_um_s2", g.accel_um_s2},
                         {"stage_accel_um_s2", g.stage_accel_um_s2},
                         {"stage_lag_s", g.stage_lag_s}}) {
    if (Status s = checkNonNegative(who, name, x); !s) {
      return s;
    }
  }
  for (double v : g.v_max_um_s) {
    if (Status s = checkPositive(who, "v_max_um_s", v); !s) {
      return s;
    }
  }
  return {};
}

Eigen::VectorXd rampVelocity(const Eigen::VectorXd& from, const Eigen::VectorXd& to,
                             double accel_um_s2, double dt_s) {
  if (from.size() != to.size() || accel_um_s2 <= 0.0) {
    return to;
  }
  const double dv = accel_um_s2 * dt_s;
  Eigen::VectorXd out = to;
  for (Eigen::Index i = 0; i < to.size(); ++i) {
    out(i) = from(i) + std::clamp(to(i) - from(i), -dv, dv);
  }
  return out;
}

namespace {

/// One axis of a stage that ramps its velocity at `ramp` towards a command v, then holds it:
/// the distance covered over T from velocity v0, and the velocity at the end.
struct RampMotion {
  double distance = 0, v_end = 0;
};
RampMotion rampMotion(double v0, double v, double ramp, double T) {
  const double t1 = std::min(T, std::abs(v - v0) / ramp);
  const double v1 = v0 + std::copysign(ramp * t1, v - v0);
  return {0.5 * (v0 + v1) * t1 + v1 * (T - t1), v1};
}

}  // namespace

Eigen::VectorXd saturateVelocity(const Eigen::VectorXd& v_um_s,
                                 const std::vector<double>& v_max_um_s) {
  double scale = 1.0;
  for (Eigen::Index i = 0; i < v_um_s.size() && i < static_cast<Eigen::Index>(v_max_um_s.size());
       ++i) {
    const double a = std::abs(v_um_s(i));
    if (a > v_max_um_s[static_cast<std::size_t>(i)]) {
      scale = std::min(scale, v_max_um_s[static_cast<std::size_t>(i)] / a);
    }
  }
  Eigen::VectorXd out = v_um_s * scale;
  // Scaling can land one ulp above the maximum; pin the saturated axis to it exactly.
  for (Eigen::Index i = 0; i < out.size() && i < static_cast<Eigen::Index>(v_max_um_s.size());
       ++i) {
    const double m = v_max_um_s[static_cast<std::size_t>(i)];
    out(i) = std::clamp(out(i), -m, m);
  }
  return out;
}

Expected<Eigen::VectorXd> ServoLaw::velocityUmS(const ServoInput& in) const {
  if (Status s = checkJacobian(in.jacobian); !s) {
    return s;
  }
  if (Status s = checkPositive("servo law", "period_s", in.period_s); !s) {
    return s;
  }
  if (in.v_now_um_s.size() != 0 &&
      (in.v_now_um_s.size() != in.jacobian.cols() || !in.v_now_um_s.allFinite())) {
    return makeError(ErrorCode::InvalidArgument, "servo law: v_now_um_s has " +
                                                     std::to_string(in.v_now_um_s.size()) +
                                                     " entries (or a non-finite one) for " +
                                                     std::to_string(in.jacobian.cols()) + " axes");
  }
  if (!in.s_px.allFinite() || !in.s_star_px.allFinite() || !in.s_star_next_px.allFinite()) {
    return makeError(ErrorCode::InvalidArgument,
                     "servo law: a feature or target is not finite (s_px=" +
                         formatNumber(in.s_px.x()) + "," + formatNumber(in.s_px.y()) + ")");
  }
  return saturateVelocity(compute(in), m_gains.v_max_um_s);
}

namespace {

class ProportionalLaw final : public ServoLaw {
 public:
  explicit ProportionalLaw(ServoGains g) : ServoLaw(std::move(g)) {}
  ServoLawKind kind() const noexcept override { return ServoLawKind::Proportional; }
  bool wantsPrediction() const noexcept override { return false; }
  Eigen::VectorXd compute(const ServoInput& in) const override {
    const Eigen::Vector2d e = in.s_px - in.s_star_px;
    return -m_gains.lambda_per_s * pseudoInverse(in.jacobian) * e;
  }
};

class OptimalLaw final : public ServoLaw {
 public:
  explicit OptimalLaw(ServoGains g) : ServoLaw(std::move(g)) {}
  ServoLawKind kind() const noexcept override { return ServoLawKind::Optimal; }
  bool wantsPrediction() const noexcept override { return false; }
  Eigen::VectorXd compute(const ServoInput& in) const override {
    const Eigen::Index n = in.jacobian.cols();
    // u = T v (um per period): see the header for this reading of (3.7)'s units.
    const Eigen::MatrixXd& j = in.jacobian;
    const Eigen::Matrix2d q = m_gains.q_diag.asDiagonal();
    Eigen::VectorXd l(n);
    for (Eigen::Index i = 0; i < n; ++i) {
      const auto k = std::min(static_cast<std::size_t>(i), m_gains.l_diag.size() - 1);
      l(i) = m_gains.l_diag[k];
    }
    const Eigen::MatrixXd a = j.transpose() * q * j + Eigen::MatrixXd(l.asDiagonal());
    const Eigen::Vector2d e = in.s_px - in.s_star_next_px;
    return -a.ldlt().solve(j.transpose() * q * e) / in.period_s;
  }
};

class PredictiveLaw final : public ServoLaw {
 public:
  explicit PredictiveLaw(ServoGains g) : ServoLaw(std::move(g)) {}
  ServoLawKind kind() const noexcept override { return ServoLawKind::Predictive; }
  bool wantsPrediction() const noexcept override { return true; }
  Eigen::VectorXd compute(const ServoInput& in) const override {
    const Eigen::Vector2d e = in.s_star_px - in.s_px;
    const double r = e.norm() / m_gains.gain_scale_px;
    const double g = m_gains.gain_near + (m_gains.gain_far - m_gains.gain_near) * (r / (1.0 + r));
    const auto jp = pseudoInverse(in.jacobian);
    const Eigen::VectorXd d_um = jp * e;
    const Eigen::VectorXd v_ff = jp * (in.s_star_next_px - in.s_star_px) / in.period_s;
    const double T = in.period_s;
    const double a = m_gains.accel_um_s2;
    Eigen::VectorXd v = v_ff;
    for (Eigen::Index i = 0; i < d_um.size(); ++i) {
      const double d = std::abs(d_um(i));
      double speed = g * d / T;
      const double ramp = m_gains.stage_accel_um_s2;
      if (a > 0.0 && ramp > 0.0) {
        // The largest command v in [0, speed] after which the stage, ramping to v at `ramp` and
        // holding it for the rest of the period, can still stop at the target decelerating at a:
        // v_end^2 <= 2 a (rest - distance(v)). The left side grows and the right side shrinks with
        // v, so bisection finds it.
        const double v_now =
            in.v_now_um_s.size() > i ? std::copysign(1.0, d_um(i)) * in.v_now_um_s(i) : 0.0;
        const double rest = d - m_gains.stage_lag_s * v_now;
        auto fits = [&](double vc) {
          const RampMotion m = rampMotion(v_now, vc, ramp, T);
          return std::max(0.0, m.v_end) * std::max(0.0, m.v_end) <= 2.0 * a * (rest - m.distance);
        };
        if (!fits(0.0)) {
          speed = 0.0;  // brake as hard as the stage can
        } else if (!fits(speed)) {
          double lo = 0.0, hi = speed;
          for (int it = 0; it < 40; ++it) {
            const double mid = 0.5 * (lo + hi);
            (fits(mid) ? lo : hi) = mid;
          }
          speed = lo;
        }
      } else if (a > 0.0) {
        // Distance left after this period if the speed ramps linearly from v_now to the new
        // command: d - (v_now + v) T / 2 (along d); the new speed must still be able to stop in it:
        // v^2 = 2 a (d - (v_now + v) T / 2), solved for v >= 0.
        const double v_now =
            in.v_now_um_s.size() > i ? std::copysign(1.0, d_um(i)) * in.v_now_um_s(i) : 0.0;
        const double rest = std::max(0.0, d - 0.5 * v_now * T);
        const double v_brake = 0.5 * (-a * T + std::sqrt(a * a * T * T + 8.0 * a * rest));
        speed = std::min(speed, v_brake);
      }
      v(i) += std::copysign(speed, d_um(i));
    }
    return v;
  }
};

}  // namespace

Expected<std::unique_ptr<ServoLaw>> makeServoLaw(ServoLawKind kind, const ServoGains& gains) {
  if (Status s = checkGains(gains); !s) {
    return s;
  }
  std::unique_ptr<ServoLaw> law;
  switch (kind) {
    case ServoLawKind::Proportional:
      law = std::make_unique<ProportionalLaw>(gains);
      break;
    case ServoLawKind::Optimal:
      law = std::make_unique<OptimalLaw>(gains);
      break;
    case ServoLawKind::Predictive:
      law = std::make_unique<PredictiveLaw>(gains);
      break;
  }
  return law;
}

}  // namespace umanip
