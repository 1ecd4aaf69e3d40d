// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/estimation/MembraneModel.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

#include <Eigen/Dense>

#include "devices/api/Checks.h"

namespace umanip::est {

const std::array<const char*, 4> kMembraneParamNames = {"m", "b", "k1", "k2"};

namespace {

constexpr const char* kWho = "membrane";

Status bad(const std::string& what) {
  return makeError(ErrorCode::InvalidArgument, std::string(kWho) + ": " + what);
}

Status checkSeries(const char* name, const std::vector<double>& s) {
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (!std::isfinite(s[i])) {
      return bad(std::string(name) + "[" + std::to_string(i) + "]=" + formatNumber(s[i]) +
                 " is not finite");
    }
  }
  return {};
}

/// pinv of the Vandermonde matrix of a window of w samples evaluated at sample `at` (0..w-1):
/// (order+1) x w; row c gives the coefficient of tau^c (tau in samples from `at`).
Eigen::MatrixXd windowWeights(int w, int order, int at) {
  Eigen::MatrixXd A(w, order + 1);
  for (int k = 0; k < w; ++k) {
    const double tau = k - at;
    double p = 1.0;
    for (int c = 0; c <= order; ++c) {
      A(k, c) = p;
      p *= tau;
    }
  }
  return A.completeOrthogonalDecomposition().pseudoInverse();
}

}  // namespace

Status checkLocalPolyOptions(const LocalPolyOptions& o) {
  if (o.order < 2 || o.order > 5) {
    return bad("derivative order=" + std::to_string(o.order) +
               " must be in [2, 5] (x'' needs at least a parabola)");
  }
  if (o.half_window < 1 || 2 * o.half_window + 1 <= o.order + 1) {
    return bad("derivative half_window=" + std::to_string(o.half_window) +
               " must be >= 1 and leave more than order+1=" + std::to_string(o.order + 1) +
               " samples in the window");
  }
  return {};
}

Expected<Kinematics> differentiate(const std::vector<double>& x_um, double rate_hz,
                                   const LocalPolyOptions& o) {
  if (Status s = checkLocalPolyOptions(o); !s) {
    return s;
  }
  if (!std::isfinite(rate_hz) || rate_hz <= 0.0) {
    return bad("rate_hz=" + formatNumber(rate_hz) + " must be finite and > 0");
  }
  if (Status s = checkSeries("x_um", x_um); !s) {
    return s;
  }
  const int w = 2 * o.half_window + 1;
  const int n = static_cast<int>(x_um.size());
  if (n < w) {
    return bad("x_um has " + std::to_string(n) + " samples, fewer than the derivative window of " +
               std::to_string(w));
  }
  std::vector<Eigen::MatrixXd> weights;
  weights.reserve(static_cast<std::size_t>(w));
  for (int at = 0; at < w; ++at) {
    weights.push_back(windowWeights(w, o.order, at));
  }
  Kinematics k;
  k.v_um_s.resize(x_um.size());
  k.a_um_s2.resize(x_um.size());
  for (int i = 0; i < n; ++i) {
    const int start = std::clamp(i - o.half_window, 0, n - w);
    const Eigen::MatrixXd& W = weights[static_cast<std::size_t>(i - start)];
    double c1 = 0.0, c2 = 0.0;
    for (int j = 0; j < w; ++j) {
      const double xj = x_um[static_cast<std::size_t>(start + j)];
      c1 += W(1, j) * xj;
      c2 += W(2, j) * xj;
    }
    k.v_um_s[static_cast<std::size_t>(i)] = c1 * rate_hz;
    k.a_um_s2[static_cast<std::size_t>(i)] = 2.0 * c2 * rate_hz * rate_hz;
  }
  return k;
}

std::pair<double, double> derivativeNoiseGain(const LocalPolyOptions& o, double rate_hz) {
  const int w = 2 * o.half_window + 1;
  const Eigen::MatrixXd W = windowWeights(w, o.order, o.half_window);
  return {W.row(1).norm() * rate_hz, 2.0 * W.row(2).norm() * rate_hz * rate_hz};
}

Eigen::Vector4d membraneRegressor(double x_um, double v_um_s, double a_um_s2) {
  return {a_um_s2, v_um_s, x_um, x_um * x_um * x_um};
}

double predictForce(const MembraneParams& p, double x_um, double v_um_s, double a_um_s2) {
  return membraneRegressor(x_um, v_um_s, a_um_s2).dot(p.vector());
}

