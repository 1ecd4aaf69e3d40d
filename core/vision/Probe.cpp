// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/Probe.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <opencv2/imgproc.hpp>

#include "core/vision/ImageChecks.h"
#include "core/vision/Sampling.h"
#include "core/vision/Spheres.h"

namespace umanip::vision {

namespace {

constexpr double kPiP = 3.14159265358979323846;

/// q inside the box's pixels (the last row and column included).
bool insideBox(const cv::Rect& box, const Eigen::Vector2d& q) {
  return q.x() >= box.x && q.y() >= box.y && q.x() <= box.x + box.width - 1 &&
         q.y() <= box.y + box.height - 1;
}

/// Bilinear sample of a CV_32FC1 image.
bool sampleBilinearF(const cv::Mat& img, double x, double y, double& out) {
  return detail::sampleBilinearAs<float>(img, x, y, out);
}

struct EdgePoint {
  Eigen::Vector2d p;
  int side = 0;  // 0: gradient along -n, 1: along +n
};

/// Up to `k` peaks (bin centres) of a 1-px histogram of offsets, strongest first.
std::vector<std::pair<double, int>> offsetPeaks(const std::vector<double>& d, double lo, double hi,
                                                int k) {
  const int nb = static_cast<int>(std::ceil(hi - lo)) + 3;
  std::vector<int> bins(static_cast<std::size_t>(nb), 0);
  for (double x : d) {
    const int b = static_cast<int>(std::floor(x - lo)) + 1;
    if (b >= 0 && b < nb) {
      ++bins[static_cast<std::size_t>(b)];
    }
  }
  std::vector<std::pair<double, int>> peaks;
  for (int b = 1; b + 1 < nb; ++b) {
    const int s = bins[static_cast<std::size_t>(b - 1)] + bins[static_cast<std::size_t>(b)] +
                  bins[static_cast<std::size_t>(b + 1)];
    if (bins[static_cast<std::size_t>(b)] > 0 &&
        bins[static_cast<std::size_t>(b)] >= bins[static_cast<std::size_t>(b - 1)] &&
        bins[static_cast<std::size_t>(b)] >= bins[static_cast<std::size_t>(b + 1)]) {
      peaks.emplace_back(lo + (b - 1) + 0.5, s);
    }
  }
  std::sort(peaks.begin(), peaks.end(),
            [](const auto& a, const auto& b) { return a.second > b.second; });
  if (static_cast<int>(peaks.size()) > k) {
    peaks.resize(static_cast<std::size_t>(k));
  }
  return peaks;
}

/// Total least squares line n . p = c through (s, t) points; false when degenerate.
struct Line2 {
  Eigen::Vector2d n = Eigen::Vector2d::UnitX();
  double c = 0.0;
  std::size_t inliers = 0;
  double rms = 0.0;
};

bool fitLineRobust(std::vector<Eigen::Vector2d> q, Line2& line) {
  for (int it = 0; it < 3; ++it) {
    if (q.size() < 4) {
      return false;
    }
    Eigen::Vector2d mean = Eigen::Vector2d::Zero();
    for (const auto& p : q) {
      mean += p;
    }
    mean /= static_cast<double>(q.size());
    Eigen::Matrix2d S = Eigen::Matrix2d::Zero();
    for (const auto& p : q) {
      S += (p - mean) * (p - mean).transpose();
    }
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> es(S);
    // The points must spread along the line: its extent at least 2 px.
    if (!(es.eigenvalues()(1) > 1.0 * static_cast<double>(q.size()) / 3.0)) {
      return false;
    }
    line.n = es.eigenvectors().col(0);
    line.c = line.n.dot(mean);
    std::vector<double> res;
    res.reserve(q.size());
    for (const auto& p : q) {
      res.push_back(std::abs(line.n.dot(p) - line.c));
    }
    std::vector<double> sorted = res;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<long>(sorted.size() / 2),
                     sorted.end());
    const double cut = std::max(3.0 * 1.4826 * sorted[sorted.size() / 2], 0.1);
    std::vector<Eigen::Vector2d> kept;
    for (std::size_t i = 0; i < q.size(); ++i) {
      if (res[i] <= cut) {
        kept.push_back(q[i]);
      }
    }
    if (kept.size() == q.size()) {
      break;
    }
    q.swap(kept);
  }
  double ss = 0.0;
  for (const auto& p : q) {
    ss += (line.n.dot(p) - line.c) * (line.n.dot(p) - line.c);
  }
  line.inliers = q.size();
  line.rms = std::sqrt(ss / static_cast<double>(std::max<std::size_t>(q.size(), 1)));
  return line.n.allFinite() && std::isfinite(line.c);
}

/// The tip in (s, t) coordinates (s across the mid-line, t along the axis towards the tip), and
/// where the fitted end outline meets the body's two side edges (s = -hw and s = +hw; NaN where the
/// fit does not say: the mid-line fallback, or a side closed by the side edge itself).
struct EndFit {
  double s = 0.0;
  double t = 0.0;
  std::array<double, 2> corner_t{std::nan(""), std::nan("")};
};

/// Where the line n . (s, t) = c meets s = s_side (NaN when the line runs along the axis).
double tAtSide(const Line2& line, double s_side) {
  return std::abs(line.n.y()) > 0.05 ? (line.c - line.n.x() * s_side) / line.n.y() : std::nan("");
}

/// Fits the end of the probe. `img` is the smoothed float image; `box` the ROI inside it; af/nf
/// the axis and the normal; the mid-line is nf . p = c_mid; hw the half-width; t_mid the mid-line
/// crossing. The end's outline is sampled on rays from a point one and a half widths inside the
/// body (half-level crossings, local levels re-estimated once), split at its farthest point into
/// two sides, each fitted with a robust straight line (the points within a corner-rounding
/// distance of the apex are left out); a side with no end points is the body's side edge (a
/// chisel end). Two lines meeting at a clear angle: their intersection (a pointed or chisel end);
/// nearly parallel lines (a flat end): the crossing of their common line with the mid-line (the
/// thesis's "first edge along the mid-line"). Falls back to the mid-line crossing when the fit is
/// inconsistent. The corners (where the end's lines meet s = -hw and +hw) go to the caller, which
/// checks that the end joins the body's side edges where they stop.
EndFit fitEnd(const cv::Mat& img, const cv::Rect& box, const Eigen::Vector2d& af,
              const Eigen::Vector2d& nf, double c_mid, double hw, double t_mid, double dark,
              double bright, double smooth_sigma) {
  EndFit fallback{0.0, t_mid};
  const double back = std::max(3.0 * hw, 6.0);
  const Eigen::Vector2d c0 = c_mid * nf + (t_mid - back) * af;
  const double r_max = back + 4.0 * hw + 10.0;
  const double h = 0.2;
  const int n_rays = std::clamp(static_cast<int>(std::ceil(kPiP * (back + hw) / 0.5)), 48, 720);
  const double phi_max = 85.0 * kPiP / 180.0;
  auto inside = [&](const Eigen::Vector2d& q) { return insideBox(box, q); };
  struct Hit {
    Eigen::Vector2d q;
    double r = 0.0;
    Eigen::Vector2d dir;
    int ray = 0;
  };
  double lo_level = dark;
  double hi_level = bright;
  std::vector<Hit> hits;
  for (int pass = 0; pass < 2; ++pass) {
    hits.clear();
    const double half = 0.5 * (lo_level + hi_level);
    std::vector<double> outside_levels;
    std::vector<double> inside_levels;
    for (int k = 0; k < n_rays; ++k) {
      const double phi = -phi_max + 2.0 * phi_max * (k + 0.5) / n_rays;
      const Eigen::Vector2d dir = std::cos(phi) * af + std::sin(phi) * nf;
      double prev = 0.0;
      double prev_r = 0.0;
      bool have_prev = false;
      bool found = false;
      for (double r = 0.0; r < r_max; r += h) {
        const Eigen::Vector2d q = c0 + r * dir;
        double v = 0.0;
        if (!inside(q) || !sampleBilinearF(img, q.x(), q.y(), v)) {
          break;
        }
        if (!have_prev) {
          if (v >= half) {
            break;  // the ray starts outside the probe: nothing to learn
          }
          have_prev = true;
        } else if (v >= half) {
          const double frac = v > prev ? (half - prev) / (v - prev) : 0.0;
          const double rc = prev_r + frac * (r - prev_r);
          hits.push_back({c0 + rc * dir, rc, dir, k});
          found = true;
          break;
        }
        prev = v;
        prev_r = r;
      }
      if (found) {
        const Hit& hit = hits.back();
        const double d_level = 3.0 * smooth_sigma + 3.0;
        double vo = 0.0;
        double vi = 0.0;
        const Eigen::Vector2d qo = hit.q + d_level * hit.dir;
        const Eigen::Vector2d qi = hit.q - d_level * hit.dir;
        if (inside(qo) && sampleBilinearF(img, qo.x(), qo.y(), vo)) {
          outside_levels.push_back(vo);
        }
        if (hit.r > d_level && sampleBilinearF(img, qi.x(), qi.y(), vi)) {
          inside_levels.push_back(vi);
        }
      }
    }
    if (pass == 0) {
      auto median = [](std::vector<double>& x, double def) {
        if (x.size() < 5) {
          return def;
        }
        std::nth_element(x.begin(), x.begin() + static_cast<long>(x.size() / 2), x.end());
        return x[x.size() / 2];
      };
      lo_level = median(inside_levels, dark);
      hi_level = median(outside_levels, bright);
      if (!(hi_level - lo_level > 10.0)) {
        lo_level = dark;
        hi_level = bright;
      }
    }
  }
  // The outline is continuous from ray to ray; a jump means something else (a sphere touching
  // the probe, dust) closes the gap to the background. Keep the continuous run through the
  // mid-line ray.
  {
    const double max_jump = 3.0;
    std::size_t best = hits.size();
    for (std::size_t i = 0; i < hits.size(); ++i) {
      if (best == hits.size() ||
          std::abs(hits[i].ray - n_rays / 2) < std::abs(hits[best].ray - n_rays / 2)) {
        best = i;
      }
    }
    if (best == hits.size()) {
      return fallback;
    }
    std::size_t a = best;
    while (a > 0 && hits[a].ray - hits[a - 1].ray <= 3 &&
           std::abs(hits[a].r - hits[a - 1].r) <= max_jump) {
      --a;
    }
    std::size_t b = best;
    while (b + 1 < hits.size() && hits[b + 1].ray - hits[b].ray <= 3 &&
           std::abs(hits[b + 1].r - hits[b].r) <= max_jump) {
      ++b;
    }
    hits = std::vector<Hit>(hits.begin() + static_cast<long>(a),
                            hits.begin() + static_cast<long>(b) + 1);
  }
  // (s, t) of the hits; the end points are those off the body's side edges.
  std::vector<Eigen::Vector2d> end_pts;
  for (const auto& hit : hits) {
    const Eigen::Vector2d st(hit.q.dot(nf) - c_mid, hit.q.dot(af));
    if (std::abs(st.x()) < hw - 0.75 && st.y() > t_mid - back + 1.0) {
      end_pts.push_back(st);
    }
  }
  if (end_pts.size() < 5) {
    return fallback;
  }
  // One straight end (flat, or a chisel meeting a side edge): a single line fits all of it. Kept
  // unless the two-line fit below finds a point: two lines of their own at a clear angle, each
  // closer to its points than the one line (a short point blurred round at 0.9x fitted one line
  // within 0.35 px on noise-free frames, and the "flat end" put the tip 2.7 px short of where the
  // flanks meet, against 0.1 px for them).
  std::optional<EndFit> straight;
  double straight_rms = 0.0;
  {
    // Away from the corners with the side edges, which the blur rounds.
    std::vector<Eigen::Vector2d> mid_pts;
    for (const auto& p : end_pts) {
      if (std::abs(p.x()) < hw - 1.5 - 2.0 * smooth_sigma) {
        mid_pts.push_back(p);
      }
    }
    Line2 one;
    if (mid_pts.size() >= 5 && fitLineRobust(mid_pts, one) && one.rms < 0.35 &&
        static_cast<double>(one.inliers) >= 0.85 * static_cast<double>(mid_pts.size())) {
      if (one.n.y() < 0.0) {
        one.n = -one.n;
        one.c = -one.c;
      }
      EndFit out;
      if (one.n.y() > std::cos(15.0 * kPiP / 180.0)) {
        out = {0.0, one.c / one.n.y()};  // flat: its crossing with the mid-line
      } else {
        // Chisel: the apex is where the line meets the side edge farther along the axis.
        const double s_side = one.n.x() < 0.0 ? hw : -hw;
        out = {s_side, (one.c - one.n.x() * s_side) / one.n.y()};
      }
      out.corner_t = {tAtSide(one, -hw), tAtSide(one, hw)};
      if (std::isfinite(out.t) && std::abs(out.t - t_mid) < 4.0 * hw + 2.0) {
        straight = out;
        straight_rms = one.rms;
      }
    }
  }
  const EndFit no_point = straight ? *straight : fallback;
  std::size_t imax = 0;
  for (std::size_t i = 0; i < end_pts.size(); ++i) {
    if (end_pts[i].y() > end_pts[imax].y()) {
      imax = i;
    }
  }
  const Eigen::Vector2d apex0 = end_pts[imax];
  const double excl = 1.0 + 1.5 * smooth_sigma;
  std::vector<Eigen::Vector2d> left;
  std::vector<Eigen::Vector2d> right;
  for (const auto& p : end_pts) {
    if ((p - apex0).norm() < excl) {
      continue;
    }
    (p.x() < apex0.x() ? left : right).push_back(p);
  }
  Line2 ll;
  Line2 lr;
  bool okl = fitLineRobust(left, ll);
  bool okr = fitLineRobust(right, lr);
  // A side without end points of its own: the body's side edge (s = -hw or +hw) closes it.
  if (!okl && okr) {
    ll.n = Eigen::Vector2d(1.0, 0.0);
    ll.c = -hw;
    okl = true;
  } else if (okl && !okr) {
    lr.n = Eigen::Vector2d(1.0, 0.0);
    lr.c = hw;
    okr = true;
  }
  if (!okl || !okr) {
    return no_point;
  }
  const double sin_angle = ll.n.x() * lr.n.y() - ll.n.y() * lr.n.x();
  const bool own_lines = left.size() >= 4 && right.size() >= 4;
  if (straight &&
      !(own_lines && std::abs(sin_angle) >= 0.26 && std::max(ll.rms, lr.rms) < straight_rms)) {
    return *straight;
  }
  EndFit out;
  if (std::abs(sin_angle) < 0.26) {
    // Flat end: one line through every end point, crossed with the mid-line s = 0.
    Line2 all;
    if (!fitLineRobust(end_pts, all) || std::abs(all.n.y()) < 0.5) {
      return no_point;
    }
    out = {0.0, all.c / all.n.y()};
    out.corner_t = {tAtSide(all, -hw), tAtSide(all, hw)};
  } else {
    Eigen::Matrix2d A;
    A << ll.n.transpose(), lr.n.transpose();
    const Eigen::Vector2d x = A.partialPivLu().solve(Eigen::Vector2d(ll.c, lr.c));
    out = {x.x(), x.y()};
    out.corner_t = {tAtSide(ll, -hw), tAtSide(lr, hw)};  // NaN for a side closed by its edge
  }
  if (!std::isfinite(out.s) || !std::isfinite(out.t) || std::abs(out.s) > hw + 1.0 ||
      std::hypot(out.s - apex0.x(), out.t - apex0.y()) > 2.0 * excl + 2.0) {
    return no_point;
  }
  return out;
}

/// Keys' cubic convolution kernel (a = -0.5) and its derivative, for t >= 0.
double keys(double t) {
  return t <= 1.0 ? (1.5 * t - 2.5) * t * t + 1.0
                  : (t < 2.0 ? ((-0.5 * t + 2.5) * t - 4.0) * t + 2.0 : 0.0);
}
double keysDerivative(double t) {
  return t <= 1.0 ? (4.5 * t - 5.0) * t : (t < 2.0 ? (-1.5 * t + 5.0) * t - 4.0 : 0.0);
}

/// Weights of the 4 taps at -1, 0, 1, 2 for a sample at fraction f in [0, 1), and their
/// derivatives with respect to f.
void cubicWeights(double f, std::array<double, 4>& w, std::array<double, 4>& dw) {
  w = {keys(1.0 + f), keys(f), keys(1.0 - f), keys(2.0 - f)};
  dw = {keysDerivative(1.0 + f), keysDerivative(f), -keysDerivative(1.0 - f),
        -keysDerivative(2.0 - f)};
}

/// The sub-pixel shift (dx, dy) of `patch` from its integer placement at (x0, y0) in `image` that
/// maximises the zero-mean NCC, by Gauss-Newton on T(x) = a I(x + d) + b (minimising that residual
/// over a, b, d is maximising the NCC: the residual is |T - mean T|^2 (1 - NCC^2)). I(x + d) is
/// the bicubic (Keys) interpolant, exact to the float: one shift for the whole patch makes it a
/// separable 4-tap filter (cv::remap would round positions to 1/32 px), and its gradient is the
/// interpolant's own. Both images are first smoothed by a 1-px Gaussian (the template's rim, where
/// that needs pixels outside it, is left out): interpolating white noise lowers its energy by up to
/// 36 % at half-pixel shifts, a pull towards half-pixel positions that, along the probe's axis
/// where the signal's curvature is weak, moved the estimate by 0.2 px rms with the simulator's
/// noise; after the 1-px smoothing no noise is left near the Nyquist frequency for the
/// interpolation to change. False (leaving dx, dy) when the normal equations are singular or the
/// iteration leaves the integer peak's neighbourhood (3 px) or does not settle.
///
/// Why not a quadratic through the score's 3x3 neighbourhood: the side-view probe is a thin bar
/// (a few pixels across, tilted about 20 deg in the image), so the score is a narrow ridge along
/// the probe's axis, falling ~0.2 per pixel across it and ~0.005 along it. The integer peak lands
/// anywhere along the ridge (up to 2 px from the true one) and no quadratic over +-1 px models it:
/// errors up to 1.2 px along the axis, periodic in the sub-pixel position (simulator, side camera,
/// noise off; this fit: 0.01 px, and 0.02-0.03 px with noise, the Cramer-Rao bound's level).
bool refineZncc(const cv::Mat& image, const cv::Mat& patch, int x0, int y0, double& dx,
                double& dy) {
  constexpr double kMaxShift = 3.0;  // from the integer peak
  constexpr int kMargin = 5;         // |floor(shift)| <= 3, plus the taps at -1 and +2
  constexpr double kSmoothPx = 1.0;  // pre-filter sigma (see above)
  constexpr int kb = 3;              // its kernel radius: the template's rim it cannot use
  // The template's interior (where its pre-filtered values are exact) and where it lies.
  const int w = patch.cols - 2 * kb;
  const int h = patch.rows - 2 * kb;
  if (w < 4 || h < 4) {
    return false;
  }
  const int xi = x0 + kb;
  const int yi = y0 + kb;
  const int pad = kMargin + kb;
  const cv::Rect want(xi - pad, yi - pad, w + 2 * pad, h + 2 * pad);
  const cv::Rect have = want & cv::Rect(0, 0, image.cols, image.rows);
  if (have.width < w || have.height < h) {
    return false;
  }
  cv::Mat src;
  cv::copyMakeBorder(image(have), src, have.y - want.y, want.br().y - have.br().y, have.x - want.x,
                     want.br().x - have.br().x, cv::BORDER_REPLICATE);
  src.convertTo(src, CV_64F);
  cv::GaussianBlur(src, src, cv::Size(2 * kb + 1, 2 * kb + 1), kSmoothPx, kSmoothPx,
                   cv::BORDER_REPLICATE);
  src = src(cv::Rect(kb, kb, w + 2 * kMargin, h + 2 * kMargin));
  cv::Mat tf;
  patch.convertTo(tf, CV_64F);
  cv::GaussianBlur(tf, tf, cv::Size(2 * kb + 1, 2 * kb + 1), kSmoothPx, kSmoothPx,
                   cv::BORDER_REPLICATE);
  tf = tf(cv::Rect(kb, kb, w, h)).clone();
  cv::Mat hv(h + 3, w, CV_64F);  // horizontal pass: value and d/dx, rows -1 .. h + 1
  cv::Mat hd(h + 3, w, CV_64F);
  cv::Mat iv(h, w, CV_64F);  // I(x + d) and its gradient
  cv::Mat gx(h, w, CV_64F);
  cv::Mat gy(h, w, CV_64F);
  double px = 0.0;
  double py = 0.0;
  double a = 1.0;
  double b = 0.0;
  for (int it = 0; it < 30; ++it) {
    const double fxf = std::floor(px);
    const double fyf = std::floor(py);
    const int ix = static_cast<int>(fxf);
    const int iy = static_cast<int>(fyf);
    std::array<double, 4> wx{}, dwx{}, wy{}, dwy{};
    cubicWeights(px - fxf, wx, dwx);
    cubicWeights(py - fyf, wy, dwy);
    for (int j = 0; j < h + 3; ++j) {
      const double* sr = src.ptr<double>(kMargin + iy - 1 + j) + kMargin + ix - 1;
      double* vr = hv.ptr<double>(j);
      double* dr = hd.ptr<double>(j);
      for (int i = 0; i < w; ++i) {
        vr[i] = wx[0] * sr[i] + wx[1] * sr[i + 1] + wx[2] * sr[i + 2] + wx[3] * sr[i + 3];
        dr[i] = dwx[0] * sr[i] + dwx[1] * sr[i + 1] + dwx[2] * sr[i + 2] + dwx[3] * sr[i + 3];
      }
    }
    for (int j = 0; j < h; ++j) {
      const double* v[4] = {hv.ptr<double>(j), hv.ptr<double>(j + 1), hv.ptr<double>(j + 2),
                            hv.ptr<double>(j + 3)};
      const double* d[4] = {hd.ptr<double>(j), hd.ptr<double>(j + 1), hd.ptr<double>(j + 2),
                            hd.ptr<double>(j + 3)};
      double* ir = iv.ptr<double>(j);
      double* xr = gx.ptr<double>(j);
      double* yr = gy.ptr<double>(j);
      for (int i = 0; i < w; ++i) {
        ir[i] = wy[0] * v[0][i] + wy[1] * v[1][i] + wy[2] * v[2][i] + wy[3] * v[3][i];
        xr[i] = wy[0] * d[0][i] + wy[1] * d[1][i] + wy[2] * d[2][i] + wy[3] * d[3][i];
        yr[i] = dwy[0] * v[0][i] + dwy[1] * v[1][i] + dwy[2] * v[2][i] + dwy[3] * v[3][i];
      }
    }
    if (it == 0) {
      // Gain and offset at the integer peak: the least-squares T = a I + b.
      cv::Scalar mi, si, mt, st;
      cv::meanStdDev(iv, mi, si);
      cv::meanStdDev(tf, mt, st);
      if (!(si[0] > 1e-6)) {
        return false;
      }
      cv::Mat prod = (iv - mi[0]).mul(tf - mt[0]);
      a = cv::mean(prod)[0] / (si[0] * si[0]);
      b = mt[0] - a * mi[0];
    }
    Eigen::Matrix4d H = Eigen::Matrix4d::Zero();
    Eigen::Vector4d g = Eigen::Vector4d::Zero();
    for (int j = 0; j < h; ++j) {
      const double* ir = iv.ptr<double>(j);
      const double* xr = gx.ptr<double>(j);
      const double* yr = gy.ptr<double>(j);
      const double* tr = tf.ptr<double>(j);
      for (int i = 0; i < w; ++i) {
        const Eigen::Vector4d J(a * xr[i], a * yr[i], ir[i], 1.0);
        H.selfadjointView<Eigen::Lower>().rankUpdate(J);
        g += (a * ir[i] + b - tr[i]) * J;
      }
    }
    H = H.selfadjointView<Eigen::Lower>();
    Eigen::LDLT<Eigen::Matrix4d> ldlt(H);
    if (ldlt.info() != Eigen::Success ||
        !(ldlt.vectorD().minCoeff() > 1e-12 * H.diagonal().maxCoeff())) {
      return false;
    }
    const Eigen::Vector4d step = -ldlt.solve(g);
    if (!step.allFinite()) {
      return false;
    }
    px += step(0);
    py += step(1);
    a += step(2);
    b += step(3);
    if (!(std::abs(px) <= kMaxShift && std::abs(py) <= kMaxShift)) {
      return false;
    }
    if (std::hypot(step(0), step(1)) < 1e-4) {
      dx = px;
      dy = py;
      return true;
    }
  }
  return false;
}

/// The peak of the least-squares quadratic over the 3x3 neighbourhood of the integer peak `at`
/// of a score map (a parabola per axis when that has no maximum nearby).
void quadraticPeak(const cv::Mat& res, const cv::Point& at, double& dx, double& dy) {
  if (!(at.x > 0 && at.y > 0 && at.x + 1 < res.cols && at.y + 1 < res.rows)) {
    return;
  }
  // f = c0 + c1 x + c2 y + c3 x^2 + c4 xy + c5 y^2 on the grid x = i, y = j in {-1, 0, 1}.
  double s[3][3];
  for (int j = -1; j <= 1; ++j) {
    for (int i = -1; i <= 1; ++i) {
      s[j + 1][i + 1] = res.at<float>(at.y + j, at.x + i);
    }
  }
  double c1 = 0, c2 = 0, c3 = 0, c4 = 0, c5 = 0, sum = 0;
  for (int j = -1; j <= 1; ++j) {
    for (int i = -1; i <= 1; ++i) {
      const double f = s[j + 1][i + 1];
      sum += f;
      c1 += i * f;
      c2 += j * f;
      c3 += i * i * f;
      c4 += i * j * f;
      c5 += j * j * f;
    }
  }
  const double b = c1 / 6.0;
  const double c = c2 / 6.0;
  const double e = c4 / 4.0;
  const double d = (c3 - 2.0 * sum / 3.0) / 2.0;  // (sum i^2 f)/2 - (sum f)/3
  const double f2 = (c5 - 2.0 * sum / 3.0) / 2.0;
  const double det = 4.0 * d * f2 - e * e;
  if (d < 0.0 && det > 0.0) {
    dx = (-2.0 * f2 * b + e * c) / det;
    dy = (-2.0 * d * c + e * b) / det;
  }
  if (!(std::abs(dx) <= 1.0 && std::abs(dy) <= 1.0)) {
    dx = detail::parabolaPeak(s[1][0], s[1][1], s[1][2]);
    dy = detail::parabolaPeak(s[0][1], s[1][1], s[2][1]);
  }
}

}  // namespace

