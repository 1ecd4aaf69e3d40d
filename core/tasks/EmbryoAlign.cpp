// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/EmbryoAlign.h"

#include <algorithm>
#include <cmath>

#include "core/tasks/JacobianBootstrap.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

constexpr std::string_view kWho = "align";

Eigen::Vector2d perp(const Eigen::Vector2d& v) {
  return Eigen::Vector2d(-v.y(), v.x());
}

}  // namespace

Status checkEmbryoAlignConfig(const EmbryoAlignConfig& c) {
  if (c.stage.empty() || c.top_camera.empty() || c.side_camera.empty() || c.top_feature.empty() ||
      c.side_feature.empty()) {
    return makeError(ErrorCode::InvalidArgument,
                     "align: the stage, both cameras and both tip features must be named");
  }
  if (c.direction.size() < 2 || !(std::hypot(c.direction[0], c.direction[1]) > 1e-6)) {
    return makeError(ErrorCode::InvalidArgument,
                     "align: the push direction must have a horizontal part (x, y)");
  }
  for (double v : c.direction) {
    if (!std::isfinite(v)) {
      return makeError(ErrorCode::InvalidArgument, "align: the direction is not finite");
    }
  }
  if (Status s = checkPositive(kWho, "min_diameter_um", c.min_diameter_um); !s) {
    return s;
  }
  if (!(c.max_diameter_um > c.min_diameter_um)) {
    return makeError(ErrorCode::InvalidArgument,
                     "align: max_diameter_um=" + formatNumber(c.max_diameter_um) +
                         " must exceed min_diameter_um=" + formatNumber(c.min_diameter_um));
  }
  for (auto [name, v] : {std::pair{"step_um", c.step_um},
                         {"back_um", c.back_um},
                         {"baseline_um", c.baseline_um},
                         {"tip_accuracy_px", c.tip_accuracy_px},
                         {"tolerance_um", c.tolerance_um},
                         {"clearance_um", c.clearance_um},
                         {"settle_um", c.settle_um},
                         {"timeout_s", c.timeout_s}}) {
    if (Status s = checkPositive(kWho, name, v); !s) {
      return s;
    }
  }
  if (c.frames < 2 || c.max_moves < 1) {
    return makeError(ErrorCode::InvalidArgument, "align: frames=" + std::to_string(c.frames) +
                                                     " (at least 2) and max_moves=" +
                                                     std::to_string(c.max_moves) + " (at least 1)");
  }
  return {};
}

nlohmann::json EmbryoAlignResult::json() const {
  return {{"position_um", position_um},
          {"centre_um", centre_um},
          {"radius_um", radius_um},
          {"gap_um", gap_um},
          {"residual_um", residual_um},
          {"sigma_um", sigma_um},
          {"moves", moves},
          {"top_jacobian_px_per_um", jacobianToJson(top_jacobian)},
          {"side_jacobian_px_per_um", jacobianToJson(side_jacobian)}};
}

AlignStep EmbryoAlignment::fail(AlignStep s, const std::string& why) {
  s.state = AlignStep::State::Failed;
  s.message = "align: " + why;
  s.commands.clear();
  m_phase = Phase::Done;
  return s;
}

Eigen::Vector3d EmbryoAlignment::axisVector(const std::vector<double>& v) const {
  return Eigen::Vector3d(v[0], v[1], v[2]);
}

void EmbryoAlignment::moveTo(const std::vector<double>& target, AlignStep& s,
                             const TaskContext& ctx) {
  (void)ctx;
  m_target = target;
  m_phase = Phase::Moving;
  s.commands.push_back({m_config.stage, StageCommand::Kind::MoveAbsolute, target});
}

