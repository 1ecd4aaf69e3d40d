// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/Spheres.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <numbers>
#include <string>

#include <Eigen/Dense>
#include <opencv2/imgproc.hpp>

#include "core/vision/ImageChecks.h"
#include "core/vision/Sampling.h"

namespace umanip::vision {

namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kMomentAgreementPx = 0.35;
/// The candidate search runs at half resolution for radii from this (5 search px and more: the
/// area and shape tests still hold) on regions from kHalfResMinAreaPx.
constexpr double kHalfResMinRadiusPx = 6.0;
constexpr int kHalfResMinAreaPx = 256 * 256;
/// The least size of a background cell (image px).
constexpr double kBackgroundCellPx = 128.0;

Status checkParams(const SphereDetectorParams& p) {
  auto bad = [](const std::string& what) {
    return makeError(ErrorCode::InvalidArgument, "detectSpheres: " + what);
  };
  if (!(p.expected_radius_px >= 0.0) || !std::isfinite(p.expected_radius_px)) {
    return bad("expected_radius_px=" + std::to_string(p.expected_radius_px) + " must be >= 0");
  }
  if (p.expected_radius_px == 0.0 &&
      !(p.min_radius_px > 0.0 && p.max_radius_px > p.min_radius_px)) {
    return bad("radius range [" + std::to_string(p.min_radius_px) + ", " +
               std::to_string(p.max_radius_px) + "] px is empty");
  }
  if (!(p.min_area_ratio > 0.0 && p.max_area_ratio > p.min_area_ratio)) {
    return bad("area ratio range [" + std::to_string(p.min_area_ratio) + ", " +
               std::to_string(p.max_area_ratio) + "] is empty");
  }
  if (!(p.threshold_fraction > 0.0 && p.threshold_fraction < 1.0)) {
    return bad("threshold_fraction=" + std::to_string(p.threshold_fraction) + " is outside (0, 1)");
  }
  if (!(p.background_level >= 0.0 && p.background_level <= 255.0)) {
    return bad("background_level=" + std::to_string(p.background_level) + " is outside [0, 255]");
  }
  if (!(p.radius_tolerance > 0.0) || !(p.min_lens_radius_px >= 0.0) ||
      !(p.min_lens_contrast >= 0.0 && p.min_lens_contrast < 1.0) || p.min_consensus < 2 ||
      !(p.depth_tolerance > 0.0)) {
    return bad("dust tests: radius_tolerance=" + std::to_string(p.radius_tolerance) +
               " min_lens_radius_px=" + std::to_string(p.min_lens_radius_px) +
               " min_lens_contrast=" + std::to_string(p.min_lens_contrast) +
               " min_consensus=" + std::to_string(p.min_consensus) +
               " depth_tolerance=" + std::to_string(p.depth_tolerance) + " are not all valid");
  }
  if (!(p.smoothing_sigma_px >= 0.0 && p.smoothing_sigma_px <= 10.0)) {
    return bad("smoothing_sigma_px=" + std::to_string(p.smoothing_sigma_px) +
               " is outside [0, 10]");
  }
  return {};
}

double modeLevel(const Histogram256& h) {
  // 5-bin moving sum, mode, then the mean of +-6 levels around it.
  int best = 0;
  long long best_count = -1;
  for (int g = 2; g < 254; ++g) {
    const long long s = h[g - 2] + h[g - 1] + h[g] + h[g + 1] + h[g + 2];
    if (s > best_count) {
      best_count = s;
      best = g;
    }
  }
  double sum = 0.0;
  double n = 0.0;
  for (int g = std::max(0, best - 6); g <= std::min(255, best + 6); ++g) {
    sum += static_cast<double>(g) * static_cast<double>(h[g]);
    n += static_cast<double>(h[g]);
  }
  return n > 0.0 ? sum / n : static_cast<double>(best);
}

/// Sampling step for the background histogram: about 40000 samples or more (every pixel of a
/// small region, every fourth row and column of a full frame).
int histogramStep(const cv::Mat& region) {
  const double n = static_cast<double>(region.total());
  return std::clamp(static_cast<int>(std::sqrt(n / 40000.0)), 1, 4);
}

/// A CV_8UC1 view of `size` into `buf`, which only grows (ROI and full-frame calls alternate).
cv::Mat scratch(cv::Mat& buf, const cv::Size& size) {
  if (buf.rows < size.height || buf.cols < size.width) {
    buf.create(std::max(buf.rows, size.height), std::max(buf.cols, size.width), CV_8UC1);
  }
  return buf(cv::Rect(0, 0, size.width, size.height));
}

/// [1 2 1] / 4 in both directions (a 3x3 Gaussian of sigma 0.7), borders replicated; src and dst
/// of the same size, not shared.
void binomial3(const cv::Mat& src, cv::Mat& dst) {
  thread_local std::vector<std::uint16_t> col;  // a row's vertical sums, one replicated each side
  const int w = src.cols;
  col.resize(static_cast<std::size_t>(w) + 2);
  std::uint16_t* v = col.data() + 1;
  for (int y = 0; y < src.rows; ++y) {
    const std::uint8_t* a = src.ptr<std::uint8_t>(std::max(0, y - 1));
    const std::uint8_t* b = src.ptr<std::uint8_t>(y);
    const std::uint8_t* c = src.ptr<std::uint8_t>(std::min(src.rows - 1, y + 1));
    for (int x = 0; x < w; ++x) {
      v[x] = static_cast<std::uint16_t>(a[x] + 2 * b[x] + c[x]);
    }
    v[-1] = v[0];
    v[w] = v[w - 1];
    std::uint8_t* o = dst.ptr<std::uint8_t>(y);
    for (int x = 0; x < w; ++x) {
      o[x] = static_cast<std::uint8_t>((v[x - 1] + 2 * v[x] + v[x + 1] + 8) >> 4);
    }
  }
}

/// The configured Gaussian on a patch of an image: dst = the patch `r` of GaussianBlur(img) with
/// replicated borders (the patch's own border from the neighbouring pixels), k taps in 8-bit
/// fixed point as OpenCV's bit-exact 8-bit blur (within a gray level of it). cv::GaussianBlur
/// costs several microseconds of set-up per call, more than a patch of a sphere's size.
class PatchBlur {
 public:
  PatchBlur(int k, double sigma) : m_half(k / 2) {
    const cv::Mat g = cv::getGaussianKernel(k, sigma, CV_64F);
    int sum = 0;
    for (int i = 0; i < k; ++i) {
      m_c[static_cast<std::size_t>(i)] = static_cast<int>(std::lround(g.at<double>(i) * 256.0));
      sum += m_c[static_cast<std::size_t>(i)];
    }
    m_c[static_cast<std::size_t>(m_half)] += 256 - sum;
  }