Expected<ProbeTip> detectProbeTipTop(const cv::Mat& image, const ProbeTopParams& params,
                                     const cv::Rect& roi_in) {
  const char* who = "detectProbeTipTop";
  if (Status s = checkMono8(image, who); !s) {
    return s;
  }
  if (!std::isfinite(params.axis_angle_rad) || !(params.angle_tolerance_rad > 0.0) ||
      !(params.min_width_px > 0.0 && params.max_width_px > params.min_width_px)) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": axis angle, tolerance or width range is invalid");
  }
  auto roi_or = resolveRoi(image, roi_in, who);
  if (!roi_or) {
    return roi_or.error();
  }
  const cv::Rect roi = *roi_or;
  if (roi.width < 8 || roi.height < 8) {
    return makeError(ErrorCode::OutOfRange, std::string(who) + ": ROI smaller than 8x8 px");
  }
  auto bg_or = backgroundLevel(image(roi));
  if (!bg_or) {
    return bg_or.error().withContext(who);
  }
  const double bg = *bg_or;

  const int pad = detail::kernelSize(std::max(params.smoothing_sigma_px, 0.3)) / 2 + 2;
  const cv::Rect padded = clipRoi(
      image.size(), cv::Rect(roi.x - pad, roi.y - pad, roi.width + 2 * pad, roi.height + 2 * pad));
  cv::Mat sm;
  if (params.smoothing_sigma_px > 0.0) {
    const int k = detail::kernelSize(params.smoothing_sigma_px);
    cv::GaussianBlur(image(padded), sm, cv::Size(k, k), params.smoothing_sigma_px,
                     params.smoothing_sigma_px, cv::BORDER_REPLICATE);
  } else {
    sm = image(padded).clone();
  }
  const cv::Point off = roi.tl() - padded.tl();
  const cv::Rect inner(off.x, off.y, roi.width, roi.height);

  cv::Mat edges;
  cv::Canny(sm(inner), edges, params.canny_low, params.canny_high, 3, true);
  cv::Mat gx;
  cv::Mat gy;
  cv::Sobel(sm, gx, CV_32F, 1, 0, 3);
  cv::Sobel(sm, gy, CV_32F, 0, 1, 3);
  cv::Mat mag;
  cv::magnitude(gx, gy, mag);

  const Eigen::Vector2d a(std::cos(params.axis_angle_rad), std::sin(params.axis_angle_rad));
  const Eigen::Vector2d n(-a.y(), a.x());
  const double sin_tol = std::sin(params.angle_tolerance_rad);

  std::vector<EdgePoint> pts;
  for (int y = 0; y < edges.rows; ++y) {
    const std::uint8_t* e = edges.ptr<std::uint8_t>(y);
    for (int x = 0; x < edges.cols; ++x) {
      if (e[x] == 0) {
        continue;
      }
      const int px = x + off.x;
      const int py = y + off.y;
      const Eigen::Vector2d g(gx.at<float>(py, px), gy.at<float>(py, px));
      const double gn = g.norm();
      if (gn < 1e-6 || std::abs(g.dot(a)) > sin_tol * gn) {
        continue;
      }
      double m0 = 0.0;
      double mm = 0.0;
      double mp = 0.0;
      if (!sampleBilinearF(mag, px - n.x(), py - n.y(), mm) || !sampleBilinearF(mag, px, py, m0) ||
          !sampleBilinearF(mag, px + n.x(), py + n.y(), mp)) {
        continue;
      }
      const double delta = detail::parabolaPeak(mm, m0, mp);
      pts.push_back(
          {Eigen::Vector2d(px + delta * n.x(), py + delta * n.y()), g.dot(n) > 0 ? 1 : 0});
    }
  }
  std::array<std::vector<double>, 2> d;
  double lo = 1e300;
  double hi = -1e300;
  for (const auto& ep : pts) {
    const double dd = ep.p.dot(n);
    d[static_cast<std::size_t>(ep.side)].push_back(dd);
    lo = std::min(lo, dd);
    hi = std::max(hi, dd);
  }
  if (d[0].size() < 5 || d[1].size() < 5) {
    return makeError(ErrorCode::NotSupported,
                     std::string(who) + ": no pair of edges with the probe's slope in the ROI (" +
                         std::to_string(d[0].size()) + " and " + std::to_string(d[1].size()) +
                         " edge points)");
  }
  // Probe dark on bright: the +n side edge has its gradient along +n (side 1), larger offset.
  const auto p0 = offsetPeaks(d[0], lo, hi, 4);
  const auto p1 = offsetPeaks(d[1], lo, hi, 4);
  double best_score = 0.0;
  double c0 = 0.0;
  double c1 = 0.0;
  for (const auto& [o0, n0] : p0) {
    for (const auto& [o1, n1] : p1) {
      const double w = o1 - o0;
      if (w < params.min_width_px - 1.0 || w > params.max_width_px + 1.0) {
        continue;
      }
      const double score = std::min(n0, n1);
      if (score > best_score) {
        best_score = score;
        c0 = o0;
        c1 = o1;
      }
    }
  }
  if (best_score < 5) {
    return makeError(ErrorCode::NotSupported, std::string(who) + ": no two parallel edges " +
                                                  std::to_string(params.min_width_px) + " to " +
                                                  std::to_string(params.max_width_px) +
                                                  " px apart");
  }
  std::vector<EdgePoint> in;
  for (const auto& ep : pts) {
    const double c = ep.side == 1 ? c1 : c0;
    if (std::abs(ep.p.dot(n) - c) < 2.0) {
      in.push_back(ep);
    }
  }
  // Joint total least squares: common normal, one offset per side, 3-sigma rejection.
  Eigen::Vector2d nf = n;
  std::array<double, 2> cf{c0, c1};
  for (int it = 0; it < 4; ++it) {
    std::array<Eigen::Vector2d, 2> mean{Eigen::Vector2d::Zero(), Eigen::Vector2d::Zero()};
    std::array<int, 2> cnt{0, 0};
    for (const auto& ep : in) {
      mean[static_cast<std::size_t>(ep.side)] += ep.p;
      ++cnt[static_cast<std::size_t>(ep.side)];
    }
    if (cnt[0] < 3 || cnt[1] < 3) {
      return makeError(ErrorCode::NotSupported, std::string(who) + ": too few edge inliers");
    }
    mean[0] /= cnt[0];
    mean[1] /= cnt[1];
    Eigen::Matrix2d S = Eigen::Matrix2d::Zero();
    for (const auto& ep : in) {
      const Eigen::Vector2d q = ep.p - mean[static_cast<std::size_t>(ep.side)];
      S += q * q.transpose();
    }
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> es(S);
    nf = es.eigenvectors().col(0);
    if (nf.dot(n) < 0) {
      nf = -nf;
    }
    cf = {nf.dot(mean[0]), nf.dot(mean[1])};
    std::vector<double> res;
    res.reserve(in.size());
    for (const auto& ep : in) {
      res.push_back(std::abs(nf.dot(ep.p) - cf[static_cast<std::size_t>(ep.side)]));
    }
    std::vector<double> sorted = res;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<long>(sorted.size() / 2),
                     sorted.end());
    const double cut = std::max(3.0 * 1.4826 * sorted[sorted.size() / 2], 0.2);
    std::vector<EdgePoint> kept;
    for (std::size_t i = 0; i < in.size(); ++i) {
      if (res[i] <= cut) {
        kept.push_back(in[i]);
      }
    }
    if (kept.size() == in.size()) {
      break;
    }
    in.swap(kept);
  }
  const double width = cf[1] - cf[0];
  if (width < params.min_width_px || width > params.max_width_px) {
    return makeError(ErrorCode::NotSupported, std::string(who) + ": fitted edge distance " +
                                                  std::to_string(width) +
                                                  " px is outside the probe's width range");
  }
  const Eigen::Vector2d af(nf.y(), -nf.x());  // n = (-a.y, a.x)  =>  a = (n.y, -n.x)
  const double c_mid = 0.5 * (cf[0] + cf[1]);
  std::vector<double> t;
  t.reserve(in.size());
  for (const auto& ep : in) {
    t.push_back(ep.p.dot(af));
  }
  std::nth_element(t.begin(), t.begin() + static_cast<long>(t.size() / 2), t.end());
  const double t_start = t[t.size() / 2];

  // Walk the mid-line from inside the body towards the tip.
  const double h = 0.25;
  auto at = [&](double tt) -> Eigen::Vector2d { return c_mid * nf + tt * af; };
  double probe_level = 0.0;
  int np = 0;
  for (double tt = t_start - 2.0; tt <= t_start + 2.0; tt += h) {
    const Eigen::Vector2d q = at(tt);
    double v = 0.0;
    if (detail::sampleBilinear(sm, q.x(), q.y(), v)) {
      probe_level += v;
      ++np;
    }
  }
  if (np == 0) {
    return makeError(ErrorCode::NotSupported, std::string(who) + ": the mid-line leaves the ROI");
  }
  probe_level /= np;
  if (bg - probe_level < 15.0) {
    return makeError(ErrorCode::NotSupported,
                     std::string(who) + ": no contrast between the probe (" +
                         std::to_string(probe_level) + ") and the background (" +
                         std::to_string(bg) + ")");
  }
  const double half = 0.5 * (probe_level + bg);
  const double t_limit = t_start + std::hypot(roi.width, roi.height);
  // First half-level crossing along the line parallel to the mid-line at offset s (px).
  auto crossing = [&](double s_off, double& t_out) {
    double prev = probe_level;
    double prev_t = t_start;
    for (double tt = t_start; tt < t_limit; tt += h) {
      const Eigen::Vector2d q = at(tt) + s_off * nf;
      if (q.x() < off.x || q.y() < off.y || q.x() > off.x + roi.width - 1 ||
          q.y() > off.y + roi.height - 1) {
        return false;
      }
      double v = 0.0;
      if (!detail::sampleBilinear(sm, q.x(), q.y(), v)) {
        return false;
      }
      if (v >= half) {
        const double frac = v > prev ? (half - prev) / (v - prev) : 0.0;
        t_out = prev_t + frac * (tt - prev_t);
        return true;
      }
      prev = v;
      prev_t = tt;
    }
    return false;
  };
  double t_mid = 0.0;
  if (!crossing(0.0, t_mid)) {
    return makeError(
        ErrorCode::NotSupported,
        std::string(who) + ": the probe's mid-line runs out of the ROI before its tip");
  }
  // The end's outline, sampled on rays cast from inside the body (a convex end is star-shaped
  // from there), its straight pieces fitted, and the tip where they meet.
  cv::Mat smf;
  image(padded).convertTo(smf, CV_32F);
  if (params.smoothing_sigma_px > 0.0) {
    const int k = detail::kernelSize(params.smoothing_sigma_px);
    cv::GaussianBlur(smf, smf, cv::Size(k, k), params.smoothing_sigma_px, params.smoothing_sigma_px,
                     cv::BORDER_REPLICATE);
  }
  const cv::Rect inner_box(off.x, off.y, roi.width, roi.height);
  const EndFit end = fitEnd(smf, inner_box, af, nf, c_mid, 0.5 * width, t_mid, probe_level, bg,
                            params.smoothing_sigma_px);
  // The end must join the body: where its outline meets each side edge (the taper's corner) is
  // where that side's straight edge stops, up to the blur that rounds the corner (1.2-2.4 px in the
  // simulator at 1x-4x). A probe whose end lies on something dark and larger than itself (a jaw of
  // the gripper) merges with it: the mid-line runs on through it, and the outline fitted there is
  // the other object's, which meets the side edges tens of pixels beyond where they stop (14-44 px
  // for the gripper at 1x, on both sides). The tip is hidden then: refused, not reported on the
  // other object.
  {
    // Where each side's straight edge stops: its farthest edge point on the fitted line (within
    // 1 px; the fit's own inliers can miss a stretch that an early, tilted iteration rejected).
    std::array<double, 2> t_edge_end{-1e300, -1e300};
    for (const auto& ep : pts) {
      const auto k = static_cast<std::size_t>(ep.side);
      if (std::abs(nf.dot(ep.p) - cf[k]) <= 1.0) {
        t_edge_end[k] = std::max(t_edge_end[k], ep.p.dot(af));
      }
    }
    // Twice the largest measured gap and more: 4 px for the optics' blur (defocus and field
    // curvature widen it), 3 sigmas of the detector's own smoothing, and a fifth of the width
    // for a probe whose corners are rounded (9.1 px for the simulator's probe at 1x).
    const double tol = 4.0 + 3.0 * params.smoothing_sigma_px + 0.2 * width;
    // Both sides: a jaw (or sphere) against one side edge near the end hides that side's corner
    // while the end itself is in view (the other side's corner joins); the end is the other
    // object's only when neither side's edge reaches it.
    std::array<double, 2> gap{};
    int joined = 0;
    int defined = 0;
    for (std::size_t k = 0; k < 2; ++k) {
      gap[k] = end.corner_t[k] - t_edge_end[k];
      if (std::isfinite(gap[k])) {
        ++defined;
        joined += gap[k] <= tol ? 1 : 0;
      }
    }
    // And only with something dark beside the end, outside the body's strip, between where the
    // side edges stop and the corners: a jaw or a sphere is wider than the probe. A probe whose
    // end is a long point (the corners 11.5-12.2 px past the edges' stop at 0.9x, width 9.3 px,
    // nothing near it) was refused as hidden at most stations of a Jacobian bootstrap.
    bool dark_beside = false;
    if (defined > 0 && joined == 0) {
      double t0 = std::numeric_limits<double>::infinity();
      double t1 = -std::numeric_limits<double>::infinity();
      for (std::size_t k = 0; k < 2; ++k) {
        if (std::isfinite(gap[k])) {
          t0 = std::min(t0, t_edge_end[k]);
          t1 = std::max(t1, end.corner_t[k]);
        }
      }
      const double clear = 2.0 + 2.0 * params.smoothing_sigma_px;  // past the edge's blur
      for (double tt = t0; tt <= t1 + 1.0 && !dark_beside; tt += 1.0) {
        for (const double side : {-1.0, 1.0}) {
          for (double dd = clear; dd <= clear + 0.5 * width && !dark_beside; dd += 1.0) {
            const Eigen::Vector2d q = (c_mid + side * (0.5 * width + dd)) * nf + tt * af;
            double v = 0.0;
            if (insideBox(inner_box, q) && sampleBilinearF(smf, q.x(), q.y(), v) && v < half) {
              dark_beside = true;
            }
          }
        }
      }
    }
    if (dark_beside) {
      return makeError(ErrorCode::NotSupported,
                       std::string(who) + ": the end's outline meets the probe's side edges " +
                           std::to_string(gap[0]) + " and " + std::to_string(gap[1]) +
                           " px beyond where they stop (at most " + std::to_string(tol) +
                           "): the end merges with something dark (a gripper jaw, a sphere), the "
                           "tip is hidden");
    }
  }
  const double s_tip = end.s;
  const double t_tip = end.t;
  const Eigen::Vector2d tip = at(t_tip) + s_tip * nf;
  ProbeTip out;
  out.u_px = tip.x() + padded.x;
  out.v_px = tip.y() + padded.y;
  out.axis_angle_rad = std::atan2(af.y(), af.x());
  out.width_px = width;
  out.edge_points = static_cast<int>(in.size());
  return out;
}