Status EmbryoAlignment::accumulate(const TaskContext& ctx, const std::string& camera,
                                   const std::string& feature, Acc& acc, AlignStep& s) {
  if (acc.n >= m_config.frames) {
    return {};
  }
  auto f = ctx.perception.features.find(feature);
  if (f == ctx.perception.features.end() || !f->second.valid || f->second.camera != camera) {
    return {};  // not (yet) found: the timeout speaks if it never is
  }
  const FeatureState& fs = f->second;
  if (!fs.detected || fs.frame_t_s <= m_settled_t_s || fs.frame_t_s <= acc.last_frame_t) {
    return {};  // no fresh detection since the stage stopped
  }
  auto fr = ctx.frames.find(camera);
  if (fr == ctx.frames.end() || !fr->second) {
    return {};
  }
  const Frame& frame = *fr->second;
  if (std::abs(toSeconds(frame.timestamp) - fs.frame_t_s) > 1e-6) {
    return {};  // the tip was measured in another frame than the one here
  }
  const Eigen::Vector2d tip(fs.measured.u_px, fs.measured.v_px);
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
  double radius = 0.0;
  if (m_station >= 5) {
    // The disc's size in px from the Jacobian measured at the first three stations.
    const Eigen::MatrixXd& J = camera == m_config.top_camera ? m_Jt : m_Js;
    const Eigen::Vector3d other = camera == m_config.top_camera ? m_n : m_z;
    const double px_per_um = 0.5 * ((J * m_d).norm() + (J * other).norm());
    vision::DiscOptions o;
    o.min_radius_px = 0.5 * m_config.min_diameter_um * px_per_um;
    o.max_radius_px = 0.5 * m_config.max_diameter_um * px_per_um;
    auto disc = vision::detectDisc(frame.image, o);
    if (!disc) {
      return disc.error().withContext("the embryo in camera '" + camera + "'");
    }
    centre = Eigen::Vector2d(disc->u_px, disc->v_px);
    radius = disc->radius_px;
    Overlay o1;
    o1.shape = Overlay::Shape::Circle;
    o1.camera = camera;
    o1.points = {{disc->u_px, disc->v_px}};
    o1.radius_px = disc->radius_px;
    o1.colour = Rgba{255, 0, 255, 255};
    o1.label = "embryo";
    s.overlays.push_back(o1);
  }
  const Eigen::Vector2d d = tip - centre;
  acc.tip_sum += tip;
  acc.c_sum += centre;
  acc.d_sum += d;
  acc.d_sq += d.squaredNorm();
  acc.r_sum += radius;
  acc.last_frame_t = fs.frame_t_s;
  ++acc.n;
  return {};
}

EmbryoAlignment::View EmbryoAlignment::viewOf(const Acc& a) {
  View v;
  const double n = a.n;
  v.n = a.n;
  v.tip = a.tip_sum / n;
  v.centre = a.c_sum / n;
  v.radius_px = a.r_sum / n;
  const Eigen::Vector2d dm = a.d_sum / n;
  // Per coordinate: the sum of both coordinates' sample variances, halved.
  v.var_px2 = a.n > 1 ? std::max(0.0, (a.d_sq - n * dm.squaredNorm()) / (n - 1.0)) / 2.0 : 0.0;
  return v;
}

AlignStep EmbryoAlignment::step(const TaskContext& ctx) {
  AlignStep s;
  if (m_phase == Phase::Done) {
    s.state = m_result ? AlignStep::State::Done : AlignStep::State::Failed;
    return s;
  }
  auto pos = ctx.stages.latest(m_config.stage);
  if (!pos) {
    return fail(s, "stage '" + m_config.stage + "' cannot be read");
  }
  if (m_phase == Phase::Start) {
    if (Status st = checkEmbryoAlignConfig(m_config); !st) {
      return fail(s, st.message());
    }
    if (pos->size() < 3) {
      return fail(s, "stage '" + m_config.stage + "' has " + std::to_string(pos->size()) +
                         " axes: the alignment needs x, y and z");
    }
    m_t0 = ctx.now;
    const Eigen::Vector2d h =
        Eigen::Vector2d(m_config.direction[0], m_config.direction[1]).normalized();
    m_d = Eigen::Vector3d(h.x(), h.y(), 0.0);
    m_n = Eigen::Vector3d(-h.y(), h.x(), 0.0);
    m_z = Eigen::Vector3d(0.0, 0.0, 1.0);
    m_station = 0;
    m_settled_t_s = toSeconds(ctx.now);
    m_phase = Phase::Measuring;
    m_top = {};
    m_side = {};
  }
  const double elapsed = toSeconds(ctx.now - m_t0);
  if (elapsed > m_config.timeout_s) {
    return fail(s, "not aligned after " + formatNumber(m_config.timeout_s) + " s (station " +
                       std::to_string(m_station) + "; top frames " + std::to_string(m_top.n) +
                       ", side frames " + std::to_string(m_side.n) +
                       ": is the probe tip found in both views?)");
  }
  if (m_phase == Phase::Moving) {
    double err = 0.0;
    for (std::size_t i = 0; i < m_target.size() && i < pos->size(); ++i) {
      err = std::max(err, std::abs((*pos)[i] - m_target[i]));
    }
    s.message = "aligning: moving";
    if (err > m_config.settle_um) {
      return s;
    }
    m_settled_t_s = toSeconds(ctx.now);
    m_phase = Phase::Measuring;
    m_top = {};
    m_side = {};
    return s;
  }
  // Measuring.
  if (Status st = accumulate(ctx, m_config.top_camera, m_config.top_feature, m_top, s); !st) {
    return fail(s, st.message());
  }
  if (Status st = accumulate(ctx, m_config.side_camera, m_config.side_feature, m_side, s); !st) {
    return fail(s, st.message());
  }
  s.message = "aligning: measuring (station " + std::to_string(m_station) + ")";
  if (m_top.n < m_config.frames || m_side.n < m_config.frames) {
    return s;
  }
  return measured(ctx, std::move(s));
}