  static constexpr int kMaxTaps = 41;  // smoothing_sigma_px <= 10

  void operator()(const cv::Mat& img, const cv::Rect& r, cv::Mat& dst) const {
    if (m_half == 2) {
      run<2>(img, r, dst);
    } else {
      run<0>(img, r, dst);
    }
  }

 private:
  /// H > 0: the kernel's half-width known at compile time (the loops unrolled and vectorized).
  template <int H>
  void run(const cv::Mat& img, const cv::Rect& r, cv::Mat& dst) const {
    const int half = H > 0 ? H : m_half;
    const int k = 2 * half + 1;
    const int w = r.width;
    const int lw = w + k - 1;
    thread_local std::vector<std::uint8_t> line;
    thread_local std::vector<std::uint16_t> rows;
    line.resize(static_cast<std::size_t>(lw));
    rows.resize(static_cast<std::size_t>(w) * (r.height + k - 1));
    std::uint8_t* ln = line.data();
    const int x0 = r.x - half;
    const bool inside = x0 >= 0 && x0 + lw <= img.cols;
    // Horizontal pass on the rows r.y - half .. r.y + height - 1 + half (clamped: replicated).
    for (int j = 0; j < r.height + k - 1; ++j) {
      const std::uint8_t* src = img.ptr<std::uint8_t>(std::clamp(r.y - half + j, 0, img.rows - 1));
      if (inside) {
        std::memcpy(ln, src + x0, static_cast<std::size_t>(lw));
      } else {
        for (int i = 0; i < lw; ++i) {
          ln[i] = src[std::clamp(x0 + i, 0, img.cols - 1)];
        }
      }
      std::uint16_t* out = &rows[static_cast<std::size_t>(j) * w];
      if constexpr (H > 0) {
        for (int x = 0; x < w; ++x) {
          unsigned acc = static_cast<unsigned>(m_c[H]) * ln[x + H];
          for (int t = 0; t < H; ++t) {
            acc += static_cast<unsigned>(m_c[static_cast<std::size_t>(t)]) *
                   (static_cast<unsigned>(ln[x + t]) + ln[x + k - 1 - t]);
          }
          out[x] = static_cast<std::uint16_t>(acc);
        }
      } else {
        std::fill(out, out + w, std::uint16_t{0});
        for (int t = 0; t < k; ++t) {
          const auto c = static_cast<std::uint16_t>(m_c[static_cast<std::size_t>(t)]);
          const std::uint8_t* in = ln + t;
          for (int x = 0; x < w; ++x) {
            out[x] = static_cast<std::uint16_t>(out[x] + c * in[x]);
          }
        }
      }
    }
    // Vertical pass, rounded.
    for (int y = 0; y < r.height; ++y) {
      std::uint8_t* o = dst.ptr<std::uint8_t>(y);
      const std::uint16_t* base = &rows[static_cast<std::size_t>(y) * w];
      for (int x = 0; x < w; ++x) {
        std::uint32_t acc = 1U << 15;
        for (int t = 0; t < k; ++t) {
          acc += static_cast<std::uint32_t>(m_c[static_cast<std::size_t>(t)]) *
                 base[static_cast<std::size_t>(t) * w + x];
        }
        o[x] = static_cast<std::uint8_t>(acc >> 16);
      }
    }
  }