Expected<ProbeTemplate> makeProbeTemplate(const cv::Mat& home_image, const cv::Rect& patch,
                                          double tip_u_px, double tip_v_px) {
  const char* who = "makeProbeTemplate";
  if (Status s = checkMono8(home_image, who); !s) {
    return s;
  }
  if (patch.area() == 0) {
    return makeError(ErrorCode::InvalidArgument, std::string(who) + ": the patch is empty");
  }
  auto r = resolveRoi(home_image, patch, who);
  if (!r) {
    return r.error();
  }
  if (patch.width < 8 || patch.height < 8) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": a patch of " + std::to_string(patch.width) + "x" +
                         std::to_string(patch.height) + " px is smaller than 8x8");
  }
  if (!std::isfinite(tip_u_px) || !std::isfinite(tip_v_px)) {
    return makeError(ErrorCode::InvalidArgument, std::string(who) + ": the tip is not finite");
  }
  cv::Scalar mean;
  cv::Scalar sd;
  cv::meanStdDev(home_image(patch), mean, sd);
  if (sd[0] < 2.0) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": the patch is flat (std dev " + std::to_string(sd[0]) +
                         " gray): the probe is not in it");
  }
  ProbeTemplate t;
  t.patch = home_image(patch).clone();
  t.tip_u_px = tip_u_px - patch.x;
  t.tip_v_px = tip_v_px - patch.y;
  return t;
}

