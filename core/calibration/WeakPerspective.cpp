// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/calibration/WeakPerspective.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <string_view>
#include <utility>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/Geometry>
#include <Eigen/LU>
#include <Eigen/QR>
#include <Eigen/SVD>

#include "core/calibration/Rotation.h"
#include "devices/api/Checks.h"

namespace umanip::calib {

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr std::string_view kWho = "weak-perspective calibration: ";

Status invalid(std::string message) {
  return makeError(ErrorCode::InvalidArgument, std::string(kWho) + std::move(message));
}

std::string vec(const auto& v) {
  std::string s = "(";
  for (Eigen::Index i = 0; i < v.size(); ++i) {
    s += (i ? ", " : "") + formatNumber(v(i));
  }
  return s + ")";
}

/// Distorted sensor coordinates u (um) of undistorted ones u': solves u (1 + k |u|^2) = u' (4.11)
/// for the radius rho = |u| by Newton's method from rho = |u'|. f(rho) = rho (1 + k rho^2) - |u'|
/// is convex for k > 0 and concave for k < 0, and the start lies on the side of the root where
/// Newton converges monotonically, so the iteration never leaves the model's monotone branch.
/// false when there is no solution: k < 0 and |u'| beyond the fold (2/3) / sqrt(-3k).
bool distort(const Eigen::Vector2d& up, double k, Eigen::Vector2d& u) {
  const double rp = up.norm();
  if (k == 0.0 || rp == 0.0) {
    u = up;
    return std::isfinite(rp);
  }
  if (k < 0.0 && rp * std::sqrt(-3.0 * k) >= 2.0 / 3.0) {
    return false;
  }
  double rho = rp;
  for (int i = 0; i < 60; ++i) {
    const double f = rho * (1.0 + k * rho * rho) - rp;
    const double step = f / (1.0 + 3.0 * k * rho * rho);
    rho -= step;
    if (std::abs(step) <= 1e-16 * rho) {
      break;
    }
  }
  u = up * (rho / rp);
  return std::isfinite(rho) && rho > 0.0;
}

/// Projection of one point with what the derivatives need: the distorted sensor coordinates u,
/// the objective coordinates x_o, and A^-1 with A = d u' / d u = (1 + k r^2) I + 2 k u u^T, so
/// that du = A^-1 (du' - r^2 u dk) (differentiating u (1 + k |u|^2) = u').
struct PointProjection {
  bool ok = false;
  Eigen::Vector2d xo, u;
  Eigen::Matrix2d Ainv;
};

PointProjection projectPoint(double M, double k, const Eigen::Matrix3d& R, const Eigen::Vector2d& t,
                             const Eigen::Vector3d& p) {
  PointProjection pp;
  pp.xo = R.topRows<2>() * p + t;
  if (!distort(M * pp.xo, k, pp.u)) {
    return pp;
  }
  const double r2 = pp.u.squaredNorm();
  const Eigen::Matrix2d A =
      (1.0 + k * r2) * Eigen::Matrix2d::Identity() + 2.0 * k * pp.u * pp.u.transpose();
  pp.Ainv = A.inverse();
  pp.ok = pp.Ainv.allFinite();
  return pp;
}

Eigen::Matrix3d expRotation(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a == 0.0) {
    return Eigen::Matrix3d::Identity();
  }
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

/// A right-handed frame whose third axis is the plane normal n (oriented so that its largest
/// component is positive) and whose first axis is the world axis most perpendicular to n, projected
/// on the plane: a pattern in the world x-y plane gets Q = I, one in the x-z plane Q = [x, -z, y].
Eigen::Matrix3d planeFrame(Eigen::Vector3d n) {
  Eigen::Index big = 0, small = 0;
  n.cwiseAbs().maxCoeff(&big);
  n.cwiseAbs().minCoeff(&small);
  if (n(big) < 0.0) {
    n = -n;
  }
  Eigen::Vector3d e1 = Eigen::Vector3d::Unit(small);
  e1 = (e1 - e1.dot(n) * n).normalized();
  Eigen::Matrix3d Q;
  Q.col(0) = e1;
  Q.col(1) = n.cross(e1);
  Q.col(2) = n;
  return Q;
}

/// The model's parameters in a working frame (world points q = Q^T (p - c)).
struct Params {
  double M = 1.0, k = 0.0;
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector2d t = Eigen::Vector2d::Zero();
};

/// Sum of squared pixel residuals; +inf when a point has no projection.
double cost(const Params& x, const std::vector<Eigen::Vector3d>& q,
            const std::vector<Eigen::Vector2d>& uv_um, double pixel_um) {
  double c = 0.0;
  for (std::size_t i = 0; i < q.size(); ++i) {
    const PointProjection pp = projectPoint(x.M, x.k, x.R, x.t, q[i]);
    if (!pp.ok) {
      return std::numeric_limits<double>::infinity();
    }
    c += ((pp.u - uv_um[i]) / pixel_um).squaredNorm();
  }
  return c;
}

/// The pixel residuals and their Jacobian at x over M, kappa1 (when estimated), a rotation
/// increment R <- exp([w]x) R and t.
void residualJacobian(const Params& x, const std::vector<Eigen::Vector3d>& q,
                      const std::vector<Eigen::Vector2d>& uv_um, double pixel_um, bool estimate_k,
                      Eigen::MatrixXd& J, Eigen::VectorXd& r) {
  const int np = estimate_k ? 7 : 6;
  const auto n = static_cast<Eigen::Index>(q.size());
  J.resize(2 * n, np);
  r.resize(2 * n);
  for (Eigen::Index i = 0; i < n; ++i) {
    const auto k = static_cast<std::size_t>(i);
    const PointProjection pp = projectPoint(x.M, x.k, x.R, x.t, q[k]);
    const Eigen::Matrix2d G = pp.Ainv / pixel_um;
    const Eigen::Vector3d rq = x.R * q[k];
    Eigen::Matrix<double, 2, 3> dw;  // d(R q)[0:2] / dw = -[R q]x, first two rows
    dw << 0.0, rq(2), -rq(1), -rq(2), 0.0, rq(0);
    Eigen::Index col = 0;
    J.block<2, 1>(2 * i, col++) = G * pp.xo;
    if (estimate_k) {
      J.block<2, 1>(2 * i, col++) = -G * (pp.u.squaredNorm() * pp.u);
    }
    J.block<2, 3>(2 * i, col) = x.M * G * dw;
    col += 3;
    J.block<2, 2>(2 * i, col) = x.M * G;
    r.segment<2>(2 * i) = (pp.u - uv_um[k]) / pixel_um;
  }
}

/// x moved by the increment dx (the layout of residualJacobian's columns).
Params applyStep(const Params& x, const Eigen::VectorXd& dx, bool estimate_k) {
  Params y = x;
  Eigen::Index col = 0;
  y.M += dx(col++);
  if (estimate_k) {
    y.k += dx(col++);
  }
  y.R = expRotation(dx.segment<3>(col)) * x.R;
  col += 3;
  y.t += dx.segment<2>(col);
  return y;
}

/// Levenberg-Marquardt (Marquardt's diagonal scaling) on the pixel residuals over M, kappa1 (when
/// estimated), a rotation increment R <- exp([w]x) R (three parameters, the same three degrees of
/// freedom as the angles, without gimbal lock: the side camera sits at gamma ~ -90) and t.
/// Returns the number of accepted steps.
int refine(Params& x, const std::vector<Eigen::Vector3d>& q,
           const std::vector<Eigen::Vector2d>& uv_um, double pixel_um, bool estimate_k) {
  double c = cost(x, q, uv_um, pixel_um);
  double lambda = 1e-3;
  int iterations = 0;
  Eigen::MatrixXd J;
  Eigen::VectorXd r;
  for (int it = 0; it < 200 && std::isfinite(c) && c > 0.0; ++it) {
    residualJacobian(x, q, uv_um, pixel_um, estimate_k, J, r);
    const Eigen::MatrixXd H = J.transpose() * J;
    const Eigen::VectorXd g = J.transpose() * r;
    const Eigen::VectorXd D = H.diagonal().cwiseMax(1e-12 * H.diagonal().maxCoeff());
    bool accepted = false;
    double c_new = c;
    while (lambda < 1e12) {
      Eigen::MatrixXd Hd = H;
      Hd.diagonal() += lambda * D;
      const Eigen::VectorXd dx = Hd.ldlt().solve(-g);
      const Params y = applyStep(x, dx, estimate_k);
      c_new = dx.allFinite() ? cost(y, q, uv_um, pixel_um) : c;
      if (std::isfinite(c_new) && c_new < c) {
        x = y;
        accepted = true;
        lambda = std::max(lambda / 10.0, 1e-12);
        break;
      }
      lambda *= 10.0;
    }
    if (!accepted) {
      break;
    }
    ++iterations;
    const bool converged = c - c_new <= 1e-12 * c;
    c = c_new;
    if (converged) {
      break;
    }
  }
  return iterations;
}

/// The reported parameters (M, kappa1, alpha, beta, gamma in degrees, t of the world origin) of
/// working-frame parameters x (world points p = Q q + centroid).
Eigen::Matrix<double, 7, 1> reported(const Params& x, const Eigen::Matrix3d& Q,
                                     const Eigen::Vector3d& centroid) {
  const Eigen::Matrix3d R = x.R * Q.transpose();
  const Eigen::Vector3d a = anglesFromRotation(R) / kDeg;
  const Eigen::Vector2d t = x.t - R.topRows<2>() * centroid;
  Eigen::Matrix<double, 7, 1> out;
  out << x.M, x.k, a(0), a(1), a(2), t(0), t(1);
  return out;
}

/// The covariance of the refined parameters propagated to the reported ones (ParameterUncertainty).
std::optional<ParameterUncertainty> uncertaintyOf(const Params& x,
                                                  const std::vector<Eigen::Vector3d>& q,
                                                  const std::vector<Eigen::Vector2d>& uv_um,
                                                  double pixel_um, bool estimate_k,
                                                  const Eigen::Matrix3d& Q,
                                                  const Eigen::Vector3d& centroid) {
  Eigen::MatrixXd J;
  Eigen::VectorXd r;
  residualJacobian(x, q, uv_um, pixel_um, estimate_k, J, r);
  const auto np = J.cols();
  const auto dof = J.rows() - np;
  if (dof <= 0 || !J.allFinite()) {
    return std::nullopt;
  }
  const double s2 = r.squaredNorm() / static_cast<double>(dof);
  // Scaled for conditioning: H = S (S^-1 J^T J S^-1) S with S the columns' norms.
  Eigen::VectorXd cn = J.colwise().norm().transpose();
  Eigen::MatrixXd cov = Eigen::MatrixXd::Constant(np, np, 0.0);
  bool observed = (cn.array() > 0.0).all();
  if (observed) {
    const Eigen::MatrixXd Js = J * cn.cwiseInverse().asDiagonal();
    Eigen::JacobiSVD<Eigen::MatrixXd> svd(Js, Eigen::ComputeThinU | Eigen::ComputeThinV);
    const Eigen::VectorXd sv = svd.singularValues();
    observed = sv(np - 1) > 1e-10 * sv(0);
    if (observed) {
      const Eigen::MatrixXd Vs = svd.matrixV() * sv.cwiseInverse().asDiagonal();
      const Eigen::VectorXd ci = cn.cwiseInverse();
      const Eigen::MatrixXd inner = Vs * Vs.transpose();
      cov = s2 * (ci.asDiagonal() * inner * ci.asDiagonal());
    }
  }
  // d(reported) / d(increment) by central differences (steps of about 1e-6 of each parameter's
  // scale: M, kappa1 near zero, radians, um).
  Eigen::MatrixXd D(7, np);
  for (Eigen::Index c = 0; c < np; ++c) {
    Eigen::VectorXd h = Eigen::VectorXd::Zero(np);
    const double step = cn(c) > 0.0 ? 1e-4 / cn(c) : 1e-6;  // ~1e-4 px of change
    h(c) = step;
    Eigen::Matrix<double, 7, 1> d = (reported(applyStep(x, h, estimate_k), Q, centroid) -
                                     reported(applyStep(x, -h, estimate_k), Q, centroid));
    for (int a = 2; a <= 4; ++a) {
      d(a) = std::remainder(d(a), 360.0);
    }
    D.col(c) = d / (2.0 * step);
  }
  ParameterUncertainty u;
  u.sigma_px = std::sqrt(s2);
  Eigen::Matrix<double, 7, 1> sd;
  if (observed) {
    const Eigen::MatrixXd C = D * cov * D.transpose();
    sd = C.diagonal().cwiseMax(0.0).cwiseSqrt();
  } else {
    sd.setConstant(std::numeric_limits<double>::infinity());
  }
  if (!estimate_k) {
    sd(1) = 0.0;
  }
  u.M = sd(0);
  u.kappa1_per_um2 = sd(1);
  u.alpha_deg = sd(2);
  u.beta_deg = sd(3);
  u.gamma_deg = sd(4);
  u.tx_um = sd(5);
  u.ty_um = sd(6);
  return u;
}

Expected<double> field(const nlohmann::json& j, const char* key) {
  const std::string who = "weak-perspective model: ";
  if (!j.contains(key)) {
    return makeError(ErrorCode::InvalidArgument, who + "missing field \"" + key + "\"");
  }
  const nlohmann::json& v = j.at(key);
  if (!v.is_number()) {
    return makeError(ErrorCode::InvalidArgument,
                     who + "field \"" + key + "\" is not a number (" + v.dump() + ")");
  }
  const double d = v.get<double>();
  if (!std::isfinite(d)) {
    return makeError(ErrorCode::InvalidArgument,
                     who + "field \"" + key + "\" = " + formatNumber(d) + " is not finite");
  }
  return d;
}

}  // namespace