  int m_half;
  std::array<int, kMaxTaps> m_c{};
};

/// Smoothing kernel size: the Gaussian truncated at 2 sigma (odd, >= 3). The taps beyond carry
/// under 1 % of the weight for sigma = 1 px, and the blur is the largest full-frame cost.
int smoothingKernelSize(double sigma) {
  return std::max(3, 2 * static_cast<int>(std::ceil(2.0 * sigma)) + 1);
}

struct Circle {
  double cx = 0.0;
  double cy = 0.0;
  double r = 0.0;
};

/// Algebraic (Kasa) circle fit.
bool kasaFit(const std::vector<Eigen::Vector2d>& pts, Circle& c) {
  if (pts.size() < 3) {
    return false;
  }
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (const auto& p : pts) {
    mean += p;
  }
  mean /= static_cast<double>(pts.size());
  Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
  Eigen::Vector3d b = Eigen::Vector3d::Zero();
  for (const auto& p : pts) {
    const Eigen::Vector2d q = p - mean;
    const Eigen::Vector3d row(q.x(), q.y(), 1.0);
    const double rhs = -(q.squaredNorm());
    A += row * row.transpose();
    b += row * rhs;
  }
  const Eigen::Vector3d s = A.ldlt().solve(b);
  const double cx = -0.5 * s(0);
  const double cy = -0.5 * s(1);
  const double r2 = cx * cx + cy * cy - s(2);
  if (!(r2 > 0.0) || !std::isfinite(r2)) {
    return false;
  }
  c = {cx + mean.x(), cy + mean.y(), std::sqrt(r2)};
  return true;
}

/// Gauss-Newton on sum (|p - c| - r)^2.
void geometricFit(const std::vector<Eigen::Vector2d>& pts, Circle& c) {
  for (int it = 0; it < 6; ++it) {
    Eigen::Matrix3d JtJ = Eigen::Matrix3d::Zero();
    Eigen::Vector3d Jtr = Eigen::Vector3d::Zero();
    for (const auto& p : pts) {
      const double dx = p.x() - c.cx;
      const double dy = p.y() - c.cy;
      const double d = std::sqrt(dx * dx + dy * dy);
      if (d < 1e-9) {
        continue;
      }
      const Eigen::Vector3d J(-dx / d, -dy / d, -1.0);
      const double res = d - c.r;
      JtJ += J * J.transpose();
      Jtr += J * res;
    }
    const Eigen::Vector3d step = JtJ.ldlt().solve(-Jtr);
    if (!step.allFinite()) {
      return;
    }
    c.cx += step(0);
    c.cy += step(1);
    c.r += step(2);
    if (step.norm() < 1e-5) {
      return;
    }
  }
}

/// Unit directions of n rays at angles 2 pi (k + 0.5) / n, computed once per n and thread.
const std::vector<cv::Point2d>& rayDirections(int n_rays) {
  thread_local std::vector<std::vector<cv::Point2d>> cache;
  const auto n = static_cast<std::size_t>(n_rays);
  if (cache.size() <= n) {
    cache.resize(n + 1);
  }
  std::vector<cv::Point2d>& dirs = cache[n];
  if (dirs.empty()) {
    dirs.reserve(n);
    for (int k = 0; k < n_rays; ++k) {
      const double a = 2.0 * kPi * (k + 0.5) / n_rays;
      dirs.emplace_back(std::cos(a), std::sin(a));
    }
  }
  return dirs;
}

/// True when bilinear sampling at (x, y) needs no bounds check, with a margin for the rounding of
/// the fixed-point steps between two such ends of a ray segment (the inside is convex).
inline bool safeToSample(const cv::Mat& img, double x, double y) {
  constexpr double kEps = 1e-3;
  return x >= kEps && y >= kEps && x < img.cols - 1 - kEps && y < img.rows - 1 - kEps;
}

/// Ray positions in fixed point, 1/65536 px (a ray is walked by adding a constant step, no
/// conversion per sample; the rounding drift over a ray's few dozen steps is under 1e-3 px).
constexpr int kPosBits = 16;
constexpr double kPosScale = 1 << kPosBits;
/// Bilinear sample without the bounds check at a fixed-point position (x, y >= 0 and inside):
/// the fraction taken to 1/2048 px, the result in units of 2^-22 gray levels.
constexpr int kFracBits = 11;
constexpr double kSampleUnit = 1.0 / (1 << (2 * kFracBits));
inline int sampleInsideFixed(const std::uint8_t* data, std::size_t step, int x, int y) {
  constexpr int kMask = (1 << kFracBits) - 1;
  constexpr int kDrop = kPosBits - kFracBits;
  const int fx = (x >> kDrop) & kMask;
  const int fy = (y >> kDrop) & kMask;
  const std::uint8_t* r0 = data + static_cast<std::size_t>(y >> kPosBits) * step + (x >> kPosBits);
  const std::uint8_t* r1 = r0 + step;
  const int top = (r0[0] << kFracBits) + fx * (r0[1] - r0[0]);
  const int bottom = (r1[0] << kFracBits) + fx * (r1[1] - r1[0]);
  return (top << kFracBits) + fy * (bottom - top);
}

/// Edge points along n_rays rays from (cx, cy), searching radii in [r_lo, r_hi] in steps of h.
void castRays(const cv::Mat& img, double cx, double cy, double r_lo, double r_hi, double h,
              int n_rays, std::vector<Eigen::Vector2d>& out) {
  out.clear();
  const int n = static_cast<int>((r_hi - r_lo) / h) + 1;
  if (n < 5) {
    return;
  }
  // The profile in units of kSampleUnit gray levels (the fixed-point sampler's), its derivative
  // as the difference of the two neighbours.
  thread_local std::vector<int> prof;
  prof.resize(static_cast<std::size_t>(n));
  int* ip = prof.data();
  const std::uint8_t* data = img.ptr<std::uint8_t>(0);
  const std::size_t step = img.step[0];
  const double r_end = r_lo + (n - 1) * h;
  for (const cv::Point2d& dir : rayDirections(n_rays)) {
    const double ca = dir.x;
    const double sa = dir.y;
    bool ok = true;
    if (safeToSample(img, cx + r_lo * ca, cy + r_lo * sa) &&
        safeToSample(img, cx + r_end * ca, cy + r_end * sa)) {
      // (Positions > 0: rounding by + 0.5; the steps of either sign by std::lround.)
      int x = static_cast<int>((cx + r_lo * ca) * kPosScale + 0.5);
      int y = static_cast<int>((cy + r_lo * sa) * kPosScale + 0.5);
      const int dx = static_cast<int>(std::lround(h * ca * kPosScale));
      const int dy = static_cast<int>(std::lround(h * sa * kPosScale));
      for (int i = 0; i < n; ++i, x += dx, y += dy) {
        ip[i] = sampleInsideFixed(data, step, x, y);
      }
    } else {
      for (int i = 0; i < n && ok; ++i) {
        const double r = r_lo + i * h;
        double g = 0.0;
        ok = detail::sampleBilinear(img, cx + r * ca, cy + r * sa, g);
        ip[i] = static_cast<int>(g / kSampleUnit + 0.5);
      }
    }
    if (!ok) {
      continue;
    }
    int best = -1;
    int best_d = 0;
    for (int i = 1; i + 1 < n; ++i) {
      const int d = ip[i + 1] - ip[i - 1];
      if (d > best_d) {
        best_d = d;
        best = i;
      }
    }
    // A real edge rises by several gray levels per pixel; interior peaks need both neighbours.
    if (best < 2 || best > n - 3 || kSampleUnit * best_d / (2.0 * h) < 2.0) {
      continue;
    }
    const double off = detail::parabolaPeak(static_cast<double>(ip[best] - ip[best - 2]),
                                            static_cast<double>(best_d),
                                            static_cast<double>(ip[best + 2] - ip[best]));
    const double r_edge = r_lo + (best + off) * h;
    out.emplace_back(cx + r_edge * ca, cy + r_edge * sa);
  }
}

/// Distance of p to the circle's centre minus its radius.
inline double circleResidual(const Eigen::Vector2d& p, const Circle& c) {
  const double dx = p.x() - c.cx;
  const double dy = p.y() - c.cy;
  return std::sqrt(dx * dx + dy * dy) - c.r;
}

/// Robust circle fit: Kasa, Gauss-Newton, drop points beyond 3 robust sigmas, refit.
bool robustCircle(std::vector<Eigen::Vector2d>& pts, Circle& c, double& rms) {
  if (!kasaFit(pts, c)) {
    return false;
  }
  geometricFit(pts, c);
  thread_local std::vector<double> absres;
  thread_local std::vector<double> sorted;
  thread_local std::vector<Eigen::Vector2d> kept;
  for (int pass = 0; pass < 2; ++pass) {
    absres.clear();
    for (const auto& p : pts) {
      absres.push_back(std::abs(circleResidual(p, c)));
    }
    sorted = absres;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<long>(sorted.size() / 2),
                     sorted.end());
    const double mad = sorted[sorted.size() / 2];
    const double cut = std::max(3.0 * 1.4826 * mad, 0.25);
    kept.clear();
    for (std::size_t i = 0; i < pts.size(); ++i) {
      if (absres[i] <= cut) {
        kept.push_back(pts[i]);
      }
    }
    if (kept.size() == pts.size() || kept.size() < 8) {
      break;
    }
    pts.swap(kept);
    geometricFit(pts, c);
  }
  double ss = 0.0;
  for (const auto& p : pts) {
    const double res = circleResidual(p, c);
    ss += res * res;
  }
  rms = std::sqrt(ss / static_cast<double>(pts.size()));
  return std::isfinite(c.cx) && std::isfinite(c.cy) && c.r > 0.0;
}

