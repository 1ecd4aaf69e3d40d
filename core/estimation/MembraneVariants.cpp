// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/estimation/MembraneVariants.h"

#include <algorithm>
#include <cmath>
#include <limits>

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

struct OffsetTrial {
  double sse = std::numeric_limits<double>::infinity();
  std::optional<MembraneFit> fit;
  std::vector<double> xs;
};

OffsetTrial tryOffset(const CycleSeries& c, double A, double alpha, const MembraneFitOptions& o) {
  OffsetTrial t;
  t.xs = offsetX(c, A, alpha);
  std::vector<bool> use(c.fit.size());
  for (std::size_t i = 0; i < use.size(); ++i) {
    use[i] = c.fit[i] && t.xs[i] > 0.0;
  }
  auto f = fitMembrane(c.force_uN, t.xs, c.rate_hz, use, o);
  if (!f) {
    return t;
  }
  double sse = 0.0;
  for (std::size_t i = 0; i < use.size(); ++i) {
    if (c.scored[i]) {
      const double e = c.force_uN[i] - (t.xs[i] > 0.0 ? f->predicted_uN[i] : 0.0);
      sse += e * e;
    }
  }
  t.sse = sse;
  t.fit = std::move(*f);
  return t;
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
      takeFit(out, *f);
      for (std::size_t i = 0; i < n; ++i) {
        out.predicted_uN[i] = c.x_um[i] > 0.0 ? f->predicted_uN[i] : 0.0;
      }
      out.fit = std::move(*f);
      break;
    }
    case MembraneVariant::Loading: {
      auto f = fitMembrane(c.force_uN, c.x_um, c.rate_hz, both(c.fit, c.loading, true), o);
      if (!f) {
        return f.error().withContext("loading variant: the loading");
      }
      takeFit(out, *f);
      const MembraneParams pu = withoutDamping(f->params);
      for (std::size_t i = 0; i < n; ++i) {
        const auto& k = f->kinematics;
        out.predicted_uN[i] =
            predictIn(c.loading[i] ? f->params : pu, c.x_um[i], k.v_um_s[i], k.a_um_s2[i]);
      }
      out.notes.push_back("b = 0 on the unloading (reconstruction)");
      out.fit = std::move(*f);
      break;
    }
    case MembraneVariant::Split: {
      MembraneFitOptions ou = o;
      ou.fixed_zero[1] = true;
      auto f = fitMembrane(c.force_uN, c.x_um, c.rate_hz, both(c.fit, c.loading, false), ou);
      if (!f) {
        return f.error().withContext("split variant: the unloading");
      }
      takeFit(out, *f);
      // b: the loading's error of the mass-spring, regressed on x' (through the origin).
      const auto& k = f->kinematics;
      double svv = 0.0, srv = 0.0;
      std::vector<std::pair<double, double>> rv;
      for (std::size_t i = 0; i < n; ++i) {
        if (c.fit[i] && c.loading[i]) {
          const double r =
              c.force_uN[i] - predictForce(f->params, c.x_um[i], k.v_um_s[i], k.a_um_s2[i]);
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
            predictIn(c.loading[i] ? out.params : pu, c.x_um[i], k.v_um_s[i], k.a_um_s2[i]);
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
      // A in [0, xmax / 2], alpha from a tenth of the cycle's rate to 100 per cycle (log grid).
      const double a_hi = 0.5 * xmax;
      const double lr_lo = std::log(0.1 / tmax), lr_hi = std::log(100.0 / tmax);
      constexpr int kGrid = 12;
      double best_a = 0.0, best_lr = lr_lo;
      OffsetTrial best = tryOffset(c, 0.0, std::exp(lr_lo), o);
      for (int i = 1; i <= kGrid; ++i) {
        for (int j = 0; j <= kGrid; ++j) {
          const double A = a_hi * i / kGrid;
          const double lr = lr_lo + (lr_hi - lr_lo) * j / kGrid;
          OffsetTrial t = tryOffset(c, A, std::exp(lr), o);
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
            OffsetTrial t = tryOffset(c, A, std::exp(cl + j * dl), o);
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
      takeFit(out, *best.fit);
      out.offset_um = best_a;
      out.offset_rate_per_s = best_a > 0.0 ? std::exp(best_lr) : 0.0;
      out.x_model_um = best.xs;
      for (std::size_t i = 0; i < n; ++i) {
        out.predicted_uN[i] = best.xs[i] > 0.0 ? best.fit->predicted_uN[i] : 0.0;
      }
      out.notes.push_back("x* = x - A (1 - exp(-alpha t)) with A = " + formatNumber(best_a) +
                          " um, alpha = " + formatNumber(out.offset_rate_per_s) + " 1/s (5.2)");
      out.fit = std::move(*best.fit);
      break;
    }
  }
  out.force_error_pct = forceErrorPct(c.force_uN, out.predicted_uN, c.scored);
  double se = 0.0;
  std::size_t ns = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (c.scored[i]) {
      se += (c.force_uN[i] - out.predicted_uN[i]) * (c.force_uN[i] - out.predicted_uN[i]);
      ++ns;
    }
  }
  out.residual_rms_uN = std::sqrt(se / static_cast<double>(ns));
  return out;
}

}  // namespace umanip::est