Expected<TemplateMatch> matchProbeTemplate(const cv::Mat& image, const ProbeTemplate& tmpl,
                                           const cv::Rect& search_roi, double min_score) {
  const char* who = "matchProbeTemplate";
  if (Status s = checkMono8(image, who); !s) {
    return s;
  }
  if (Status s = checkMono8(tmpl.patch, "matchProbeTemplate: template"); !s) {
    return s;
  }
  auto roi = resolveRoi(image, search_roi, who);
  if (!roi) {
    return roi.error();
  }
  if (tmpl.patch.cols > roi->width || tmpl.patch.rows > roi->height) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": the " + std::to_string(tmpl.patch.cols) + "x" +
                         std::to_string(tmpl.patch.rows) + " template is larger than the " +
                         std::to_string(roi->width) + "x" + std::to_string(roi->height) +
                         " search region");
  }
  const cv::Mat region = image(*roi);
  if (Status s = checkExposure(histogram(region, region.total() > 40000 ? 2 : 1), who); !s) {
    return s;
  }
  cv::Mat res;
  cv::matchTemplate(region, tmpl.patch, res, cv::TM_CCOEFF_NORMED);
  double max_v = 0.0;
  cv::Point max_l;
  cv::minMaxLoc(res, nullptr, &max_v, nullptr, &max_l);
  if (!std::isfinite(max_v) || max_v < min_score) {
    return makeError(ErrorCode::NotSupported,
                     std::string(who) + ": best score " + std::to_string(max_v) + " is below " +
                         std::to_string(min_score) + ": the probe is not in the search region");
  }
  // Sub-pixel: Gauss-Newton maximisation of the same score (see refineZncc), started from the
  // integer peak; the quadratic over the 3x3 neighbourhood only when that fails.
  double dx = 0.0;
  double dy = 0.0;
  const int x0 = roi->x + max_l.x;
  const int y0 = roi->y + max_l.y;
  if (!refineZncc(image, tmpl.patch, x0, y0, dx, dy)) {
    quadraticPeak(res, max_l, dx, dy);
  }
  TemplateMatch m;
  m.tip_u_px = x0 + dx + tmpl.tip_u_px;
  m.tip_v_px = y0 + dy + tmpl.tip_v_px;
  m.score = max_v;
  return m;
}

}  // namespace umanip::vision