/// Centroid of (background - I) over a disc window around (u, v), re-centred and repeated. Signed
/// weights: the noise of the background pixels averages out instead of pulling the centroid to
/// the window centre, and a symmetric profile (dark rim, bright centre) keeps its centre.
/// floor and ceil of a >= 0 (std::floor and std::ceil are calls without SSE4.1).
inline int floorNonNeg(double a) {
  return static_cast<int>(a);
}
inline int ceilNonNeg(double a) {
  const int t = static_cast<int>(a);
  return t < a ? t + 1 : t;
}

bool momentCentre(const cv::Mat& img, double bg, double win_r, double& u, double& v) {
  for (int it = 0; it < 3; ++it) {
    if (!(u - win_r >= 0.0) || !(v - win_r >= 0.0)) {
      return false;
    }
    const int x0 = floorNonNeg(u - win_r);
    const int x1 = ceilNonNeg(u + win_r);
    const int y0 = floorNonNeg(v - win_r);
    const int y1 = ceilNonNeg(v + win_r);
    if (x1 >= img.cols || y1 >= img.rows) {
      return false;
    }
    // Row by row over the disc's span: integer sums of I and x * I, then the signed weights.
    double sw = 0.0;
    double su = 0.0;
    double sv = 0.0;
    const double r2 = win_r * win_r;
    for (int y = y0; y <= y1; ++y) {
      const double dy = y - v;
      const double rest = r2 - dy * dy;
      if (rest < 0.0) {
        continue;
      }
      const double half = std::sqrt(rest);
      const int xa = std::max(x0, ceilNonNeg(u - half));
      const int xb = std::min(x1, floorNonNeg(u + half));
      if (xb < xa) {
        continue;
      }
      const std::uint8_t* row = img.ptr<std::uint8_t>(y);
      std::uint32_t si = 0;
      std::uint32_t sxi = 0;
      for (int x = xa; x <= xb; ++x) {
        si += row[x];
        sxi += static_cast<std::uint32_t>(x - xa) * row[x];
      }
      const double n = xb - xa + 1;
      const double sum_x = 0.5 * n * (xa + xb);
      const double w_row = n * bg - si;
      sw += w_row;
      su += bg * sum_x - (static_cast<double>(sxi) + static_cast<double>(xa) * si);
      sv += w_row * y;
    }
    if (!(sw > 1.0)) {
      return false;
    }
    const double nu = su / sw;
    const double nv = sv / sw;
    if (std::hypot(nu - u, nv - v) > 0.5 * win_r) {
      return false;
    }
    u = nu;
    v = nv;
  }
  return true;
}