// ---- the model ---------------------------------------------------------------------------------

Eigen::Vector2d WeakPerspectiveModel::projectPx(const Eigen::Vector3d& world_um) const {
  const PointProjection pp = projectPoint(M, kappa1_per_um2, R, {tx_um, ty_um}, world_um);
  if (!pp.ok) {
    return Eigen::Vector2d::Constant(std::numeric_limits<double>::quiet_NaN());
  }
  return Eigen::Vector2d(cx_px, cy_px) + pp.u / pixel_um;
}

Eigen::Vector2d WeakPerspectiveModel::undistortUm(const Eigen::Vector2d& image_px) const {
  const Eigen::Vector2d u = (image_px - Eigen::Vector2d(cx_px, cy_px)) * pixel_um;
  return u * (1.0 + kappa1_per_um2 * u.squaredNorm());
}

Eigen::Matrix<double, 2, 3> WeakPerspectiveModel::jacobianPxPerUm(
    const Eigen::Vector3d& world_um) const {
  const PointProjection pp = projectPoint(M, kappa1_per_um2, R, {tx_um, ty_um}, world_um);
  if (!pp.ok) {
    return Eigen::Matrix<double, 2, 3>::Constant(std::numeric_limits<double>::quiet_NaN());
  }
  // du = A^-1 du', du' = M R[0:2, :] dp.
  return (M / pixel_um) * pp.Ainv * R.topRows<2>();
}