AlignStep EmbryoAlignment::measured(const TaskContext& ctx, AlignStep s) {
  const std::vector<double> pos = *ctx.stages.latest(m_config.stage);
  m_top_views.push_back(viewOf(m_top));
  m_side_views.push_back(viewOf(m_side));
  auto offset = [&](const std::vector<double>& from, const Eigen::Vector3d& by) {
    std::vector<double> t = from;
    for (int i = 0; i < 3; ++i) {
      t[static_cast<std::size_t>(i)] += by(i);
    }
    return t;
  };
  auto checked = [&](const std::vector<double>& t) -> Status {
    return ctx.check_target ? ctx.check_target(m_config.stage, t) : Status{};
  };
  const double step = m_config.step_um;
  const double back = m_config.back_um, baseline = m_config.baseline_um;
  if (m_station < 4) {
    // The stations of the Jacobian: back along the push (away from the membrane, and far enough
    // that the chorion's ring no longer runs through the tip's template), further back by the
    // baseline (the push's image direction is extrapolated over the whole tip-to-centre distance:
    // it needs the long baseline), then sideways and up from the first.
    if (m_station == 0) {
      m_base = offset(pos, -back * m_d);
      m_far = offset(pos, -(back + baseline) * m_d);
    }
    const std::vector<double> next = m_station == 0   ? m_base
                                     : m_station == 1 ? m_far
                                     : m_station == 2 ? offset(m_base, step * m_n)
                                                      : offset(m_base, step * m_z);
    if (Status st = checked(next); !st) {
      return fail(s, "a Jacobian step: " + st.message());
    }
    ++m_station;
    moveTo(next, s, ctx);
    s.message = "aligning: measuring the views (step " + std::to_string(m_station) + " of 4)";
    return s;
  }
  if (m_station == 4) {
    // Each view's Jacobian from the tip's moves: J [d n z] = [dt/dd dt/dn dt/dz].
    Eigen::Matrix3d B;
    B << m_d, m_n, m_z;
    auto jac = [&](const std::vector<View>& v) {
      Eigen::MatrixXd cols(2, 3);
      cols.col(0) = (v[1].tip - v[2].tip) / baseline;
      cols.col(1) = (v[3].tip - v[1].tip) / step;
      cols.col(2) = (v[4].tip - v[1].tip) / step;
      return Eigen::MatrixXd(cols * B.transpose());
    };
    m_Jt = jac(m_top_views);
    m_Js = jac(m_side_views);
    // Station 4's disc was not yet detected (its size needed the Jacobian): measure again here.
    m_top_views.pop_back();
    m_side_views.pop_back();
    m_station = 5;
    m_settled_t_s = toSeconds(ctx.now) - 1e-9;
    m_top = {};
    m_side = {};
    m_phase = Phase::Measuring;
    s.message = "aligning: finding the embryo";
    return s;
  }
  // A measurement with the disc: solve for the sideways and vertical correction.
  const View& vt = m_top_views.back();
  const View& vs = m_side_views.back();
  const Eigen::Vector2d jd_t = m_Jt * m_d, jd_s = m_Js * m_d;
  if (jd_t.norm() < 1e-6 || jd_s.norm() < 1e-6) {
    return fail(s, "the push is not seen in both views (image speed " + formatNumber(jd_t.norm()) +
                       " and " + formatNumber(jd_s.norm()) + " px/um)");
  }
  const Eigen::Vector2d qt = perp(jd_t).normalized(), qs = perp(jd_s).normalized();
  const Eigen::Vector2d et = vt.tip - vt.centre, es = vs.tip - vs.centre;
  Eigen::Matrix2d A;
  A << qt.dot(m_Jt * m_n), qt.dot(m_Jt * m_z), qs.dot(m_Js * m_n), qs.dot(m_Js * m_z);
  const Eigen::Vector2d rhs(-qt.dot(et), -qs.dot(es));
  if (std::abs(A.determinant()) < 1e-6 * A.norm() * A.norm()) {
    return fail(s,
                "the two views do not fix the probe's sideways and vertical position "
                "(their Jacobians are degenerate)");
  }
  const Eigen::Vector2d ab = A.inverse() * rhs;
  // Its standard error: the frames' scatter of tip - centre across the line in each view, and the
  // tip detector's accuracy (tip_accuracy_px, which the scatter does not show: a bias that moves
  // with the background) twice: in the tip now, and in the push's image direction, measured over
  // the baseline and extrapolated over the tip-to-centre distance.
  const Eigen::Matrix2d Ai = A.inverse();
  const double acc2 = m_config.tip_accuracy_px * m_config.tip_accuracy_px;
  auto viewVar = [&](const View& v, const Eigen::Vector2d& jd) {
    const double reach = (v.tip - v.centre).norm() / (jd.norm() * m_config.baseline_um);
    return v.var_px2 / v.n + acc2 * (1.0 + 2.0 * reach * reach);
  };
  const Eigen::Vector2d var(viewVar(vt, jd_t), viewVar(vs, jd_s));
  const double sigma = std::sqrt((Ai.cwiseAbs2() * var).sum());
  // Along the push: the centre is L um ahead of the tip; keep the tip clear of the chorion.
  const double L = jd_t.dot(-et) / jd_t.squaredNorm();
  const double R = vt.radius_px / jd_t.norm();
  const double gap = L - R;
  // Along the push: to clearance_um from the chorion (forward from the stations' retreat).
  const double along = gap - m_config.clearance_um;
  const double residual = ab.norm();
  // Done below tolerance; or, after max_moves, when what is left is within the stated
  // uncertainty (the detectors' bias moves with the tip: the corrections chase it, not noise).
  const bool along_ok = std::abs(along) <= std::max(1.0, 0.1 * m_config.clearance_um);
  if (along_ok &&
      (residual <= m_config.tolerance_um || (m_moves >= m_config.max_moves && residual <= sigma))) {
    EmbryoAlignResult r;
    r.position_um = pos;
    r.centre_um = offset(pos, L * m_d);
    r.radius_um = R;
    r.gap_um = gap;
    r.residual_um = residual;
    r.sigma_um = sigma;
    r.moves = m_moves;
    r.top_jacobian = m_Jt;
    r.side_jacobian = m_Js;
    m_result = r;
    m_phase = Phase::Done;
    s.state = AlignStep::State::Done;
    s.message = "aligned: " + formatNumber(std::round(residual * 100) / 100) +
                " um from the line through the centre, " + formatNumber(std::round(gap)) +
                " um from the chorion";
    return s;
  }
  if (m_moves >= m_config.max_moves) {
    return fail(s, "still " + formatNumber(std::round(residual * 100) / 100) +
                       " um from the line after " + std::to_string(m_moves) + " moves");
  }
  const std::vector<double> next = offset(pos, ab(0) * m_n + ab(1) * m_z + along * m_d);
  if (Status st = checked(next); !st) {
    return fail(s, "the aligned position: " + st.message());
  }
  ++m_moves;
  moveTo(next, s, ctx);
  s.message = "aligning: correcting " + formatNumber(std::round(residual * 10) / 10) + " um";
  return s;
}

}  // namespace umanip