Expected<MembraneFit> fitMembrane(const std::vector<double>& force_uN,
                                  const std::vector<double>& x_um, double rate_hz,
                                  const std::vector<bool>& use, const MembraneFitOptions& o) {
  if (force_uN.size() != x_um.size()) {
    return bad("force_uN has " + std::to_string(force_uN.size()) + " samples but x_um has " +
               std::to_string(x_um.size()));
  }
  if (!use.empty() && use.size() != x_um.size()) {
    return bad("use has " + std::to_string(use.size()) + " entries but the series have " +
               std::to_string(x_um.size()) + " samples");
  }
  if (o.min_samples < 4) {
    return bad("min_samples=" + std::to_string(o.min_samples) + " must be >= 4 (four parameters)");
  }
  if (o.min_support < 0) {
    return bad("min_support=" + std::to_string(o.min_support) + " must be >= 0");
  }
  if (!std::isfinite(o.min_independence) || o.min_independence < 0.0 || o.min_independence >= 1.0) {
    return bad("min_independence=" + formatNumber(o.min_independence) + " must be in [0, 1)");
  }
  if (!std::isfinite(o.min_snr) || o.min_snr < 0.0) {
    return bad("min_snr=" + formatNumber(o.min_snr) + " must be finite and >= 0");
  }
  if (!std::isfinite(o.position_noise_um) || o.position_noise_um < 0.0) {
    return bad("position_noise_um=" + formatNumber(o.position_noise_um) +
               " must be finite and >= 0");
  }
  if (Status s = checkSeries("force_uN", force_uN); !s) {
    return s;
  }
  auto kin = differentiate(x_um, rate_hz, o.derivative);
  if (!kin) {
    return kin.error();
  }
  if (o.raw_differences) {
    for (std::size_t i = 0; i < x_um.size(); ++i) {
      kin->v_um_s[i] = i > 0 ? (x_um[i] - x_um[i - 1]) * rate_hz : 0.0;
      kin->a_um_s2[i] =
          i > 1 ? (x_um[i] - 2.0 * x_um[i - 1] + x_um[i - 2]) * rate_hz * rate_hz : 0.0;
    }
  }
  std::vector<Eigen::Index> rows;
  for (std::size_t i = 0; i < x_um.size(); ++i) {
    if (use.empty() || use[i]) {
      rows.push_back(static_cast<Eigen::Index>(i));
    }
  }
  const auto n = static_cast<Eigen::Index>(rows.size());
  if (n < o.min_samples) {
    return bad(std::to_string(n) +
               " samples used, fewer than min_samples=" + std::to_string(o.min_samples));
  }
  Eigen::MatrixXd phi(n, 4);
  Eigen::VectorXd y(n);
  for (Eigen::Index r = 0; r < n; ++r) {
    const auto i = static_cast<std::size_t>(rows[static_cast<std::size_t>(r)]);
    phi.row(r) = membraneRegressor(x_um[i], kin->v_um_s[i], kin->a_um_s2[i]).transpose();
    y(r) = force_uN[i];
  }
  // The position noise: given, or the robust spread of x about its smoothing.
  double sigma_x = o.position_noise_um;
  if (!(sigma_x > 0.0)) {
    const int h = o.derivative.half_window;
    const int w = 2 * h + 1;
    const int nx = static_cast<int>(x_um.size());
    const Eigen::MatrixXd Wc = windowWeights(w, o.derivative.order, h);
    std::vector<double> e;
    double xmax = 0.0;
    for (int i = h; i + h < nx; ++i) {
      double sm = 0.0;
      for (int j = 0; j < w; ++j) {
        sm += Wc(0, j) * x_um[static_cast<std::size_t>(i - h + j)];
      }
      e.push_back(std::abs(x_um[static_cast<std::size_t>(i)] - sm));
      xmax = std::max(xmax, std::abs(x_um[static_cast<std::size_t>(i)]));
    }
    double mad = 0.0;
    if (!e.empty()) {
      std::nth_element(e.begin(), e.begin() + static_cast<std::ptrdiff_t>(e.size() / 2), e.end());
      mad = e[e.size() / 2];
    }
    const double w0 = std::min(Wc(0, h), 1.0 - 1e-12);
    sigma_x = std::max(1.4826 * mad / std::sqrt(1.0 - w0), 1e-9 * std::max(xmax, 1.0));
  }
  if (!std::isfinite(sigma_x)) {
    return bad("position_noise_um=" + formatNumber(sigma_x) + " must be finite");
  }
  const auto [gain_v, gain_a] = derivativeNoiseGain(o.derivative, rate_hz);
  const std::array<double, 4> floor = {sigma_x * gain_a, sigma_x * gain_v, 0.0, 0.0};
  // Column scaling: the columns differ by orders of magnitude (x^3 against x'').
  Eigen::Vector4d scale = phi.colwise().norm().transpose();
  const double min_support =
      o.min_support > 0 ? o.min_support : 2.0 * (2 * o.derivative.half_window + 1);
  MembraneFit fit;
  fit.position_noise_um = sigma_x;
  std::vector<int> kept;
  for (int j = 0; j < 4; ++j) {
    if (o.fixed_zero[static_cast<std::size_t>(j)]) {
      fit.observable[static_cast<std::size_t>(j)] = false;
      fit.notes.push_back(std::string(kMembraneParamNames[static_cast<std::size_t>(j)]) +
                          " fixed at 0 (not fitted)");
      continue;
    }
    if (!(scale(j) > 0.0) || !std::isfinite(scale(j))) {
      fit.independence[static_cast<std::size_t>(j)] = 0.0;
      fit.support[static_cast<std::size_t>(j)] = 0.0;
    } else {
      const Eigen::VectorXd col = phi.col(j) / scale(j);
      Eigen::MatrixXd others(n, 3);
      for (int c = 0, k = 0; c < 4; ++c) {
        if (c != j) {
          others.col(k++) = scale(c) > 0.0 && !o.fixed_zero[static_cast<std::size_t>(c)]
                                ? Eigen::VectorXd(phi.col(c) / scale(c))
                                : Eigen::VectorXd::Zero(n);
        }
      }
      const Eigen::VectorXd coef = others.colPivHouseholderQr().solve(col);
      const Eigen::VectorXd r = col - others * coef;
      const double e2 = r.squaredNorm();
      const double e4 = r.array().square().square().sum();
      fit.independence[static_cast<std::size_t>(j)] = e2;  // col has unit norm
      fit.support[static_cast<std::size_t>(j)] = e4 > 0.0 ? e2 * e2 / e4 : 0.0;
      const double rms = std::sqrt(e2 / static_cast<double>(n)) * scale(j);
      fit.snr[static_cast<std::size_t>(j)] = floor[static_cast<std::size_t>(j)] > 0.0
                                                 ? rms / floor[static_cast<std::size_t>(j)]
                                                 : std::numeric_limits<double>::infinity();
    }
    const double ind = fit.independence[static_cast<std::size_t>(j)];
    const double sup = fit.support[static_cast<std::size_t>(j)];
    const double snr = fit.snr[static_cast<std::size_t>(j)];
    const bool collinear = ind < o.min_independence || ind <= 0.0;
    const bool noise = !collinear && snr < o.min_snr;
    const bool ok = !collinear && !noise && sup >= min_support;
    fit.observable[static_cast<std::size_t>(j)] = ok;
    if (ok) {
      kept.push_back(j);
    } else {
      fit.notes.push_back(
          std::string(kMembraneParamNames[static_cast<std::size_t>(j)]) +
          " unobservable: its regressor " +
          (collinear ? "is (nearly) a combination of the others (independence " +
                           formatNumber(ind) + " < " + formatNumber(o.min_independence) + ")"
           : noise ? "is at the noise floor of the differentiated position (rms " +
                         formatNumber(std::round(snr * 100) / 100) +
                         " times the noise, < min_snr=" + formatNumber(o.min_snr) + ")"
                   : "is excited by about " + formatNumber(std::round(sup * 10) / 10) +
                         " samples only (< " + formatNumber(min_support) +
                         ", two derivative windows)"));
    }
  }
  if (kept.empty()) {
    return bad("no parameter is observable from these samples (" + fit.notes.front() + ")");
  }
  const auto p = static_cast<Eigen::Index>(kept.size());
  if (n <= p) {
    return bad(std::to_string(n) + " samples cannot fit " + std::to_string(p) + " parameters");
  }
  Eigen::MatrixXd A(n, p);
  for (Eigen::Index c = 0; c < p; ++c) {
    A.col(c) =
        phi.col(kept[static_cast<std::size_t>(c)]) / scale(kept[static_cast<std::size_t>(c)]);
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const Eigen::VectorXd sv = svd.singularValues();
  fit.condition = sv(p - 1) > 0.0 ? sv(0) / sv(p - 1) : std::numeric_limits<double>::infinity();
  const Eigen::VectorXd ts = svd.solve(y);
  const Eigen::VectorXd res = y - A * ts;
  const double sigma2 = res.squaredNorm() / static_cast<double>(n - p);
  // cov(ts) = sigma^2 (A^T A)^-1 = sigma^2 V S^-2 V^T.
  const Eigen::MatrixXd V = svd.matrixV();
  Eigen::Vector4d theta = Eigen::Vector4d::Zero();
  fit.se.fill(std::numeric_limits<double>::quiet_NaN());
  for (Eigen::Index c = 0; c < p; ++c) {
    const int j = kept[static_cast<std::size_t>(c)];
    theta(j) = ts(c) / scale(j);
    double v = 0.0;
    for (Eigen::Index k = 0; k < p; ++k) {
      v += V(c, k) * V(c, k) / (sv(k) * sv(k));
    }
    fit.se[static_cast<std::size_t>(j)] = std::sqrt(sigma2 * v) / scale(j);
  }
  fit.params = MembraneParams::fromVector(theta);
  fit.samples = static_cast<int>(n);
  fit.residual_rms_uN = std::sqrt(res.squaredNorm() / static_cast<double>(n));
  fit.force_rms_uN = std::sqrt(y.squaredNorm() / static_cast<double>(n));
  fit.predicted_uN.resize(x_um.size());
  for (std::size_t i = 0; i < x_um.size(); ++i) {
    fit.predicted_uN[i] = predictForce(fit.params, x_um[i], kin->v_um_s[i], kin->a_um_s2[i]);
  }
  fit.kinematics = std::move(*kin);
  return fit;
}

// ---- online ----------------------------------------------------------------------------------

OnlineMembraneEstimator::OnlineMembraneEstimator(Rls rls, double rate, LocalPolyOptions o,
                                                 double lambda)
    : m_rls(std::move(rls)), m_rate(rate), m_opt(o), m_lambda(lambda) {
  m_central = windowWeights(2 * o.half_window + 1, o.order, o.half_window);
  m_last_error = std::numeric_limits<double>::quiet_NaN();
}

Expected<OnlineMembraneEstimator> OnlineMembraneEstimator::create(double rate_hz,
                                                                  LocalPolyOptions options,
                                                                  double lambda, double delta) {
  if (Status s = checkLocalPolyOptions(options); !s) {
    return s;
  }
  if (!std::isfinite(rate_hz) || rate_hz <= 0.0) {
    return bad("rate_hz=" + formatNumber(rate_hz) + " must be finite and > 0");
  }
  if (!std::isfinite(lambda) || lambda <= 0.0 || lambda > 1.0) {
    return bad("lambda=" + formatNumber(lambda) + " must be in (0, 1]");
  }
  auto rls = Rls::create(4, 1, Eigen::VectorXd::Zero(4), delta);
  if (!rls) {
    return rls.error().withContext(kWho);
  }
  return OnlineMembraneEstimator(std::move(*rls), rate_hz, options, lambda);
}

void OnlineMembraneEstimator::excludeRecent(int n) {
  for (auto it = m_window.rbegin(); it != m_window.rend() && n > 0; ++it, --n) {
    it->fit = false;
  }
}

Expected<bool> OnlineMembraneEstimator::update(double force_uN, double x_um, bool fit) {
  if (!std::isfinite(force_uN) || !std::isfinite(x_um)) {
    return bad("online sample force_uN=" + formatNumber(force_uN) + ", x_um=" + formatNumber(x_um) +
               " is not finite");
  }
  const auto w = static_cast<std::size_t>(2 * m_opt.half_window + 1);
  m_window.push_back({force_uN, x_um, fit});
  if (m_window.size() > w) {
    m_window.pop_front();
  }
  if (m_window.size() < w) {
    return false;
  }
  const Entry& mid = m_window[static_cast<std::size_t>(m_opt.half_window)];
  const double f = mid.force_uN, x = mid.x_um;
  if (x <= 0.0 || !mid.fit) {
    return false;
  }
  double c1 = 0.0, c2 = 0.0;
  for (std::size_t j = 0; j < w; ++j) {
    c1 += m_central(1, static_cast<Eigen::Index>(j)) * m_window[j].x_um;
    c2 += m_central(2, static_cast<Eigen::Index>(j)) * m_window[j].x_um;
  }
  const Eigen::Vector4d phi = membraneRegressor(x, c1 * m_rate, 2.0 * c2 * m_rate * m_rate);
  Eigen::VectorXd yv(1);
  yv(0) = f;
  auto u = m_rls.update(phi, yv, m_lambda);
  if (!u) {
    return u.error().withContext(kWho);
  }
  m_last_error = u->prior_error(0);
  const double post = f - phi.dot(Eigen::Vector4d(m_rls.theta()));
  m_sse_post += post * post;
  return true;
}

std::array<double, 4> OnlineMembraneEstimator::standardErrors() const {
  std::array<double, 4> se;
  se.fill(std::numeric_limits<double>::quiet_NaN());
  if (m_rls.updates() < 5) {
    return se;
  }
  const double sigma2 = m_sse_post / static_cast<double>(m_rls.updates() - 4);
  const Eigen::MatrixXd cov = m_rls.information().ldlt().solve(Eigen::MatrixXd::Identity(4, 4));
  for (int j = 0; j < 4; ++j) {
    se[static_cast<std::size_t>(j)] = std::sqrt(std::max(0.0, sigma2 * cov(j, j)));
  }
  return se;
}

}  // namespace umanip::est