Eigen::Vector3d WeakPerspectiveModel::anglesDeg() const {
  return anglesFromRotation(R) / kDeg;
}

nlohmann::json WeakPerspectiveModel::toJson() const {
  const Eigen::Vector3d a = anglesDeg();
  nlohmann::json rows = nlohmann::json::array();
  for (int i = 0; i < 3; ++i) {
    rows.push_back({R(i, 0), R(i, 1), R(i, 2)});
  }
  return {{"M", M},
          {"kappa1_per_um2", kappa1_per_um2},
          {"alpha_deg", a(0)},
          {"beta_deg", a(1)},
          {"gamma_deg", a(2)},
          {"tx_um", tx_um},
          {"ty_um", ty_um},
          {"pixel_um", pixel_um},
          {"cx_px", cx_px},
          {"cy_px", cy_px},
          {"R", rows}};
}

Expected<WeakPerspectiveModel> WeakPerspectiveModel::fromJson(const nlohmann::json& j) {
  const std::string who = "weak-perspective model: ";
  if (!j.is_object()) {
    return makeError(ErrorCode::InvalidArgument, who + "not a JSON object (" + j.dump() + ")");
  }
  WeakPerspectiveModel m;
  const std::pair<const char*, double*> scalars[] = {{"M", &m.M},
                                                     {"kappa1_per_um2", &m.kappa1_per_um2},
                                                     {"tx_um", &m.tx_um},
                                                     {"ty_um", &m.ty_um},
                                                     {"pixel_um", &m.pixel_um},
                                                     {"cx_px", &m.cx_px},
                                                     {"cy_px", &m.cy_px}};
  for (const auto& [key, dst] : scalars) {
    auto v = field(j, key);
    if (!v) {
      return v.error();
    }
    *dst = *v;
  }
  for (const auto& [key, v] : {std::pair{"M", m.M}, std::pair{"pixel_um", m.pixel_um}}) {
    if (!(v > 0.0)) {
      return makeError(ErrorCode::InvalidArgument,
                       who + "field \"" + key + "\" = " + formatNumber(v) + " must be > 0");
    }
  }
  if (j.contains("R")) {
    const nlohmann::json& r = j.at("R");
    const bool shaped =
        r.is_array() && r.size() == 3 && std::all_of(r.begin(), r.end(), [](auto& row) {
          return row.is_array() && row.size() == 3 &&
                 std::all_of(row.begin(), row.end(), [](auto& e) { return e.is_number(); });
        });
    if (!shaped) {
      return makeError(ErrorCode::InvalidArgument,
                       who + "field \"R\" is not a 3x3 array of numbers (" + r.dump() + ")");
    }
    for (int a = 0; a < 3; ++a) {
      for (int b = 0; b < 3; ++b) {
        m.R(a, b) = r[a][b].get<double>();
      }
    }
    const double orth = (m.R * m.R.transpose() - Eigen::Matrix3d::Identity()).norm();
    const double det = m.R.determinant();
    if (!m.R.allFinite() || !(orth < 1e-6) || !(det > 0.0)) {
      return makeError(ErrorCode::InvalidArgument,
                       who + "field \"R\" is not a rotation (|R R^T - I| = " + formatNumber(orth) +
                           ", det = " + formatNumber(det) + ")");
    }
  } else {
    Eigen::Vector3d a;
    int i = 0;
    for (const char* key : {"alpha_deg", "beta_deg", "gamma_deg"}) {
      auto v = field(j, key);
      if (!v) {
        return makeError(ErrorCode::InvalidArgument,
                         v.error().message() + " (and there is no \"R\")");
      }
      a(i++) = *v;
    }
    m.R = rotationFromAngles(a(0) * kDeg, a(1) * kDeg, a(2) * kDeg);
  }
  return m;
}