/// Mean radial profile of the smoothed image around (u, v) out to radius r (16 rays, 0.5 px
/// steps): lens contrast and central depth (see Sphere). False when a ray leaves the image.
bool radialProfile(const cv::Mat& img, double bg, double u, double v, double r, double& lens,
                   double& depth) {
  constexpr int kRays = 16;
  double centre = 0.0;
  if (!detail::sampleBilinear(img, u, v, centre)) {
    return false;
  }
  static const std::array<cv::Point2d, kRays> dirs = [] {
    std::array<cv::Point2d, kRays> d;
    for (int k = 0; k < kRays; ++k) {
      const double a = 2.0 * kPi * k / kRays;
      d[static_cast<std::size_t>(k)] = {std::cos(a), std::sin(a)};
    }
    return d;
  }();
  double i_min = centre;
  const std::uint8_t* data = img.ptr<std::uint8_t>(0);
  const std::size_t step = img.step[0];
  const bool inside = safeToSample(img, u - r, v - r) && safeToSample(img, u + r, v + r);
  for (double rr = 0.5; rr <= r; rr += 0.5) {
    double sum = 0.0;
    if (inside) {
      long long isum = 0;
      for (const cv::Point2d& dir : dirs) {
        isum += sampleInsideFixed(data, step, static_cast<int>((u + rr * dir.x) * kPosScale + 0.5),
                                  static_cast<int>((v + rr * dir.y) * kPosScale + 0.5));
      }
      sum = kSampleUnit * static_cast<double>(isum);
    } else {
      for (const cv::Point2d& dir : dirs) {
        double s = 0.0;
        if (!detail::sampleBilinear(img, u + rr * dir.x, v + rr * dir.y, s)) {
          return false;
        }
        sum += s;
      }
    }
    i_min = std::min(i_min, sum / kRays);
  }
  const double dark = bg - i_min;
  if (!(dark > 1.0) || !(bg > 0.0)) {
    return false;
  }
  lens = (centre - i_min) / dark;
  depth = dark / bg;
  return true;
}

/// The background level across the search image, for the threshold under uneven backlight and
/// vignetting (the frame's corners are ~10 % darker than its centre on the simulated plant, and a
/// threshold at 90 % of the frame's one level joined spheres near the left edge to the border).
/// The image is cut into cells of about `cell` px; each cell's level is its histogram's mode (as
/// the frame's, robust to the spheres covering part of it); a cell that departs by more than
/// kCellOutlier of the frame's level from the median of its neighbours (a cluster or the tool
/// over most of it) takes that median. Between cell centres the level is bilinear (cv::resize's
/// INTER_LINEAR grid: pixel x of the image is at (x + 0.5) / cell_width - 0.5 cells).
class BackgroundMap {
 public:
  /// Cells of about `cell` px (one when flat). The histograms are sampled on every `step`-th row
  /// and column, in one pass for all cells; their sum is the region's histogram (whole()).
  BackgroundMap(const cv::Mat& img, int cell, int step, bool flat) {
    const int gx = flat ? 1 : std::max(1, static_cast<int>(std::lround(img.cols / double(cell))));
    const int gy = flat ? 1 : std::max(1, static_cast<int>(std::lround(img.rows / double(cell))));
    m_cw = img.cols / double(gx);
    m_ch = img.rows / double(gy);
    m_level.create(gy, gx, CV_64F);
    // Cell by cell on the global sampling grid (every step-th row and column from 0), counted
    // into four interleaved partial histograms (a run of equal background pixels would otherwise
    // serialise on one counter).
    auto first = [step](int a) { return (a + step - 1) / step * step; };
    m_whole.fill(0);
    Histogram256 hc{};
    std::array<std::array<std::uint32_t, 256>, 4> part{};
    for (int j = 0; j < gy; ++j) {
      const int y0 = first(static_cast<int>(std::lround(j * m_ch)));
      const int y1 = static_cast<int>(std::lround((j + 1) * m_ch));
      for (int i = 0; i < gx; ++i) {
        const int x0 = first(static_cast<int>(std::lround(i * m_cw)));
        const int x1 = static_cast<int>(std::lround((i + 1) * m_cw));
        for (auto& p : part) {
          p.fill(0);
        }
        for (int y = y0; y < y1; y += step) {
          const std::uint8_t* row = img.ptr<std::uint8_t>(y);
          int x = x0;
          for (; x + 3 * step < x1; x += 4 * step) {
            ++part[0][row[x]];
            ++part[1][row[x + step]];
            ++part[2][row[x + 2 * step]];
            ++part[3][row[x + 3 * step]];
          }
          for (; x < x1; x += step) {
            ++part[0][row[x]];
          }
        }
        for (std::size_t g = 0; g < 256; ++g) {
          hc[g] = static_cast<long long>(part[0][g]) + part[1][g] + part[2][g] + part[3][g];
          m_whole[g] += hc[g];
        }
        m_level.at<double>(j, i) = modeLevel(hc);
      }
    }
  }

  /// The region's histogram (every cell's).
  const Histogram256& whole() const { return m_whole; }

  /// Sets one level (the frame's mode, or the given background) everywhere, or replaces each
  /// cell that departs from the median of its neighbours by more than kCellOutlier of `global`.
  void finish(double global, bool flat) {
    if (flat) {
      m_level.setTo(global);
      return;
    }
    const int gx = m_level.cols;
    const int gy = m_level.rows;
    const cv::Mat raw = m_level.clone();
    std::vector<double> nb;
    for (int j = 0; j < gy; ++j) {
      for (int i = 0; i < gx; ++i) {
        nb.clear();
        for (int b = std::max(0, j - 1); b <= std::min(gy - 1, j + 1); ++b) {
          for (int a = std::max(0, i - 1); a <= std::min(gx - 1, i + 1); ++a) {
            if (a != i || b != j) {
              nb.push_back(raw.at<double>(b, a));
            }
          }
        }
        if (nb.size() < 3) {
          continue;
        }
        std::sort(nb.begin(), nb.end());
        const std::size_t k = nb.size() / 2;
        const double med = nb.size() % 2 == 1 ? nb[k] : 0.5 * (nb[k - 1] + nb[k]);
        if (std::abs(raw.at<double>(j, i) - med) > kCellOutlier * global) {
          m_level.at<double>(j, i) = med;
        }
      }
    }
  }

