// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/estimation/MembraneVariants.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <optional>

#include <Eigen/Dense>

#include "devices/api/Checks.h"

namespace umanip::est {

namespace {

Status bad(const std::string& why) {
  return makeError(ErrorCode::InvalidArgument, "membrane variant: " + why);
}

double predictIn(const MembraneParams& p, double x, double v, double a) {
  return x > 0.0 ? predictForce(p, x, v, a) : 0.0;
}

MembraneParams withoutDamping(MembraneParams p) {
  p.b_uN_s_per_um = 0.0;
  return p;
}

void takeFit(VariantFit& out, const MembraneFit& f) {
  out.params = f.params;
  out.se = f.se;
  out.observable = f.observable;
  out.notes = f.notes;
  out.fit_samples = f.samples;
}

std::vector<bool> both(const std::vector<bool>& a, const std::vector<bool>& b, bool want_b) {
  std::vector<bool> r(a.size());
  for (std::size_t i = 0; i < a.size(); ++i) {
    r[i] = a[i] && (b[i] == want_b);
  }
  return r;
}

/// x*(t) = x(t) - A (1 - e^(-alpha t)) for t >= 0 (5.2).
std::vector<double> offsetX(const CycleSeries& c, double A, double alpha) {
  std::vector<double> xs(c.x_um.size());
  for (std::size_t i = 0; i < xs.size(); ++i) {
    const double t = std::max(0.0, c.t_s[i]);
    xs[i] = c.x_um[i] - A * (1.0 - std::exp(-alpha * t));
  }
  return xs;
}

// ---- ours: the terms beside (4.40) ------------------------------------------------------------

/// The relaxing branch's column, dR/dt = x+' - R / tau (x+ = max(0, x)) integrated exactly for x
/// linear between samples: R_i = R_(i-1) d + (x+_i - x+_(i-1)) (1 - d) / u, u = dt / tau, d = e^-u.
std::vector<double> relaxColumn(const std::vector<double>& x, double rate_hz, double tau_s) {
  std::vector<double> r(x.size(), 0.0);
  const double u = 1.0 / (rate_hz * tau_s);
  const double d = std::exp(-u);
  const double phi = u > 1e-12 ? (1.0 - d) / u : 1.0;
  for (std::size_t i = 1; i < x.size(); ++i) {
    r[i] = r[i - 1] * d + (std::max(0.0, x[i]) - std::max(0.0, x[i - 1])) * phi;
  }
  return r;
}

struct Augmented {
  MembraneFit fit;  ///< params, se, predicted_uN (all samples, the extra terms included)
  double kr = 0.0, tau = 0.0;
  double c0 = 0.0;                                       ///< the onset's constant
  double sse = std::numeric_limits<double>::infinity();  ///< over the used samples
};

/// Least squares of the force on base's observable (4.40) columns and the relaxation's column
/// (null: not fitted), over `use`. base is fitMembrane's fit on the same x.
std::optional<Augmented> solveAugmented(const MembraneFit& base, const std::vector<double>& F,
                                        const std::vector<double>& x, const std::vector<bool>& use,
                                        const std::vector<double>* relax) {
  const std::size_t n = x.size();
  const Kinematics& k = base.kinematics;
  std::vector<std::size_t> rows;
  for (std::size_t i = 0; i < n; ++i) {
    if (use[i]) {
      rows.push_back(i);
    }
  }
  std::vector<int> cols;  // 0..3 the (4.40) terms, 4 the relaxation, 5 the onset's constant
  for (int j = 0; j < 4; ++j) {
    if (base.observable[static_cast<std::size_t>(j)]) {
      cols.push_back(j);
    }
  }
  const auto value = [&](int j, std::size_t i) {
    if (j < 4) {
      return membraneRegressor(x[i], k.v_um_s[i], k.a_um_s2[i])(j);
    }
    if (j == 5) {
      return x[i] > 0.0 ? 1.0 : 0.0;
    }
    return (*relax)[i];
  };
  const auto m = static_cast<Eigen::Index>(rows.size());
  const auto build = [&](const std::vector<int>& cs, Eigen::MatrixXd& A, Eigen::VectorXd& sc) {
    A.resize(m, static_cast<Eigen::Index>(cs.size()));
    sc.resize(static_cast<Eigen::Index>(cs.size()));
    for (std::size_t c = 0; c < cs.size(); ++c) {
      for (Eigen::Index r = 0; r < m; ++r) {
        A(r, static_cast<Eigen::Index>(c)) = value(cs[c], rows[static_cast<std::size_t>(r)]);
      }
      const double nc = A.col(static_cast<Eigen::Index>(c)).norm();
      sc(static_cast<Eigen::Index>(c)) = nc > 0.0 ? nc : 1.0;
      A.col(static_cast<Eigen::Index>(c)) /= sc(static_cast<Eigen::Index>(c));
    }
  };
  // A column enters only when it holds a share of its energy apart from the others: 1 % for the
  // relaxation (a short tau makes it a damping, a long one a stiffness: then it is not separable),
  // 1e-4 for the onset's constant (a rounded tip's Hertz onset, F = k1 x sqrt(x / (x + x0)),
  // leaves k1 x short by about k1 x0 / 2 a few x0 in: a constant in contact).
  const auto admit = [&](int j, double share) {
    Eigen::MatrixXd A;
    Eigen::VectorXd sc;
    build(cols, A, sc);
    Eigen::VectorXd col(m);
    for (Eigen::Index r = 0; r < m; ++r) {
      col(r) = value(j, rows[static_cast<std::size_t>(r)]);
    }
    const double e = col.squaredNorm();
    if (e > 0.0) {
      const Eigen::VectorXd res =
          cols.empty() ? col : Eigen::VectorXd(col - A * A.colPivHouseholderQr().solve(col));
      if (res.squaredNorm() / e >= share) {
        cols.push_back(j);
      }
    }
  };
  admit(5, 1e-4);
  if (relax) {
    admit(4, 0.01);
  }
  const auto p = static_cast<Eigen::Index>(cols.size());
  if (p == 0 || m <= p) {
    return std::nullopt;
  }
  Eigen::MatrixXd A;
  Eigen::VectorXd sc;
  build(cols, A, sc);
  Eigen::VectorXd y(m);
  for (Eigen::Index r = 0; r < m; ++r) {
    y(r) = F[rows[static_cast<std::size_t>(r)]];
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const Eigen::VectorXd sv = svd.singularValues();
  if (!(sv(p - 1) > 0.0)) {
    return std::nullopt;
  }
  const Eigen::VectorXd ts = svd.solve(y);
  const Eigen::VectorXd res = y - A * ts;
  const double sigma2 = res.squaredNorm() / static_cast<double>(m - p);
  const Eigen::MatrixXd V = svd.matrixV();
  Augmented out;
  out.fit = base;
  Eigen::Vector4d theta = Eigen::Vector4d::Zero();
  for (Eigen::Index c = 0; c < p; ++c) {
    const int j = cols[static_cast<std::size_t>(c)];
    const double t = ts(c) / sc(c);
    double v = 0.0;
    for (Eigen::Index q = 0; q < p; ++q) {
      v += V(c, q) * V(c, q) / (sv(q) * sv(q));
    }
    if (j < 4) {
      theta(j) = t;
      out.fit.se[static_cast<std::size_t>(j)] = std::sqrt(sigma2 * v) / sc(c);
    } else if (j == 5) {
      out.c0 = t;
    } else {
      out.kr = t;
    }
  }
  out.fit.params = MembraneParams::fromVector(theta);
  out.fit.condition = sv(0) / sv(p - 1);
  out.fit.residual_rms_uN = std::sqrt(res.squaredNorm() / static_cast<double>(m));
  out.sse = res.squaredNorm();
  for (std::size_t i = 0; i < n; ++i) {
    out.fit.predicted_uN[i] = predictForce(out.fit.params, x[i], k.v_um_s[i], k.a_um_s2[i]) +
                              (relax ? out.kr * (*relax)[i] : 0.0) + (x[i] > 0.0 ? out.c0 : 0.0);
  }
  return out;
}

/// The relaxation's tau by the residual: a log grid from 10 samples to half the cycle (grid
/// points), then (refine) golden-section search between the best point's neighbours.
std::optional<Augmented> fitRelaxation(const MembraneFit& base, const std::vector<double>& F,
                                       const std::vector<double>& x, const std::vector<bool>& use,
                                       double rate_hz, double duration_s, int grid, bool refine) {
  const double lo = std::log(10.0 / rate_hz);
  const double hi = std::max(lo + 1.0, std::log(0.5 * duration_s));
  std::optional<Augmented> best;
  double best_l = lo;
  const auto trial = [&](double l) -> std::optional<Augmented> {
    const std::vector<double> r = relaxColumn(x, rate_hz, std::exp(l));
    auto a = solveAugmented(base, F, x, use, &r);
    if (a) {
      a->tau = a->kr != 0.0 ? std::exp(l) : 0.0;
    }
    return a;
  };
  for (int g = 0; g < grid; ++g) {
    const double l = lo + (hi - lo) * g / std::max(1, grid - 1);
    auto a = trial(l);
    if (a && (!best || a->sse < best->sse)) {
      best = std::move(a);
      best_l = l;
    }
  }
  if (!best) {
    return solveAugmented(base, F, x, use, nullptr);
  }
  if (refine && grid > 1) {
    const double step = (hi - lo) / (grid - 1);
    double a = std::max(lo, best_l - step), b = std::min(hi, best_l + step);
    const double gr = 0.5 * (std::sqrt(5.0) - 1.0);
    double c1 = b - gr * (b - a), c2 = a + gr * (b - a);
    auto f1 = trial(c1), f2 = trial(c2);
    for (int it = 0; it < 14 && f1 && f2; ++it) {
      if (f1->sse < f2->sse) {
        b = c2;
        c2 = c1;
        f2 = std::move(f1);
        c1 = b - gr * (b - a);
        f1 = trial(c1);
      } else {
        a = c1;
        c1 = c2;
        f1 = std::move(f2);
        c2 = a + gr * (b - a);
        f2 = trial(c2);
      }
    }
    for (auto* f : {&f1, &f2}) {
      if (*f && (*f)->sse < best->sse) {
        best = std::move(**f);
      }
    }
  }
  return best;
}

void takeExtras(VariantFit& out, const Augmented& a) {
  out.relax_k_uN_per_um = a.kr;
  out.relax_tau_s = a.tau;
  out.onset_uN = a.c0;
}

/// The onset's constant at x (0 out of contact).
double extraForce(const VariantFit& v, double x) {
  return x > 0.0 ? v.onset_uN : 0.0;
}

double cycleDuration(const CycleSeries& c) {
  double t = 0.0;
  for (double v : c.t_s) {
    t = std::max(t, v);
  }
  return t;
}

/// The relaxing branch fitted beside f on the rows of use (when the options ask for it and it can
/// be told apart): f and out take it, and its column over the cycle is returned (zeros without).
std::vector<double> withRelaxation(MembraneFit& f, VariantFit& out, const CycleSeries& c,
                                   const std::vector<bool>& use, const MembraneFitOptions& o) {
  std::vector<double> relax(c.x_um.size(), 0.0);
  if (!o.relaxation_aware) {
    return relax;
  }
  if (auto a = fitRelaxation(f, c.force_uN, c.x_um, use, c.rate_hz, cycleDuration(c), 10, true)) {
    takeExtras(out, *a);
    f = std::move(a->fit);
    if (out.relax_tau_s > 0.0) {
      relax = relaxColumn(c.x_um, c.rate_hz, out.relax_tau_s);
    }
  }
  return relax;
}

struct OffsetTrial {
  double sse = std::numeric_limits<double>::infinity();
  std::optional<MembraneFit> fit;
  std::vector<double> xs;
  double kr = 0.0, tau = 0.0, c0 = 0.0;
};

/// x* = x - s max_(t' <= t) x(t'): a membrane whose rest surface sets by s of its largest
/// indentation (ours, beside (5.2)'s form).
std::vector<double> setX(const CycleSeries& c, double s) {
  std::vector<double> xs(c.x_um.size());
  double peak = 0.0;
  for (std::size_t i = 0; i < xs.size(); ++i) {
    peak = std::max(peak, c.x_um[i]);
    xs[i] = c.x_um[i] - s * peak;
  }
  return xs;
}

/// clamp (ours): the model's force is never below 0 (the membrane pushes and never pulls).
OffsetTrial tryX(const CycleSeries& c, std::vector<double> xs, const MembraneFitOptions& o,
                 bool refine_tau, bool clamp) {
  OffsetTrial t;
  t.xs = std::move(xs);
  std::vector<bool> use(c.fit.size());
  for (std::size_t i = 0; i < use.size(); ++i) {
    use[i] = c.fit[i] && t.xs[i] > 0.0;
  }
  auto base = fitMembrane(c.force_uN, t.xs, c.rate_hz, use, o);
  if (!base) {
    return t;
  }
  MembraneFit f = std::move(*base);
  if (o.relaxation_aware) {
    // A coarse tau grid per (A, alpha); the best point is refined after the search.
    auto a = fitRelaxation(f, c.force_uN, t.xs, use, c.rate_hz, cycleDuration(c),
                           refine_tau ? 10 : 6, refine_tau);
    if (a) {
      f = std::move(a->fit);
      t.kr = a->kr;
      t.c0 = a->c0;
      t.tau = a->tau;
    }
  }
  double sse = 0.0;
  for (std::size_t i = 0; i < use.size(); ++i) {
    if (c.scored[i]) {
      const double p = t.xs[i] > 0.0 ? f.predicted_uN[i] : 0.0;
      const double e = c.force_uN[i] - (clamp ? std::max(0.0, p) : p);
      sse += e * e;
    }
  }
  t.sse = sse;
  t.fit = std::move(f);
  return t;
}

OffsetTrial tryOffset(const CycleSeries& c, double A, double alpha, const MembraneFitOptions& o,
                      bool clamp, bool refine_tau = false) {
  return tryX(c, offsetX(c, A, alpha), o, refine_tau, clamp);
}

}  // namespace

Expected<MembraneVariant> parseMembraneVariant(std::string_view name) {
  if (name == "full") {
    return MembraneVariant::Full;
  }
  if (name == "split") {
    return MembraneVariant::Split;
  }
  if (name == "loading") {
    return MembraneVariant::Loading;
  }
  if (name == "offset") {
    return MembraneVariant::Offset;
  }
  return bad("variant='" + std::string(name) + "' is not one of full, split, loading, offset");
}

const char* membraneVariantName(MembraneVariant v) {
  switch (v) {
    case MembraneVariant::Full:
      return "full";
    case MembraneVariant::Split:
      return "split";
    case MembraneVariant::Loading:
      return "loading";
    case MembraneVariant::Offset:
      return "offset";
  }
  return "full";
}

double forceErrorPct(const std::vector<double>& force_uN, const std::vector<double>& predicted_uN,
                     const std::vector<bool>& scored) {
  double se = 0.0, sf = 0.0;
  std::size_t n = 0;
  for (std::size_t i = 0; i < force_uN.size() && i < predicted_uN.size() && i < scored.size();
       ++i) {
    if (scored[i]) {
      const double e = force_uN[i] - predicted_uN[i];
      se += e * e;
      sf += force_uN[i] * force_uN[i];
      ++n;
    }
  }
  if (n == 0 || !(sf > 0.0)) {
    return std::numeric_limits<double>::quiet_NaN();
  }
  return 100.0 * std::sqrt(se / sf);
}

namespace {

/// One variant's fit and reconstruction on c as given (the thesis's method, and each pass of ours).
Expected<VariantFit> fitCore(const CycleSeries& c, MembraneVariant variant,
                             const MembraneFitOptions& o) {
  const std::size_t n = c.x_um.size();
  VariantFit out;
  out.variant = variant;
  out.x_model_um = c.x_um;
  out.predicted_uN.assign(n, 0.0);
  switch (variant) {
    case MembraneVariant::Full: {
      auto f = fitMembrane(c.force_uN, c.x_um, c.rate_hz, c.fit, o);
      if (!f) {
        return f.error();
      }
      if (o.relaxation_aware) {
        if (auto a = fitRelaxation(*f, c.force_uN, c.x_um, c.fit, c.rate_hz, cycleDuration(c), 10,
                                   true)) {
          takeExtras(out, *a);
          *f = std::move(a->fit);
        }
      }
      takeFit(out, *f);
      for (std::size_t i = 0; i < n; ++i) {
        out.predicted_uN[i] = c.x_um[i] > 0.0 ? f->predicted_uN[i] : 0.0;
      }
      out.fit = std::move(*f);
      break;
    }
    case MembraneVariant::Loading: {
      const std::vector<bool> use = both(c.fit, c.loading, true);
      auto f = fitMembrane(c.force_uN, c.x_um, c.rate_hz, use, o);
      if (!f) {
        return f.error().withContext("loading variant: the loading");
      }
      const std::vector<double> relax = withRelaxation(*f, out, c, use, o);
      takeFit(out, *f);
      const MembraneParams pu = withoutDamping(f->params);
      for (std::size_t i = 0; i < n; ++i) {
        const auto& k = f->kinematics;
        out.predicted_uN[i] =
            c.x_um[i] > 0.0
                ? predictIn(c.loading[i] ? f->params : pu, c.x_um[i], k.v_um_s[i], k.a_um_s2[i]) +
                      out.relax_k_uN_per_um * relax[i] + extraForce(out, c.x_um[i])
                : 0.0;
      }
      out.notes.push_back("b = 0 on the unloading (reconstruction)");
      out.fit = std::move(*f);
      break;
    }
    case MembraneVariant::Split: {
      MembraneFitOptions ou = o;
      ou.fixed_zero[1] = true;
      const std::vector<bool> use = both(c.fit, c.loading, false);
      auto f = fitMembrane(c.force_uN, c.x_um, c.rate_hz, use, ou);
      if (!f) {
        return f.error().withContext("split variant: the unloading");
      }
      const std::vector<double> relax = withRelaxation(*f, out, c, use, o);
      takeFit(out, *f);
      // b: the loading's error of the mass-spring, regressed on x' (through the origin).
      const auto& k = f->kinematics;
      double svv = 0.0, srv = 0.0;
      std::vector<std::pair<double, double>> rv;
      for (std::size_t i = 0; i < n; ++i) {
        if (c.fit[i] && c.loading[i]) {
          const double r = c.force_uN[i] -
                           predictForce(f->params, c.x_um[i], k.v_um_s[i], k.a_um_s2[i]) -
                           out.relax_k_uN_per_um * relax[i] - extraForce(out, c.x_um[i]);
          rv.emplace_back(r, k.v_um_s[i]);
          svv += k.v_um_s[i] * k.v_um_s[i];
          srv += r * k.v_um_s[i];
        }
      }
      if (rv.size() < 2 || !(svv > 0.0)) {
        return bad("split variant: the loading has " + std::to_string(rv.size()) +
                   " usable samples with velocity: b cannot be estimated");
      }
      const double b = srv / svv;
      double ss = 0.0;
      for (const auto& [r, v] : rv) {
        ss += (r - b * v) * (r - b * v);
      }
      out.params.b_uN_s_per_um = b;
      out.se[1] = std::sqrt(ss / static_cast<double>(rv.size() - 1) / svv);
      out.observable[1] = true;
      out.notes.push_back("b from the loading's error against x' (b = 0 on the unloading)");
      out.fit_samples += static_cast<int>(rv.size());
      const MembraneParams pu = withoutDamping(out.params);
      for (std::size_t i = 0; i < n; ++i) {
        out.predicted_uN[i] =
            c.x_um[i] > 0.0
                ? predictIn(c.loading[i] ? out.params : pu, c.x_um[i], k.v_um_s[i], k.a_um_s2[i]) +
                      out.relax_k_uN_per_um * relax[i] + extraForce(out, c.x_um[i])
                : 0.0;
      }
      out.fit = std::move(*f);
      break;
    }
    case MembraneVariant::Offset: {
      double xmax = 0.0, tmax = 0.0;
      for (std::size_t i = 0; i < n; ++i) {
        xmax = std::max(xmax, c.x_um[i]);
        tmax = std::max(tmax, c.t_s[i]);
      }
      if (!(xmax > 0.0) || !(tmax > 0.0)) {
        return bad("offset variant: the cycle has no indentation or no duration");
      }
      // (A, alpha) searched on (4.40) alone: the relaxation, an exponential in time too, would
      // trade with them; ours adds it at the best point.
      const bool ours = o.relaxation_aware;
      MembraneFitOptions plain = o;
      plain.relaxation_aware = false;
      // A in [0, xmax / 2], alpha from a tenth of the cycle's rate to 100 per cycle (log grid).
      const double a_hi = 0.5 * xmax;
      const double lr_lo = std::log(0.1 / tmax), lr_hi = std::log(100.0 / tmax);
      constexpr int kGrid = 12;
      double best_a = 0.0, best_lr = lr_lo;
      OffsetTrial best = tryOffset(c, 0.0, std::exp(lr_lo), plain, ours);
      for (int i = 1; i <= kGrid; ++i) {
        for (int j = 0; j <= kGrid; ++j) {
          const double A = a_hi * i / kGrid;
          const double lr = lr_lo + (lr_hi - lr_lo) * j / kGrid;
          OffsetTrial t = tryOffset(c, A, std::exp(lr), plain, ours);
          if (t.sse < best.sse) {
            best = std::move(t);
            best_a = A;
            best_lr = lr;
          }
        }
      }
      // Local refinement: halve the steps around the best point, ten times.
      double da = a_hi / kGrid, dl = (lr_hi - lr_lo) / kGrid;
      for (int round = 0; round < 10; ++round) {
        da *= 0.5;
        dl *= 0.5;
        const double ca = best_a, cl = best_lr;
        for (int i = -1; i <= 1; ++i) {
          for (int j = -1; j <= 1; ++j) {
            const double A = ca + i * da;
            if ((i == 0 && j == 0) || A < 0.0) {
              continue;
            }
            OffsetTrial t = tryOffset(c, A, std::exp(cl + j * dl), plain, ours);
            if (t.sse < best.sse) {
              best = std::move(t);
              best_a = A;
              best_lr = cl + j * dl;
            }
          }
        }
      }
      if (!best.fit) {
        // Every trial failed: report the plain fit's reason.
        auto f = fitMembrane(c.force_uN, c.x_um, c.rate_hz, c.fit, o);
        return f ? bad("offset variant: no (A, alpha) gives a fit") : f.error();
      }
      if (o.relaxation_aware) {
        // The relaxation's tau refined at the best (A, alpha).
        OffsetTrial t = tryOffset(c, best_a, std::exp(best_lr), o, ours, true);
        if (t.fit && t.sse <= best.sse) {
          best = std::move(t);
        }
        // A set that follows the largest indentation, x* = x - s max x (a membrane that does not
        // recover by itself), against (5.2)'s growth in time: s on a grid of 0.025 to 0.5, then
        // golden-section refinement; the form with the smaller residual is kept.
        double best_s = 0.0;
        OffsetTrial sbest;
        for (int i = 1; i <= 20; ++i) {
          OffsetTrial ts = tryX(c, setX(c, 0.025 * i), o, false, ours);
          if (ts.sse < sbest.sse) {
            sbest = std::move(ts);
            best_s = 0.025 * i;
          }
        }
        if (sbest.fit) {
          double a = std::max(0.0, best_s - 0.025), b = best_s + 0.025;
          const double gr = 0.5 * (std::sqrt(5.0) - 1.0);
          for (int it = 0; it < 12; ++it) {
            const double c1 = b - gr * (b - a), c2 = a + gr * (b - a);
            const OffsetTrial t1 = tryX(c, setX(c, c1), o, false, ours);
            const OffsetTrial t2 = tryX(c, setX(c, c2), o, false, ours);
            if (t1.sse < t2.sse) {
              b = c2;
            } else {
              a = c1;
            }
          }
          OffsetTrial tr = tryX(c, setX(c, 0.5 * (a + b)), o, true, ours);
          if (tr.fit && tr.sse < sbest.sse) {
            sbest = std::move(tr);
            best_s = 0.5 * (a + b);
          }
        }
        if (sbest.fit && sbest.sse < best.sse) {
          best = std::move(sbest);
          out.set_fraction = best_s;
          best_a = 0.0;
          out.notes.push_back("x* = x - s max x with s = " + formatNumber(best_s) +
                              " (a set that follows the largest indentation)");
        }
        out.relax_k_uN_per_um = best.kr;
        out.relax_tau_s = best.tau;
        out.onset_uN = best.c0;
      }
      takeFit(out, *best.fit);
      out.offset_um = out.set_fraction > 0.0 ? out.set_fraction * xmax : best_a;
      out.offset_rate_per_s = best_a > 0.0 ? std::exp(best_lr) : 0.0;
      out.x_model_um = best.xs;
      for (std::size_t i = 0; i < n; ++i) {
        out.predicted_uN[i] = best.xs[i] > 0.0 ? best.fit->predicted_uN[i] : 0.0;
      }
      if (out.set_fraction == 0.0) {
        out.notes.push_back("x* = x - A (1 - exp(-alpha t)) with A = " + formatNumber(best_a) +
                            " um, alpha = " + formatNumber(out.offset_rate_per_s) + " 1/s (5.2)");
      }
      out.fit = std::move(*best.fit);
      break;
    }
  }
  if (o.relaxation_aware) {
    out.notes.push_back("relaxation kr = " + formatNumber(out.relax_k_uN_per_um) +
                        " uN/um, tau = " + formatNumber(out.relax_tau_s) + " s");
  }
  return out;
}

void score(VariantFit& out, const CycleSeries& c) {
  out.force_error_pct = forceErrorPct(c.force_uN, out.predicted_uN, c.scored);
  double se = 0.0;
  std::size_t ns = 0;
  for (std::size_t i = 0; i < c.x_um.size(); ++i) {
    if (c.scored[i]) {
      se += (c.force_uN[i] - out.predicted_uN[i]) * (c.force_uN[i] - out.predicted_uN[i]);
      ++ns;
    }
  }
  out.residual_rms_uN = std::sqrt(se / static_cast<double>(ns));
}

// ---- ours: the rows the membrane let go, its set, and the bench's vibration ------------------

/// The unloading's rows from where the force first falls to 0.5 % of its peak on: the membrane has
/// let go of the retreating probe (it pushes and never pulls), so the rows are not the membrane's.
/// The first such row, when there is one, is where it let go.
std::vector<bool> releasedRows(const CycleSeries& c, std::optional<std::size_t>& first) {
  std::vector<bool> r(c.x_um.size(), false);
  double fmax = 0.0;
  for (std::size_t i = 0; i < c.x_um.size(); ++i) {
    if (c.scored[i]) {
      fmax = std::max(fmax, c.force_uN[i]);
    }
  }
  const double thr = 0.005 * fmax;
  bool out = false;
  for (std::size_t i = 0; i < c.x_um.size(); ++i) {
    if (!out && !c.loading[i] && c.scored[i] && c.force_uN[i] <= thr && fmax > 0.0) {
      out = true;
      first = i;
    }
    r[i] = out;
  }
  return r;
}

/// A line of the force's residual: a sinusoid a cos(w t) + b sin(w t) (the bench's vibration moves
/// the probe against the membrane, which the encoders do not see, while the force sensor does).
struct Line {
  double f_hz = 0.0, a = 0.0, b = 0.0;
  bool on = false;
  double at(double t) const {
    if (!on) {
      return 0.0;
    }
    const double w = 2.0 * std::numbers::pi * f_hz * t;
    return a * std::cos(w) + b * std::sin(w);
  }
};

/// The strongest line of r over rows (times t): the periodogram on a grid of a quarter of the rows'
/// frequency resolution from 0.2 Hz to just below half the rate, refined by golden section, its
/// amplitude by least squares. Kept when its peak stands 5 times above the periodogram's median and
/// it takes at least 5 % of the rows' residual.
Line fitLine(const std::vector<double>& t, const std::vector<double>& r,
             const std::vector<bool>& rows, double rate_hz) {
  std::vector<double> tt, rr;
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (rows[i]) {
      tt.push_back(t[i]);
      rr.push_back(r[i]);
    }
  }
  Line best;
  if (tt.size() < 32) {
    return best;
  }
  const double span = tt.back() - tt.front();
  if (!(span > 0.0)) {
    return best;
  }
  const auto power = [&](double f) {
    double sc = 0.0, ss = 0.0;
    const double w = 2.0 * std::numbers::pi * f;
    for (std::size_t i = 0; i < tt.size(); ++i) {
      sc += rr[i] * std::cos(w * tt[i]);
      ss += rr[i] * std::sin(w * tt[i]);
    }
    return sc * sc + ss * ss;
  };
  const double step = 0.25 / span, lo = 0.2, hi = 0.5 * rate_hz - 0.2;
  std::vector<double> ps;
  double pf = lo, pp = -1.0;
  for (double f = lo; f < hi; f += step) {
    const double p = power(f);
    ps.push_back(p);
    if (p > pp) {
      pp = p;
      pf = f;
    }
  }
  if (ps.size() < 8) {
    return best;
  }
  std::nth_element(ps.begin(), ps.begin() + static_cast<std::ptrdiff_t>(ps.size() / 2), ps.end());
  const double median = ps[ps.size() / 2];
  if (!(pp > 25.0 * median)) {  // amplitude 5 times the median's
    return best;
  }
  double a = pf - step, b = pf + step;
  const double gr = 0.5 * (std::sqrt(5.0) - 1.0);
  for (int it = 0; it < 40; ++it) {
    const double c1 = b - gr * (b - a), c2 = a + gr * (b - a);
    if (power(c1) > power(c2)) {
      b = c2;
    } else {
      a = c1;
    }
  }
  const double f = 0.5 * (a + b), w = 2.0 * std::numbers::pi * f;
  double cc = 0.0, cs = 0.0, s2 = 0.0, rc = 0.0, rs = 0.0, rr2 = 0.0;
  for (std::size_t i = 0; i < tt.size(); ++i) {
    const double co = std::cos(w * tt[i]), si = std::sin(w * tt[i]);
    cc += co * co;
    cs += co * si;
    s2 += si * si;
    rc += rr[i] * co;
    rs += rr[i] * si;
    rr2 += rr[i] * rr[i];
  }
  const double det = cc * s2 - cs * cs;
  if (!(det > 0.0)) {
    return best;
  }
  best.f_hz = f;
  best.a = (rc * s2 - rs * cs) / det;
  best.b = (rs * cc - rc * cs) / det;
  const double taken = best.a * rc + best.b * rs;  // the sum of squares the line removes
  best.on = taken >= 0.05 * rr2;
  return best;
}

double setSse(const CycleSeries& c, const VariantFit& f) {
  double sse = 0.0;
  for (std::size_t i = 0; i < c.x_um.size(); ++i) {
    if (c.fit[i]) {
      const double e = c.force_uN[i] - std::max(0.0, f.predicted_uN[i]);
      sse += e * e;
    }
  }
  return sse;
}

/// full, split: x* = x - s max x (the set that follows the largest indentation; s = 0 is (4.40)'s
/// x) with s by the residual over the fitted rows: a grid of 0.025 to 0.5, then golden section.
Expected<VariantFit> fitWithSet(const CycleSeries& c, MembraneVariant v,
                                const MembraneFitOptions& o) {
  const auto trial = [&](double s) -> std::pair<double, Expected<VariantFit>> {
    CycleSeries cs = c;
    cs.x_um = setX(c, s);
    for (std::size_t i = 0; i < cs.fit.size(); ++i) {
      cs.fit[i] = cs.fit[i] && cs.x_um[i] > 0.0;
    }
    auto f = fitCore(cs, v, o);
    if (!f) {
      return {std::numeric_limits<double>::infinity(), std::move(f)};
    }
    f->x_model_um = cs.x_um;
    f->set_fraction = s;
    return {setSse(c, *f), std::move(f)};
  };
  auto best = trial(0.0);
  if (!best.second) {
    return std::move(best.second);
  }
  double best_s = 0.0;
  for (int i = 1; i <= 20; ++i) {
    auto t = trial(0.025 * i);
    if (t.first < best.first) {
      best = std::move(t);
      best_s = 0.025 * i;
    }
  }
  double a = std::max(0.0, best_s - 0.025), b = best_s + 0.025;
  const double gr = 0.5 * (std::sqrt(5.0) - 1.0);
  for (int it = 0; it < 12; ++it) {
    const double c1 = b - gr * (b - a), c2 = a + gr * (b - a);
    if (trial(c1).first < trial(c2).first) {
      b = c2;
    } else {
      a = c1;
    }
  }
  if (auto t = trial(0.5 * (a + b)); t.first < best.first) {
    best = std::move(t);
  }
  VariantFit out = std::move(*best.second);
  if (out.set_fraction > 0.0) {
    out.notes.push_back("x* = x - s max x with s = " + formatNumber(out.set_fraction) +
                        " (a set that follows the largest indentation)");
  }
  return out;
}

/// loading: the loading fitted on x as the thesis does; the unloading reconstructed on u = (x - s
/// max x) / (1 - s), which is x on the loading, with s where the membrane let go of the probe: the
/// loading's model (its b too: the membrane's damping holds on the way out) equals the force
/// measured at the first released row. Without a released row, s = 0.
Expected<VariantFit> fitLoadingWithSet(const CycleSeries& c, const MembraneFitOptions& o,
                                       std::optional<std::size_t> rel) {
  auto f = fitCore(c, MembraneVariant::Loading, o);
  if (!f || !rel || !(c.x_um[*rel] > 0.0)) {
    return f;
  }
  const std::size_t j = *rel;
  double xmax = 0.0;
  for (double x : c.x_um) {
    xmax = std::max(xmax, x);
  }
  const MembraneParams p = f->params;
  const auto& k = f->fit.kinematics;
  const auto u = [&](double s) {
    std::vector<double> us = setX(c, s);
    for (double& x : us) {
      x /= 1.0 - s;
    }
    return us;
  };
  const auto g = [&](double s) {
    const std::vector<double> us = u(s);
    double r = 0.0;
    if (f->relax_tau_s > 0.0) {
      r = f->relax_k_uN_per_um * relaxColumn(us, c.rate_hz, f->relax_tau_s)[j];
    }
    r += extraForce(*f, us[j]);
    return predictForce(p, us[j], k.v_um_s[j] / (1.0 - s), k.a_um_s2[j] / (1.0 - s)) + r -
           c.force_uN[j];
  };
  if (!(g(0.0) > 0.0)) {
    return f;
  }
  double a = 0.0, b = 0.9;
  for (int it = 0; it < 50; ++it) {
    const double m = 0.5 * (a + b);
    (g(m) > 0.0 ? a : b) = m;
  }
  const double s = 0.5 * (a + b);
  const std::vector<double> us = u(s);
  auto ku = differentiate(us, c.rate_hz, o.derivative);
  if (!ku) {
    return f;
  }
  const std::vector<double> relax = f->relax_tau_s > 0.0
                                        ? relaxColumn(us, c.rate_hz, f->relax_tau_s)
                                        : std::vector<double>(us.size(), 0.0);
  const MembraneParams pu = withoutDamping(p);
  for (std::size_t i = 0; i < us.size(); ++i) {
    f->predicted_uN[i] =
        us[i] > 0.0 ? predictForce(c.loading[i] ? p : pu, us[i], ku->v_um_s[i], ku->a_um_s2[i]) +
                          f->relax_k_uN_per_um * relax[i] + extraForce(*f, us[i])
                    : 0.0;
  }
  // The membrane's own parameters, on x* = x - s max x = (1 - s) u: the same force.
  const double q = 1.0 - s;
  f->params = {p.m_uN_s2_per_um / q, p.b_uN_s_per_um / q, p.k1_uN_per_um / q,
               p.k2_uN_per_um3 / (q * q * q)};
  for (std::size_t i = 0; i < 3; ++i) {
    f->se[i] /= q;
  }
  f->se[3] /= q * q * q;
  f->relax_k_uN_per_um /= q;
  f->x_model_um = setX(c, s);
  f->set_fraction = s;
  f->offset_um = s * xmax;
  f->notes.push_back("the unloading on (x - s max x) / (1 - s) with s = " + formatNumber(s) +
                     ": the membrane let go of the probe at x = " + formatNumber(c.x_um[j]) +
                     " um; m, b, k1, k2 reported on x - s max x");
  return f;
}

Expected<VariantFit> oursPass(const CycleSeries& c, MembraneVariant v, const MembraneFitOptions& o,
                              std::optional<std::size_t> rel) {
  switch (v) {
    case MembraneVariant::Full:
    case MembraneVariant::Split:
      return fitWithSet(c, v, o);
    case MembraneVariant::Loading:
      return fitLoadingWithSet(c, o, rel);
    case MembraneVariant::Offset: {
      // (5.2)'s form and the set's, each searched as its variant does; the set's form searched as
      // full's is (with the relaxation's tau refined at every s) is a candidate too: the smaller
      // residual over the fitted rows is kept.
      auto f = fitCore(c, v, o);
      auto g = fitWithSet(c, MembraneVariant::Full, o);
      if (g && g->set_fraction > 0.0 && (!f || setSse(c, *g) < setSse(c, *f))) {
        g->variant = MembraneVariant::Offset;
        g->offset_um = g->set_fraction * *std::max_element(c.x_um.begin(), c.x_um.end());
        g->offset_rate_per_s = 0.0;
        return g;
      }
      return f;
    }
  }
  return fitCore(c, v, o);
}

/// Ours: the released rows out of the fit, the set (oursPass), then the residual's line fitted
/// over the rows the variant fits where the model presses, taken out of the force, and the variant
/// fitted again; the reconstruction is the model's force (never below 0: the membrane does not
/// pull) plus the line where the model presses.
Expected<VariantFit> fitOurs(const CycleSeries& c, MembraneVariant v, const MembraneFitOptions& o) {
  std::optional<std::size_t> rel;
  const std::vector<bool> released = releasedRows(c, rel);
  CycleSeries c1 = c;
  int dropped = 0;
  for (std::size_t i = 0; i < c1.fit.size(); ++i) {
    if (released[i] && c1.fit[i]) {
      c1.fit[i] = false;
      ++dropped;
    }
  }
  auto f = oursPass(c1, v, o, rel);
  if (!f) {
    return f;
  }
  std::vector<double> res(c.x_um.size(), 0.0);
  std::vector<bool> rows(c.x_um.size(), false);
  for (std::size_t i = 0; i < res.size(); ++i) {
    res[i] = c.force_uN[i] - f->predicted_uN[i];
    rows[i] =
        c1.fit[i] && f->predicted_uN[i] > 0.0 && (v != MembraneVariant::Loading || c.loading[i]);
  }
  const Line line = fitLine(c.t_s, res, rows, c.rate_hz);
  if (line.on) {
    CycleSeries c2 = c1;
    for (std::size_t i = 0; i < c2.force_uN.size(); ++i) {
      if (f->predicted_uN[i] > 0.0) {
        c2.force_uN[i] -= line.at(c.t_s[i]);
      }
    }
    if (auto g = oursPass(c2, v, o, rel)) {
      f = std::move(g);
    }
  }
  for (std::size_t i = 0; i < f->predicted_uN.size(); ++i) {
    double& p = f->predicted_uN[i];
    p = p > 0.0 ? p + line.at(c.t_s[i]) : 0.0;
  }
  if (dropped > 0) {
    f->notes.push_back(std::to_string(dropped) +
                       " unloading rows out of the fit: the membrane had let go of the probe");
  }
  if (line.on) {
    f->vibration_hz = line.f_hz;
    f->vibration_uN = std::hypot(line.a, line.b);
    f->notes.push_back("a line of the force at " + formatNumber(line.f_hz) + " Hz, " +
                       formatNumber(f->vibration_uN) +
                       " uN (the bench's vibration, which the encoders do not see)");
  }
  return f;
}

}  // namespace

Expected<VariantFit> fitMembraneVariant(const CycleSeries& c, MembraneVariant variant,
                                        const MembraneFitOptions& o) {
  const std::size_t n = c.x_um.size();
  if (c.t_s.size() != n || c.force_uN.size() != n || c.loading.size() != n || c.fit.size() != n ||
      c.scored.size() != n) {
    return bad("the series differ in length (x_um has " + std::to_string(n) + " samples)");
  }
  if (!std::isfinite(c.rate_hz) || c.rate_hz <= 0.0) {
    return bad("rate_hz=" + formatNumber(c.rate_hz) + " must be finite and > 0");
  }
  if (std::none_of(c.scored.begin(), c.scored.end(), [](bool b) { return b; })) {
    return bad("no sample is scored");
  }
  auto out = o.relaxation_aware ? fitOurs(c, variant, o) : fitCore(c, variant, o);
  if (out) {
    score(*out, c);
  }
  return out;
}

}  // namespace umanip::est