nlohmann::json ParameterUncertainty::toJson() const {
  auto num = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  return {{"M", num(M)},
          {"kappa1_per_um2", num(kappa1_per_um2)},
          {"alpha_deg", num(alpha_deg)},
          {"beta_deg", num(beta_deg)},
          {"gamma_deg", num(gamma_deg)},
          {"tx_um", num(tx_um)},
          {"ty_um", num(ty_um)},
          {"sigma_px", num(sigma_px)}};
}

nlohmann::json CalibrationResult::toJson() const {
  return {{"model", model.toJson()},
          {"uncertainty", uncertainty ? uncertainty->toJson() : nlohmann::json()},
          {"reprojection",
           {{"mean_px", reprojection.mean_px},
            {"std_px", reprojection.std_px},
            {"max_px", reprojection.max_px},
            {"rms_px", reprojection.rms_px},
            {"errors_px", reprojection.errors_px}}},
          {"coplanar", coplanar},
          {"iterations", iterations},
          {"condition_number", condition_number}};
}

ReprojectionStats reprojectionErrors(const WeakPerspectiveModel& model,
                                     const std::vector<Correspondence>& points) {
  ReprojectionStats s;
  if (points.empty()) {
    return s;
  }
  double sum = 0.0, sum2 = 0.0;
  for (const Correspondence& c : points) {
    const double e = (model.projectPx(c.world_um) - c.image_px).norm();
    s.errors_px.push_back(e);
    sum += e;
    sum2 += e * e;
    s.max_px = std::isnan(e) ? e : std::max(s.max_px, e);
  }
  const auto n = static_cast<double>(points.size());
  s.mean_px = sum / n;
  s.rms_px = std::sqrt(sum2 / n);
  s.std_px = std::sqrt(std::max(0.0, sum2 / n - s.mean_px * s.mean_px));
  return s;
}

// ---- calibration -------------------------------------------------------------------------------