  /// The level at (x, y) of the image the map was made on.
  double at(double x, double y) const {
    const double gx = std::clamp((x + 0.5) / m_cw - 0.5, 0.0, m_level.cols - 1.0);
    const double gy = std::clamp((y + 0.5) / m_ch - 0.5, 0.0, m_level.rows - 1.0);
    const int i = std::min(static_cast<int>(gx), m_level.cols - 2 < 0 ? 0 : m_level.cols - 2);
    const int j = std::min(static_cast<int>(gy), m_level.rows - 2 < 0 ? 0 : m_level.rows - 2);
    const int i1 = std::min(i + 1, m_level.cols - 1);
    const int j1 = std::min(j + 1, m_level.rows - 1);
    const double ax = gx - i;
    const double ay = gy - j;
    const double top = (1 - ax) * m_level.at<double>(j, i) + ax * m_level.at<double>(j, i1);
    const double bot = (1 - ax) * m_level.at<double>(j1, i) + ax * m_level.at<double>(j1, i1);
    return (1 - ay) * top + ay * bot;
  }

  /// Foreground (255) where img <= fraction * level, the level bilinear between cell centres.
  void threshold(const cv::Mat& img, double fraction, cv::Mat& thr_buf, cv::Mat& bin) const {
    if (m_level.total() == 1) {
      cv::threshold(img, bin, fraction * m_level.at<double>(0, 0), 255, cv::THRESH_BINARY_INV);
      return;
    }
    // Thresholds in gray levels, 0.5 below so that rounding in the resize gives their floor.
    cv::Mat t(m_level.size(), CV_8UC1);
    for (int j = 0; j < m_level.rows; ++j) {
      for (int i = 0; i < m_level.cols; ++i) {
        t.at<std::uint8_t>(j, i) =
            cv::saturate_cast<std::uint8_t>(fraction * m_level.at<double>(j, i) - 0.5);
      }
    }
    cv::Mat thr = scratch(thr_buf, img.size());
    cv::resize(t, thr, img.size(), 0, 0, cv::INTER_LINEAR);
    cv::compare(img, thr, bin, cv::CMP_LE);
  }

 private:
  static constexpr double kCellOutlier = 0.05;
  cv::Mat m_level;
  Histogram256 m_whole{};
  double m_cw = 1.0;
  double m_ch = 1.0;
};

}  // namespace

Status checkSphereRadiusFloor(double expected_radius_px) {
  if (expected_radius_px > 0.0 && expected_radius_px < kSphereRadiusFloorPx) {
    char text[160];
    std::snprintf(
        text, sizeof text,
        "spheres of %.2f px radius are below the detector's floor of %.1f px at this zoom "
        "(zoom in, or use larger spheres)",
        expected_radius_px, kSphereRadiusFloorPx);
    return makeError(ErrorCode::OutOfRange, text);
  }
  return {};
}

Expected<double> backgroundLevel(const cv::Mat& region) {
  if (Status s = checkMono8(region, "backgroundLevel"); !s) {
    return s;
  }
  const Histogram256 h = histogram(region, region.total() > 40000 ? 2 : 1);
  if (Status s = checkExposure(h, "backgroundLevel"); !s) {
    return s;
  }
  return modeLevel(h);
}

Expected<Sphere> refineSphere(const cv::Mat& smoothed, double u0_px, double v0_px, double r0_px) {
  if (Status s = checkMono8(smoothed, "refineSphere"); !s) {
    return s;
  }
  if (!(r0_px > 0.5) || !std::isfinite(u0_px) || !std::isfinite(v0_px)) {
    return makeError(ErrorCode::InvalidArgument,
                     "refineSphere: start radius r0_px=" + std::to_string(r0_px) + " is not > 0.5");
  }
  std::vector<Eigen::Vector2d> pts;
  Circle c{u0_px, v0_px, r0_px};
  double rms = 0.0;
  for (int pass = 0; pass < 2; ++pass) {
    const double half = pass == 0 ? std::max(3.0, 0.45 * c.r) : std::max(2.0, 0.25 * c.r);
    const double r_lo = std::max(0.5, c.r - half);
    const double r_hi = c.r + half;
    // The first pass only has to find the edge from the rough start: half the rays, and 0.5 px
    // steps unless the sphere is small.
    const int full_rays = std::clamp(static_cast<int>(2.0 * kPi * c.r), 24, 128);
    const int n_rays = pass == 0 ? std::max(24, full_rays / 2) : full_rays;
    const double h =
        r_hi - r_lo > (pass == 0 ? 6.5 : 12.0) || (pass == 1 && c.r >= 8.0) ? 0.5 : 0.25;
    castRays(smoothed, c.cx, c.cy, r_lo, r_hi, h, n_rays, pts);
    if (pts.size() < 8 || static_cast<int>(pts.size()) * 2 < n_rays) {
      return makeError(ErrorCode::NotSupported,
                       "refineSphere: only " + std::to_string(pts.size()) + " of " +
                           std::to_string(n_rays) + " rays found an edge near (" +
                           std::to_string(u0_px) + ", " + std::to_string(v0_px) + ")");
    }
    Circle fitted;
    if (!robustCircle(pts, fitted, rms)) {
      return makeError(ErrorCode::NotSupported, "refineSphere: the circle fit is degenerate");
    }
    c = fitted;
  }
  Sphere out;
  out.u_px = c.cx;
  out.v_px = c.cy;
  out.radius_px = c.r;
  out.fit_rms_px = rms;
  out.edge_points = static_cast<int>(pts.size());
  return out;
}