Expected<CalibrationResult> calibrateWeakPerspective(const std::vector<Correspondence>& points,
                                                     const CalibrationOptions& options) {
  const double pixel = options.pixel_um;
  if (!std::isfinite(pixel) || pixel <= 0.0) {
    return invalid("pixel_um = " + formatNumber(pixel) + " must be a finite number > 0");
  }
  if (!std::isfinite(options.cx_px) || !std::isfinite(options.cy_px)) {
    return invalid("the image centre (" + formatNumber(options.cx_px) + ", " +
                   formatNumber(options.cy_px) + ") px is not finite");
  }
  if (!std::isfinite(options.coplanar_tolerance_um) || options.coplanar_tolerance_um < 0.0) {
    return invalid("coplanar_tolerance_um = " + formatNumber(options.coplanar_tolerance_um) +
                   " must be finite and >= 0");
  }
  if (options.prior_R) {
    const Eigen::Matrix3d& P = *options.prior_R;
    const double orth = (P * P.transpose() - Eigen::Matrix3d::Identity()).norm();
    if (!P.allFinite() || !(orth < 1e-6) || !(P.determinant() > 0.0)) {
      return invalid("prior_R is not a rotation (|R R^T - I| = " + formatNumber(orth) +
                     ", det = " + formatNumber(P.determinant()) + ")");
    }
  }
  const auto n = static_cast<Eigen::Index>(points.size());
  if (n < 6) {
    return invalid("needs at least 6 correspondences, got " + std::to_string(n));
  }
  for (Eigen::Index i = 0; i < n; ++i) {
    const Correspondence& c = points[static_cast<std::size_t>(i)];
    if (!c.world_um.allFinite()) {
      return invalid("correspondence " + std::to_string(i) + ": world_um = " + vec(c.world_um) +
                     " is not finite");
    }
    if (!c.image_px.allFinite()) {
      return invalid("correspondence " + std::to_string(i) + ": image_px = " + vec(c.image_px) +
                     " is not finite");
    }
  }

  // World geometry: centroid, spread, best-fit plane.
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const Correspondence& c : points) {
    centroid += c.world_um;
  }
  centroid /= static_cast<double>(n);
  Eigen::MatrixXd D(n, 3);
  for (Eigen::Index i = 0; i < n; ++i) {
    D.row(i) = (points[static_cast<std::size_t>(i)].world_um - centroid).transpose();
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> wsvd(D, Eigen::ComputeThinV);
  const Eigen::Vector3d wsv = wsvd.singularValues() / std::sqrt(static_cast<double>(n));
  if (!(wsv(0) > 0.0)) {
    return invalid("all " + std::to_string(n) + " world points coincide at " + vec(centroid) +
                   " um");
  }
  // A world point given twice (a station measured again, a feature indexed twice) is refused: the
  // two observations would weigh one point double, and a second image position of one world point
  // is a mislocation or a mix-up.
  {
    double extent = 0.0;
    for (const Correspondence& c : points) {
      extent = std::max(extent, (c.world_um - points.front().world_um).cwiseAbs().maxCoeff());
    }
    const double same = std::max(1e-9, 1e-9 * extent);
    for (Eigen::Index i = 0; i < n; ++i) {
      for (Eigen::Index j = i + 1; j < n; ++j) {
        const auto a = static_cast<std::size_t>(i), b = static_cast<std::size_t>(j);
        if ((points[a].world_um - points[b].world_um).cwiseAbs().maxCoeff() <= same) {
          return invalid("correspondences " + std::to_string(i) + " and " + std::to_string(j) +
                         " repeat the world point " + vec(points[a].world_um) + " um (seen at " +
                         vec(points[a].image_px) + " and " + vec(points[b].image_px) + " px)");
        }
      }
    }
  }

  if (wsv(1) <= 1e-9 * wsv(0)) {
    return invalid("the " + std::to_string(n) + " world points are collinear (RMS spread " +
                   formatNumber(wsv(0)) + " um along their line, " + formatNumber(wsv(1)) +
                   " um across it)");
  }
  const Eigen::Vector3d normal = wsvd.matrixV().col(2);
  const double out_of_plane = (D * normal).cwiseAbs().maxCoeff();
  const bool coplanar = out_of_plane <= options.coplanar_tolerance_um;
  if (!coplanar && n < 7) {
    return invalid(std::to_string(n) + " points off one plane (by up to " +
                   formatNumber(out_of_plane) +
                   " um): the 3-D radial alignment constraint has 8 unknowns up to scale and "
                   "needs at least 7 points");
  }

  // Image points in sensor um relative to the centre; refuse a line through the centre.
  std::vector<Eigen::Vector2d> uv(static_cast<std::size_t>(n));
  Eigen::Matrix2d S = Eigen::Matrix2d::Zero();
  for (Eigen::Index i = 0; i < n; ++i) {
    const auto k = static_cast<std::size_t>(i);
    uv[k] = (points[k].image_px - Eigen::Vector2d(options.cx_px, options.cy_px)) * pixel;
    S += uv[k] * uv[k].transpose();
  }
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> es(S);
  const double l_min = std::max(0.0, es.eigenvalues()(0)), l_max = es.eigenvalues()(1);
  if (!(l_max > 0.0)) {
    return invalid("all " + std::to_string(n) + " points are observed at the image centre (" +
                   formatNumber(options.cx_px) + ", " + formatNumber(options.cy_px) + ") px");
  }
  if (std::sqrt(l_min / l_max) < 1e-6) {
    const Eigen::Vector2d dir = es.eigenvectors().col(1), across = es.eigenvectors().col(0);
    double worst = 0.0;
    for (const Eigen::Vector2d& p : uv) {
      worst = std::max(worst, std::abs(across.dot(p)) / pixel);
    }
    return invalid("all " + std::to_string(n) +
                   " image points lie on one line through the image centre (direction " +
                   formatNumber(std::atan2(dir(1), dir(0)) / kDeg) + " deg, farthest " +
                   formatNumber(worst) +
                   " px from it): the radial alignment constraint is degenerate");
  }

  // Working frame: coplanar points in the plane's own frame, others centred on the centroid.
  const Eigen::Matrix3d Q = coplanar ? planeFrame(normal) : Eigen::Matrix3d::Identity();
  std::vector<Eigen::Vector3d> q(static_cast<std::size_t>(n));
  double sw2 = 0.0;
  for (Eigen::Index i = 0; i < n; ++i) {
    const auto k = static_cast<std::size_t>(i);
    q[k] = Q.transpose() * (points[k].world_um - centroid);
    sw2 += q[k].squaredNorm();
  }
  const double s_w = std::sqrt(sw2 / static_cast<double>(n));
  const double s_i = std::sqrt(S.trace() / static_cast<double>(n));

  // Step 1: radial alignment, u n - v m = 0 with (m, n) = R[0:2, :] q + t, as a homogeneous
  // system in L = (r1, t_x, r2, t_y) (r1, r2 the first two rows; 2 columns each when coplanar),
  // coordinates normalized (world by s_w, image by s_i) for conditioning.
  const int nr = coplanar ? 2 : 3;  // columns of R that matter
  const int nu = 2 * (nr + 1);
  Eigen::MatrixXd A(n, nu);
  for (Eigen::Index i = 0; i < n; ++i) {
    const auto k = static_cast<std::size_t>(i);
    const Eigen::Vector3d a = q[k] / s_w;
    const double un = uv[k](0) / s_i, vn = uv[k](1) / s_i;
    for (int c = 0; c < nr; ++c) {
      A(i, c) = -vn * a(c);
      A(i, nr + 1 + c) = un * a(c);
    }
    A(i, nr) = -vn;
    A(i, nu - 1) = un;
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> rsvd(A, Eigen::ComputeFullV);
  const Eigen::VectorXd rsv = rsvd.singularValues();
  if (rsv.size() < nu - 1 || !(rsv(nu - 2) > 1e-10 * rsv(0))) {
    return invalid("the radial alignment system is rank-deficient (singular values " + vec(rsv) +
                   "): the points do not constrain the rotation");
  }
  Eigen::VectorXd L = rsvd.matrixV().col(nu - 1);
  // Sign: (m, n) must point the same way as (u, v), i.e. M > 0.
  double agreement = 0.0;
  for (Eigen::Index i = 0; i < n; ++i) {
    const auto k = static_cast<std::size_t>(i);
    const Eigen::Vector3d a = q[k] / s_w;
    double m = L(nr), nn = L(nu - 1);
    for (int c = 0; c < nr; ++c) {
      m += L(c) * a(c);
      nn += L(nr + 1 + c) * a(c);
    }
    agreement += uv[k](0) * m + uv[k](1) * nn;
  }
  if (agreement < 0.0) {
    L = -L;
  }

  Params x;
  Eigen::Matrix3d chosen_branch = Eigen::Matrix3d::Identity();  // working frame (coplanar)
  double scale = 0.0;
  if (coplanar) {
    Eigen::Matrix2d B;
    B << L(0), L(1), L(3), L(4);
    auto sr = scaledRotationFromBlock(B / s_w);
    if (!sr) {
      return invalid(sr.error().message());
    }
    scale = sr->scale;
    x.R = sr->R;  // r13 >= 0 in the plane's frame (4.15)
    if (options.prior_R) {
      const double d = (sr->R * Q.transpose() - *options.prior_R).norm();
      const double dm = (sr->R_mirrored * Q.transpose() - *options.prior_R).norm();
      if (dm < d) {
        x.R = sr->R_mirrored;
      }
    }
    chosen_branch = x.R;
    x.t = Eigen::Vector2d(L(2), L(5)) / scale;
  } else {
    Eigen::Matrix<double, 2, 3> B;
    B << L(0), L(1), L(2), L(4), L(5), L(6);
    auto sr = scaledRotationFromRows(B / s_w);
    if (!sr) {
      return invalid(sr.error().message());
    }
    scale = sr->scale;
    x.R = sr->R;
    x.t = Eigen::Vector2d(L(3), L(7)) / scale;
  }

  // Step 2: M and kappa1, two equations per point: M m - kappa1 u r^2 = u, M n - kappa1 v r^2 = v.
  {
    Eigen::MatrixXd G(2 * n, 2);
    Eigen::VectorXd y(2 * n);
    for (Eigen::Index i = 0; i < n; ++i) {
      const auto k = static_cast<std::size_t>(i);
      const Eigen::Vector2d mn = x.R.topRows<2>() * q[k] + x.t;
      const double r2 = uv[k].squaredNorm();
      G.row(2 * i) << mn(0), -uv[k](0) * r2;
      G.row(2 * i + 1) << mn(1), -uv[k](1) * r2;
      y.segment<2>(2 * i) = uv[k];
    }
    if (options.estimate_distortion) {
      const Eigen::Vector2d cn = G.colwise().norm().transpose().cwiseMax(1e-300);
      const Eigen::Vector2d w =
          (G * cn.cwiseInverse().asDiagonal()).colPivHouseholderQr().solve(y).cwiseQuotient(cn);
      x.M = w(0);
      x.k = w(1);
    } else {
      x.M = G.col(0).dot(y) / G.col(0).squaredNorm();
      x.k = 0.0;
    }
  }
  if (!std::isfinite(x.M) || x.M <= 0.0 || !std::isfinite(x.k)) {
    return invalid("the least-squares magnification M = " + formatNumber(x.M) +
                   " (kappa1 = " + formatNumber(x.k) + " /um^2) is not a positive finite number");
  }

  // Step 3: refinement; coplanar points keep the tilt branch chosen in step 1 (the cost is
  // symmetric between the two, so a step through zero tilt is undone by mirroring back).
  CalibrationResult result;
  if (options.refine) {
    result.iterations = refine(x, q, uv, pixel, options.estimate_distortion);
    if (coplanar) {
      const Eigen::Vector2d tilt(x.R(0, 2), x.R(1, 2));
      const Eigen::Vector2d tilt0(chosen_branch(0, 2), chosen_branch(1, 2));
      if (tilt.dot(tilt0) < 0.0) {
        x.R = mirrorTilt(x.R);
      }
    }
    result.uncertainty = uncertaintyOf(x, q, uv, pixel, options.estimate_distortion, Q, centroid);
  }

  // Back to the world frame: x_o = R_w Q^T (p - c) + t_w = R p + (t_w - R[0:2, :] c).
  WeakPerspectiveModel& m = result.model;
  m.M = x.M;
  m.kappa1_per_um2 = x.k;
  m.R = x.R * Q.transpose();
  const Eigen::Vector2d t = x.t - m.R.topRows<2>() * centroid;
  m.tx_um = t(0);
  m.ty_um = t(1);
  m.pixel_um = pixel;
  m.cx_px = options.cx_px;
  m.cy_px = options.cy_px;
  result.coplanar = coplanar;
  result.condition_number = rsv(0) / rsv(nu - 2);
  result.reprojection = reprojectionErrors(m, points);
  return result;
}

// ---- outliers ----------------------------------------------------------------------------------

std::string OutlierRule::describe() const {
  return "a point whose reprojection error exceeds max(" + formatNumber(min_px) + " px, " +
         formatNumber(factor) +
         " x the median error) of the model fitted to the better half of the points is set aside, "
         "then, on the model of the rest, the worst point over that limit is dropped one at a "
         "time and the model solved again; more than " +
         formatNumber(std::round(max_fraction * 1000.0) / 10.0) + " % of the points dropped fails";
}

Expected<RobustCalibration> calibrateRejectingOutliers(const std::vector<Correspondence>& points,
                                                       const CalibrationOptions& options,
                                                       const OutlierRule& rule) {
  if (!(rule.factor >= 1.0) || !(rule.min_px >= 0.0) || !std::isfinite(rule.min_px) ||
      !std::isfinite(rule.factor) || !(rule.max_fraction >= 0.0 && rule.max_fraction < 1.0)) {
    return invalid("outlier rule: factor = " + formatNumber(rule.factor) +
                   " (>= 1), min_px = " + formatNumber(rule.min_px) +
                   " (>= 0), max_fraction = " + formatNumber(rule.max_fraction) + " (in [0, 1))");
  }
  RobustCalibration out;
  out.used.resize(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) {
    out.used[i] = i;
  }
  std::vector<Correspondence> kept = points;
  auto cal = calibrateWeakPerspective(kept, options);
  if (!cal) {
    return cal.error();
  }
  const auto max_dropped =
      static_cast<std::size_t>(std::floor(rule.max_fraction * static_cast<double>(points.size())));
  auto tooMany = [&](double error_px, double limit_px) {
    return invalid(std::to_string(out.outliers.size()) + " of " + std::to_string(points.size()) +
                   " points are outliers (at most " + std::to_string(max_dropped) +
                   " may be; the last " + formatNumber(std::round(error_px * 1000.0) / 1000.0) +
                   " px off, limit " + formatNumber(std::round(limit_px * 1000.0) / 1000.0) +
                   " px): the feature was mislocated, not a few points disturbed (rule: " +
                   rule.describe() + ")");
  };
  auto finite = [](double e) {
    return std::isnan(e) ? std::numeric_limits<double>::infinity() : e;
  };
  auto median = [&](const std::vector<double>& err, const std::vector<std::size_t>& of) {
    std::vector<double> e;
    for (std::size_t i : of) {
      e.push_back(finite(err[i]));
    }
    std::nth_element(e.begin(), e.begin() + static_cast<long>(e.size() / 2), e.end());
    return e[e.size() / 2];
  };
  // A robust start: the model of the half of the points it fits best (three concentration steps,
  // as least trimmed squares does). A least-squares fit to every point is pulled by the outliers
  // themselves (a third of the points thrown off inflates every error, and the median with them);
  // the half-fit is not. Points off it by more than the rule's limit are set aside, the model is
  // solved on the rest, and those of them the new model predicts within the limit come back.
  const std::size_t h = points.size() / 2 + 1;
  if (h >= 8) {
    std::vector<std::size_t> all(points.size());
    for (std::size_t i = 0; i < all.size(); ++i) {
      all[i] = i;
    }
    WeakPerspectiveModel half = cal->model;
    for (int step = 0; step < 3; ++step) {
      const ReprojectionStats st = reprojectionErrors(half, points);
      std::vector<std::size_t> order = all;
      std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
        return finite(st.errors_px[a]) < finite(st.errors_px[b]);
      });
      std::vector<Correspondence> best;
      for (std::size_t k = 0; k < h; ++k) {
        best.push_back(points[order[k]]);
      }
      auto c = calibrateWeakPerspective(best, options);
      if (!c) {
        break;  // the best half is degenerate (one row of a grid): keep the plain rule
      }
      half = c->model;
    }
    const ReprojectionStats sh = reprojectionErrors(half, points);
    const double limit_h = std::max(rule.min_px, rule.factor * median(sh.errors_px, all));
    std::vector<Correspondence> rest;
    for (std::size_t i = 0; i < points.size(); ++i) {
      if (!(finite(sh.errors_px[i]) > limit_h)) {
        rest.push_back(points[i]);
      }
    }
    if (rest.size() < points.size()) {
      if (auto c = calibrateWeakPerspective(rest, options)) {
        const ReprojectionStats sr = reprojectionErrors(c->model, points);
        std::vector<std::size_t> rest_idx;
        for (std::size_t i = 0; i < points.size(); ++i) {
          if (!(finite(sh.errors_px[i]) > limit_h)) {
            rest_idx.push_back(i);
          }
        }
        const double limit_r = std::max(rule.min_px, rule.factor * median(sr.errors_px, rest_idx));
        std::vector<std::size_t> off;
        for (std::size_t i = 0; i < points.size(); ++i) {
          if (finite(sr.errors_px[i]) > limit_r) {
            off.push_back(i);
          }
        }
        std::sort(off.begin(), off.end(), [&](std::size_t a, std::size_t b) {
          return finite(sr.errors_px[a]) > finite(sr.errors_px[b]);
        });
        for (std::size_t i : off) {
          out.outliers.push_back(i);
          out.outlier_errors_px.push_back(sr.errors_px[i]);
        }
        if (out.outliers.size() > max_dropped) {
          return tooMany(sr.errors_px[off.back()], limit_r);
        }
        if (!off.empty()) {
          out.used.clear();
          kept.clear();
          for (std::size_t i = 0; i < points.size(); ++i) {
            if (std::find(off.begin(), off.end(), i) == off.end()) {
              out.used.push_back(i);
              kept.push_back(points[i]);
            }
          }
          cal = calibrateWeakPerspective(kept, options);
          if (!cal) {
            return invalid("without the " + std::to_string(out.outliers.size()) +
                           " outliers: " + cal.error().message());
          }
        }
      }
    }
  }
  while (true) {
    const std::vector<double>& err = cal->reprojection.errors_px;
    std::vector<double> e = err;
    std::nth_element(e.begin(), e.begin() + static_cast<long>(e.size() / 2), e.end());
    const double limit = std::max(rule.min_px, rule.factor * e[e.size() / 2]);
    const auto worst =
        static_cast<std::size_t>(std::max_element(err.begin(), err.end()) - err.begin());
    if (!(err[worst] > limit)) {
      break;
    }
    out.outliers.push_back(out.used[worst]);
    out.outlier_errors_px.push_back(err[worst]);
    out.used.erase(out.used.begin() + static_cast<long>(worst));
    kept.erase(kept.begin() + static_cast<long>(worst));
    if (out.outliers.size() > max_dropped) {
      return tooMany(err[worst], limit);
    }
    cal = calibrateWeakPerspective(kept, options);
    if (!cal) {
      return invalid("without the " + std::to_string(out.outliers.size()) +
                     " outliers: " + cal.error().message());
    }
  }
  out.result = std::move(*cal);
  return out;
}

nlohmann::json correspondencesJson(const RobustCalibration& robust,
                                   const std::vector<Correspondence>& fitted,
                                   const std::vector<Correspondence>& heldout) {
  const WeakPerspectiveModel& model = robust.result.model;
  nlohmann::json corr = nlohmann::json::array();
  auto add = [&](const Correspondence& p, const char* role) {
    const Eigen::Vector2d pred = model.projectPx(p.world_um);
    corr.push_back({{"world_um", {p.world_um.x(), p.world_um.y(), p.world_um.z()}},
                    {"image_px", {p.image_px.x(), p.image_px.y()}},
                    {"predicted_px", {pred.x(), pred.y()}},
                    {"role", role}});
  };
  for (std::size_t i = 0; i < fitted.size(); ++i) {
    const bool out =
        std::find(robust.outliers.begin(), robust.outliers.end(), i) != robust.outliers.end();
    add(fitted[i], out ? "outlier" : "used");
  }
  for (const Correspondence& p : heldout) {
    add(p, "heldout");
  }
  return corr;
}

}  // namespace umanip::calib