Expected<SphereDetections> detectSpheres(const cv::Mat& image, const SphereDetectorParams& params,
                                         const cv::Rect& roi_in) {
  if (Status s = checkMono8(image, "detectSpheres"); !s) {
    return s;
  }
  if (Status s = checkParams(params); !s) {
    return s;
  }
  if (Status s = checkSphereRadiusFloor(params.expected_radius_px); !s) {
    return s.withContext("detectSpheres");
  }
  auto roi_or = resolveRoi(image, roi_in, "detectSpheres");
  if (!roi_or) {
    return roi_or.error();
  }
  const cv::Rect roi = *roi_or;
  const double r_exp = params.expected_radius_px;
  if (roi.width < 5 || roi.height < 5) {
    return makeError(ErrorCode::OutOfRange, "detectSpheres: ROI of " + std::to_string(roi.width) +
                                                "x" + std::to_string(roi.height) +
                                                " px is too small");
  }

  // The search image: where the spheres are large enough (kHalfResMinRadiusPx) on a large region,
  // the region at half resolution (2x2 means, then a 3x3 Gaussian), otherwise the region smoothed
  // at full resolution. Thresholds, contours and the shape tests work on it; the sub-pixel fits
  // work on the full-resolution image smoothed with the configured Gaussian, on the whole padded
  // region (full resolution) or on a patch around each candidate (half resolution: the frame-wide
  // Gaussian was the largest cost, and the patches cover a tenth of a frame of spheres).
  const double r_small =
      r_exp > 0.0 ? r_exp * (1.0 - params.radius_tolerance) : params.min_radius_px;
  const double r_large =
      r_exp > 0.0 ? r_exp * (1.0 + params.radius_tolerance) : params.max_radius_px;
  const int f = r_small >= kHalfResMinRadiusPx && roi.area() >= kHalfResMinAreaPx ? 2 : 1;
  const int pad =
      params.smoothing_sigma_px > 0.0 ? smoothingKernelSize(params.smoothing_sigma_px) / 2 + 1 : 1;
  // Smooth a slightly padded region so the ROI's own border is not distorted.
  const cv::Rect padded = clipRoi(
      image.size(), cv::Rect(roi.x - pad, roi.y - pad, roi.width + 2 * pad, roi.height + 2 * pad));
  const int k = smoothingKernelSize(params.smoothing_sigma_px);
  const PatchBlur blur(k, params.smoothing_sigma_px > 0.0 ? params.smoothing_sigma_px : 1.0);
  // Per-thread buffers: a full frame is not reallocated on every call.
  thread_local cv::Mat smoothed_buf;
  thread_local cv::Mat half_buf;
  thread_local cv::Mat bin_buf;
  thread_local cv::Mat thr_buf;
  thread_local cv::Mat patch_buf;
  cv::Mat smoothed;  // f == 1: the padded region smoothed
  cv::Mat search;    // the search image: the ROI at 1 / f resolution
  if (f == 1) {
    if (params.smoothing_sigma_px > 0.0) {
      smoothed = scratch(smoothed_buf, padded.size());
      cv::GaussianBlur(image(padded), smoothed, cv::Size(k, k), params.smoothing_sigma_px,
                       params.smoothing_sigma_px, cv::BORDER_REPLICATE);
    } else {
      smoothed = image(padded);
    }
    const cv::Point off = roi.tl() - padded.tl();
    search = smoothed(cv::Rect(off.x, off.y, roi.width, roi.height));
  } else {
    const cv::Rect even(roi.x, roi.y, roi.width & ~1, roi.height & ~1);
    cv::Mat half = scratch(half_buf, even.size() / 2);
    cv::resize(image(even), half, half.size(), 0, 0, cv::INTER_AREA);
    if (params.smoothing_sigma_px > 0.0) {
      search = scratch(smoothed_buf, half.size());
      binomial3(half, search);
    } else {
      search = half;
    }
  }

  SphereDetections out;
  // Cells of at least kBackgroundCellPx and six of the largest radius (a sphere never covers most
  // of one); one level for the region when the background is given.
  const bool flat = params.background_level > 0.0;
  const int cell = static_cast<int>(std::ceil(std::max(kBackgroundCellPx, 6.0 * r_large) / f));
  BackgroundMap bg(search, cell, histogramStep(search), flat);
  if (Status s = checkExposure(bg.whole(), "detectSpheres"); !s) {
    return s;
  }
  out.background_level = flat ? params.background_level : modeLevel(bg.whole());
  out.threshold = params.threshold_fraction * out.background_level;
  bg.finish(out.background_level, flat);

  cv::Mat bin = scratch(bin_buf, search.size());
  bg.threshold(search, params.threshold_fraction, thr_buf, bin);
  std::vector<std::vector<cv::Point>> contours;
  std::vector<cv::Vec4i> hierarchy;
  cv::findContours(bin, contours, hierarchy, cv::RETR_CCOMP, cv::CHAIN_APPROX_SIMPLE);

  const double f2 = static_cast<double>(f) * f;
  // Search pixel (x, y) is centred on image pixel roi.tl + f (x, y) + (f - 1) / 2.
  const double centre_off = 0.5 * (f - 1);
  std::vector<bool> unresolved;  // parallel to out.spheres
  for (std::size_t i = 0; i < contours.size(); ++i) {
    if (hierarchy[i][3] >= 0) {
      continue;  // a hole (the bright lens-effect centre): belongs to its outline
    }
    const auto& c = contours[i];
    const cv::Rect br = cv::boundingRect(c);
    // Pixel-centre polygon area + half the perimeter ~ the pixel count of the blob (in image px).
    const double area_s = cv::contourArea(c) + 0.5 * cv::arcLength(c, true) + 1.0;
    const double area = f2 * area_s;
    const double r_eq = std::sqrt(area / kPi);
    bool too_small = false;
    bool too_large = false;
    if (r_exp > 0.0) {
      // The 90 % contour of a blurred edge lies about a pixel outside it.
      const double r_thr = r_exp + 1.0;
      const double ratio = area / (kPi * r_thr * r_thr);
      too_small = ratio < params.min_area_ratio;
      too_large = ratio > params.max_area_ratio;
    } else {
      too_small = r_eq < params.min_radius_px;
      too_large = r_eq > params.max_radius_px * 1.3;
    }
    if (too_small) {
      ++out.rejected_small;
      continue;
    }
    if (br.x <= 0 || br.y <= 0 || br.x + br.width >= search.cols ||
        br.y + br.height >= search.rows) {
      ++out.rejected_border;
      continue;
    }
    if (too_large) {
      ++out.rejected_large;
      continue;
    }
    cv::Point2f enc_c;
    float enc_r = 0.0F;
    cv::minEnclosingCircle(c, enc_c, enc_r);
    const double enc = static_cast<double>(enc_r) + 0.5;
    const double fill = area_s / (kPi * enc * enc);
    if (fill < params.min_fill_ratio) {
      ++out.rejected_shape;
      continue;
    }
    const cv::Moments m = cv::moments(c);
    if (m.m00 <= 0.0) {
      ++out.rejected_shape;
      continue;
    }
    // The candidate in image coordinates, and the smoothed image its fits work on (origin org).
    const double u_img = roi.x + f * (m.m10 / m.m00) + centre_off;
    const double v_img = roi.y + f * (m.m01 / m.m00) + centre_off;
    const double r0 = std::max(1.0, r_eq - 0.5);
    cv::Mat sm;
    cv::Point org;
    if (f == 1) {
      sm = smoothed;
      org = padded.tl();
    } else {
      // Reach of the rays: the first cast to r0 + 0.45 r0 from the contour's centre (the patch
      // is centred on its pixel: up to 1 px off), the second to 1.25 r from the fitted centre
      // (r < r0 for a sphere), plus the bilinear neighbour. A ray that leaves the patch is
      // dropped, as at the image border.
      const int reach = static_cast<int>(std::ceil(1.45 * r0 + 3.0));
      const cv::Rect patch = clipRoi(image.size(), cv::Rect(static_cast<int>(u_img) - reach,
                                                            static_cast<int>(v_img) - reach,
                                                            2 * reach + 1, 2 * reach + 1)) &
                             padded;
      sm = scratch(patch_buf, patch.size());
      if (params.smoothing_sigma_px > 0.0) {
        blur(image, patch, sm);
      } else {
        image(patch).copyTo(sm);
      }
      org = patch.tl();
    }
    const double u0 = u_img - org.x;
    const double v0 = v_img - org.y;
    auto sph = refineSphere(sm, u0, v0, r0);
    if (!sph || sph->fit_rms_px > params.max_fit_rms_px ||
        std::hypot(sph->u_px - u0, sph->v_px - v0) > 0.5 * r0 + 1.0 || sph->radius_px < 0.6 * r0 ||
        sph->radius_px > 1.4 * r0 + 1.0) {
      ++out.rejected_shape;
      continue;
    }
    if (r_exp == 0.0 &&
        (sph->radius_px < params.min_radius_px || sph->radius_px > params.max_radius_px)) {
      sph->radius_px < params.min_radius_px ? ++out.rejected_small : ++out.rejected_large;
      continue;
    }
    if (r_exp > 0.0 && std::abs(sph->radius_px - r_exp) > params.radius_tolerance * r_exp + 0.15) {
      ++out.rejected_dust;
      continue;
    }
    // The background level under this sphere.
    const double level = bg.at((sph->u_px + org.x - roi.x - centre_off) / f,
                               (sph->v_px + org.y - roi.y - centre_off) / f);
    if (!radialProfile(sm, level, sph->u_px, sph->v_px, sph->radius_px, sph->lens_contrast,
                       sph->depth)) {
      ++out.rejected_shape;
      continue;
    }
    const bool resolved =
        params.min_lens_radius_px > 0.0 && sph->radius_px >= params.min_lens_radius_px;
    if (resolved && sph->lens_contrast < params.min_lens_contrast) {
      ++out.rejected_dust;
      continue;
    }
    Sphere s = *sph;
    s.u_px += org.x;
    s.v_px += org.y;
    s.background_level = level;
    {
      // The intensity centroid of the raw image uses every pixel of the disc, not only the edge:
      // several times less noisy. A neighbour or speck inside its window pulls it away from the
      // edge fit, which then stays.
      double u = s.u_px;
      double v = s.v_px;
      if (momentCentre(image, level, s.radius_px + 3.0, u, v) &&
          std::hypot(u - s.u_px, v - s.v_px) < kMomentAgreementPx) {
        s.u_px = u;
        s.v_px = v;
      }
    }
    out.spheres.push_back(s);
    unresolved.push_back(!resolved);
  }
  // Depth consensus of the unresolved candidates (see the header).
  {
    std::vector<double> depths;
    for (std::size_t i = 0; i < out.spheres.size(); ++i) {
      if (unresolved[i]) {
        depths.push_back(out.spheres[i].depth);
      }
    }
    if (static_cast<int>(depths.size()) >= params.min_consensus) {
      std::nth_element(depths.begin(), depths.begin() + static_cast<long>(depths.size() / 2),
                       depths.end());
      const double median = depths[depths.size() / 2];
      std::vector<Sphere> kept;
      for (std::size_t i = 0; i < out.spheres.size(); ++i) {
        if (unresolved[i] &&
            std::abs(out.spheres[i].depth - median) > params.depth_tolerance * median) {
          ++out.rejected_dust;
        } else {
          kept.push_back(out.spheres[i]);
        }
      }
      out.spheres.swap(kept);
    }
  }
  std::sort(out.spheres.begin(), out.spheres.end(), [](const Sphere& a, const Sphere& b) {
    return a.v_px != b.v_px ? a.v_px < b.v_px : a.u_px < b.u_px;
  });
  return out;
}

}  // namespace umanip::vision
