// SPDX-License-Identifier: GPL-3.0-or-later
// The optics of the simulator: analytic rendering of a backlit scene into a float buffer, one
// object at a time inside its bounding box, then shot and read noise and quantisation to Mono8.
//
//  - Background: backlight x exposure x gain sets the grey level (235 by default), with a mild
//    vignetting. Objects multiply it by their transmission (backlit, so they darken or, for the
//    lens-like centre of a sphere, brighten).
//  - Microspheres: a radial transmission profile (bright centre, dark rim, faint halo outside)
//    blurred exactly by a Gaussian PSF with the radial (Hankel) form of the 2-D convolution, then
//    sampled at pixel centres. The PSF sigma includes the pixel's box filter (1/12 px^2), so the
//    intensity centroid of an isolated sphere falls on project(centre).
//  - Tools, dust, calibration features: convex polygons (projected 3-D prisms) with an erf edge
//    whose sigma follows each pixel's depth (a plane fitted to the projected vertices' depths).
//  - Defocus: sigma from the numerical aperture and the depth (World::blurPx).
#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>

#include <Eigen/Dense>
#include <opencv2/core.hpp>

#include "devices/sim/WorldState.h"

namespace umanip::sim::detail {

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

/// e^-x I0(x) for x >= 0 (Abramowitz & Stegun 9.8.1, 9.8.2; relative error < 2e-7).
double besselI0e(double x) {
  if (x < 3.75) {
    double t = x / 3.75;
    t *= t;
    double i0 =
        1.0 +
        t * (3.5156229 +
             t * (3.0899424 + t * (1.2067492 + t * (0.2659732 + t * (0.0360768 + t * 0.0045813)))));
    return i0 * std::exp(-x);
  }
  double t = 3.75 / x;
  double p = 0.39894228 +
             t * (0.01328592 +
                  t * (0.00225319 +
                       t * (-0.00157565 +
                            t * (0.00916281 +
                                 t * (-0.02057706 +
                                      t * (0.02635537 + t * (-0.01647633 + t * 0.00392377)))))));
  return p / std::sqrt(x);
}

double smooth(double a, double b, double t) {
  t = std::clamp(t, 0.0, 1.0);
  t = t * t * (3 - 2 * t);
  return a + (b - a) * t;
}

/// Sharp transmission of a backlit polystyrene sphere at normalised radius rho = r / R.
double sphereTransmission(double rho) {
  static constexpr std::array<std::array<double, 2>, 8> in = {{{0.0, 1.085},
                                                               {0.16, 1.075},
                                                               {0.32, 0.78},
                                                               {0.50, 0.42},
                                                               {0.72, 0.26},
                                                               {0.90, 0.17},
                                                               {0.97, 0.22},
                                                               {1.0, 0.34}}};
  if (rho < 1.0) {
    for (std::size_t i = 1; i < in.size(); ++i) {
      if (rho <= in[i][0]) {
        return smooth(in[i - 1][1], in[i][1], (rho - in[i - 1][0]) / (in[i][0] - in[i - 1][0]));
      }
    }
    return in.back()[1];
  }
  if (rho < 1.07) {
    return smooth(1.035, 1.02, (rho - 1.0) / 0.07);  // faint bright halo just outside the rim
  }
  if (rho < 1.15) {
    return smooth(1.02, 1.0, (rho - 1.07) / 0.08);
  }
  return 1.0;
}
constexpr double kSphereExtent = 1.15;  ///< sphereTransmission is 1 beyond this rho

/// Standard normal CDF by table (|x| <= 6), linear interpolation.
class PhiTable {
 public:
  PhiTable() {
    for (int i = 0; i < kN; ++i) {
      double x = -kMax + 2 * kMax * i / (kN - 1);
      m_v[i] = static_cast<float>(0.5 * std::erfc(-x / std::numbers::sqrt2));
    }
  }
  float operator()(double x) const {
    double f = (x + kMax) * ((kN - 1) / (2 * kMax));
    if (f <= 0) {
      return 0.0f;
    }
    if (f >= kN - 1) {
      return 1.0f;
    }
    int i = static_cast<int>(f);
    float w = static_cast<float>(f - i);
    return m_v[i] + w * (m_v[i + 1] - m_v[i]);
  }

 private:
  static constexpr int kN = 2049;
  static constexpr double kMax = 6.0;
  std::array<float, kN> m_v{};
};
const PhiTable& phi() {
  static const PhiTable t;
  return t;
}

/// What a render pass needs to know about the camera, computed once per frame.
struct View {
  const World* w = nullptr;
  const CameraState* c = nullptr;
  CameraTruth t;
  Eigen::Matrix3d R;
  double sigma_diff_um = 0;
  cv::Mat* S = nullptr;  ///< CV_32F, grey level before noise

  ImagePoint px(const Eigen::Vector3d& p) const { return *w->projectPx(*c, p, false); }
  double depth(const Eigen::Vector3d& p) const { return w->depthUm(*c, p); }
  double sigmaPx(double depth_um) const {
    double half = 0.5 * t.dof_um;
    double d_eff = std::sqrt(depth_um * depth_um + half * half) - half;
    double geo = 0.5 * t.na * d_eff;
    double px = std::sqrt(sigma_diff_um * sigma_diff_um + geo * geo) / t.um_per_px;
    px = std::min(px, w->optics.max_blur_px);
    return std::sqrt(px * px + 1.0 / 12.0);  // with the pixel's box filter
  }
  /// Local image scale of radial distortion at an image point (tangential factor).
  double distortionScale(const ImagePoint& p) const {
    double du = (p.u_px - 0.5 * (c->width - 1)) * c->pixel_um;
    double dv = (p.v_px - 0.5 * (c->height - 1)) * c->pixel_um;
    return 1.0 / (1.0 + c->kappa1 * (du * du + dv * dv));
  }
};

template <typename Profile>
std::vector<float> blurredProfile(double R_px, double sigma_px, double extent, double h_out,
                                  int n_out, Profile&& T);

/// Multiplies S by the Gaussian-blurred radial profile T(r / R) centred at (uc, vc); profile_id
/// names T for the cache.
template <typename Profile>
void renderRadial(const View& v, int profile_id, double uc, double vc, double R_px, double sigma_px,
                  double extent, Profile&& T) {
  cv::Mat& S = *v.S;
  const double rmax = extent * R_px + 4.0 * sigma_px + 1.0;
  const int u0 = std::max(0, static_cast<int>(std::floor(uc - rmax)));
  const int u1 = std::min(S.cols - 1, static_cast<int>(std::ceil(uc + rmax)));
  const int v0 = std::max(0, static_cast<int>(std::floor(vc - rmax)));
  const int v1 = std::min(S.rows - 1, static_cast<int>(std::ceil(vc + rmax)));
  if (u0 > u1 || v0 > v1) {
    return;
  }
  // Blurred profile B(r) = 1 + int (T(r') - 1) K(r, r') dr', K the radial Gaussian kernel:
  // K = r'/s^2 exp(-(r - r')^2 / 2s^2) I0e(r r' / s^2). Cached per (profile, R, sigma): a static
  // or translating object costs only its pixel loop.
  const double h_out = std::clamp(0.3 * sigma_px, 0.05, 2.0);
  const int n_out = static_cast<int>(std::ceil(rmax / h_out)) + 2;
  auto key = std::make_tuple(profile_id, R_px, sigma_px);
  auto& cache = v.w->profile_cache;
  auto hit = cache.find(key);
  if (hit == cache.end()) {
    if (cache.size() > 512) {
      cache.clear();
    }
    hit = cache.emplace(key, blurredProfile(R_px, sigma_px, extent, h_out, n_out, T)).first;
  }
  const std::vector<float>& prof = hit->second;
  const float inv_h = static_cast<float>(1.0 / h_out);
  for (int y = v0; y <= v1; ++y) {
    float* row = S.ptr<float>(y);
    const float dy = static_cast<float>(y - vc);
    for (int x = u0; x <= u1; ++x) {
      const float dx = static_cast<float>(x - uc);
      const float r = std::sqrt(dx * dx + dy * dy);
      const float f = r * inv_h;
      const int i = static_cast<int>(f);
      if (i >= n_out - 1) {
        continue;
      }
      const float w = f - static_cast<float>(i);
      row[x] *= prof[i] + w * (prof[i + 1] - prof[i]);
    }
  }
}

template <typename Profile>
std::vector<float> blurredProfile(double R_px, double sigma_px, double extent, double h_out,
                                  int n_out, Profile&& T) {
  const double s2 = sigma_px * sigma_px;
  const double h_in = std::clamp(0.3 * sigma_px, 0.02, std::max(0.02, std::min(1.0, R_px / 20.0)));
  const double rin_max = extent * R_px;
  const int n_in = std::max(1, static_cast<int>(std::ceil(rin_max / h_in)));
  std::vector<double> rin(n_in), tin(n_in);
  for (int j = 0; j < n_in; ++j) {
    rin[j] = (j + 0.5) * rin_max / n_in;
    tin[j] = T(rin[j] / R_px) - 1.0;
  }
  const double hj = rin_max / n_in;
  std::vector<float> prof(n_out);
  for (int i = 0; i < n_out; ++i) {
    double r = i * h_out;
    int j0 = std::max(0, static_cast<int>((r - 5 * sigma_px) / hj));
    int j1 = std::min(n_in - 1, static_cast<int>((r + 5 * sigma_px) / hj) + 1);
    double acc = 0;
    for (int j = j0; j <= j1; ++j) {
      if (tin[j] == 0.0) {
        continue;
      }
      double rp = rin[j];
      double dr = r - rp;
      acc += tin[j] * (rp / s2) * std::exp(-dr * dr / (2 * s2)) * besselI0e(r * rp / s2);
    }
    prof[i] = static_cast<float>(1.0 + acc * hj);
  }
  return prof;
}

struct P2 {
  double x, y;
};

std::vector<P2> convexHull(std::vector<P2> p) {
  std::sort(p.begin(), p.end(),
            [](const P2& a, const P2& b) { return a.x < b.x || (a.x == b.x && a.y < b.y); });
  if (p.size() < 3) {
    return p;
  }
  auto cross = [](const P2& o, const P2& a, const P2& b) {
    return (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
  };
  std::vector<P2> h(2 * p.size());
  std::size_t k = 0;
  for (const auto& q : p) {
    while (k >= 2 && cross(h[k - 2], h[k - 1], q) <= 0) {
      --k;
    }
    h[k++] = q;
  }
  for (std::size_t i = p.size() - 1, t = k + 1; i > 0; --i) {
    const auto& q = p[i - 1];
    while (k >= t && cross(h[k - 2], h[k - 1], q) <= 0) {
      --k;
    }
    h[k++] = q;
  }
  h.resize(k - 1);
  return h;
}

/// Renders the projection of a convex 3-D solid given by its vertices: transmission t_in inside,
/// an erf edge whose sigma follows the depth (plane fit over the vertices).
void renderSolid(const View& v, const std::vector<Eigen::Vector3d>& verts, double t_in) {
  std::vector<P2> pts;
  Eigen::MatrixXd A(static_cast<int>(verts.size()), 3);
  Eigen::VectorXd b(static_cast<int>(verts.size()));
  double smax = 0;
  for (std::size_t i = 0; i < verts.size(); ++i) {
    ImagePoint p = v.px(verts[i]);
    pts.push_back({p.u_px, p.v_px});
    double d = v.depth(verts[i]);
    A.row(static_cast<int>(i)) << 1.0, p.u_px, p.v_px;
    b(static_cast<int>(i)) = d;
    smax = std::max(smax, v.sigmaPx(d));
  }
  Eigen::Vector3d plane = A.colPivHouseholderQr().solve(b);
  if (!plane.allFinite()) {
    plane = Eigen::Vector3d(b.mean(), 0, 0);
  }
  std::vector<P2> hull = convexHull(pts);
  if (hull.size() < 3) {
    return;
  }
  double cx = 0, cy = 0;
  for (const auto& q : hull) {
    cx += q.x;
    cy += q.y;
  }
  cx /= static_cast<double>(hull.size());
  cy /= static_cast<double>(hull.size());
  struct Edge {
    double nx, ny, c;  // n . x - c = signed distance (positive outside)
  };
  std::vector<Edge> edges;
  for (std::size_t i = 0; i < hull.size(); ++i) {
    const P2& a = hull[i];
    const P2& q = hull[(i + 1) % hull.size()];
    double ex = q.x - a.x, ey = q.y - a.y;
    double len = std::hypot(ex, ey);
    if (len < 1e-12) {
      continue;
    }
    double nx = ey / len, ny = -ex / len;
    if (nx * (cx - a.x) + ny * (cy - a.y) > 0) {
      nx = -nx;
      ny = -ny;
    }
    edges.push_back({nx, ny, nx * a.x + ny * a.y});
  }
  cv::Mat& S = *v.S;
  // Only the part inside the image matters: the largest sigma there is at a hull vertex inside
  // the image or at an image corner (sigma follows a plane), which keeps the margin of a long,
  // tilted tool (whose far end is very blurred and far away) small.
  {
    auto sigAt = [&](double x, double y) {
      return v.sigmaPx(plane(0) + plane(1) * x + plane(2) * y);
    };
    double sin = 0;
    for (auto [x, y] : {std::pair{0.0, 0.0}, std::pair{S.cols - 1.0, 0.0},
                        std::pair{0.0, S.rows - 1.0}, std::pair{S.cols - 1.0, S.rows - 1.0}}) {
      sin = std::max(sin, sigAt(x, y));
    }
    for (const auto& q : hull) {
      if (q.x >= 0 && q.y >= 0 && q.x <= S.cols - 1 && q.y <= S.rows - 1) {
        sin = std::max(sin, sigAt(q.x, q.y));
      }
    }
    smax = std::min(smax, sin);
  }
  const double m = 4.5 * smax + 1.0;
  double ymin = 1e300, ymax = -1e300;
  for (const auto& q : hull) {
    ymin = std::min(ymin, q.y);
    ymax = std::max(ymax, q.y);
  }
  const int y0 = std::max(0, static_cast<int>(std::floor(ymin - m)));
  const int y1 = std::min(S.rows - 1, static_cast<int>(std::ceil(ymax + m)));
  const auto& Phi = phi();
  const float tin = static_cast<float>(t_in);
  const bool constSigma = std::abs(plane(1)) + std::abs(plane(2)) < 1e-9;
  const double sigma_const = v.sigmaPx(plane(0));
  for (int y = y0; y <= y1; ++y) {
    double lo = 0, hi = S.cols - 1;
    bool empty = false;
    for (const auto& e : edges) {
      // e.nx * x + e.ny * y - e.c <= m
      double rhs = m - (e.ny * y - e.c);
      if (std::abs(e.nx) < 1e-12) {
        if (rhs < 0) {
          empty = true;
        }
      } else if (e.nx > 0) {
        hi = std::min(hi, rhs / e.nx);
      } else {
        lo = std::max(lo, rhs / e.nx);
      }
    }
    if (empty || lo > hi) {
      continue;
    }
    // Deep inside (every edge farther than 6 sigma): plain transmission, no edge evaluation.
    double ilo = lo, ihi = hi;
    bool inner = true;
    for (const auto& e : edges) {
      double rhs = -6.0 * smax - (e.ny * y - e.c);
      if (std::abs(e.nx) < 1e-12) {
        inner = inner && rhs >= 0;
      } else if (e.nx > 0) {
        ihi = std::min(ihi, rhs / e.nx);
      } else {
        ilo = std::max(ilo, rhs / e.nx);
      }
    }
    const int xi0 = inner ? static_cast<int>(std::ceil(ilo)) : 1;
    const int xi1 = inner ? static_cast<int>(std::floor(ihi)) : 0;
    float* row = S.ptr<float>(y);
    const int x0 = std::max(0, static_cast<int>(std::floor(lo)));
    const int x1 = std::min(S.cols - 1, static_cast<int>(std::ceil(hi)));
    for (int x = x0; x <= x1; ++x) {
      if (x >= xi0 && x <= xi1) {
        row[x] *= tin;
        continue;
      }
      double sd = -1e300;
      for (const auto& e : edges) {
        sd = std::max(sd, e.nx * x + e.ny * y - e.c);
      }
      double sig = constSigma ? sigma_const : v.sigmaPx(plane(0) + plane(1) * x + plane(2) * y);
      float out = Phi(sd / sig);  // 1 outside, 0 deep inside
      row[x] *= tin + (1.0f - tin) * out;
    }
  }
}

/// Prism: a planar polygon (world) extruded by `height` along +z.
std::vector<Eigen::Vector3d> prism(const std::vector<Eigen::Vector3d>& base, double height) {
  std::vector<Eigen::Vector3d> out = base;
  for (const auto& p : base) {
    out.push_back(p + Eigen::Vector3d(0, 0, height));
  }
  return out;
}

void renderProbe(const View& v) {
  const World& w = *v.w;
  const ProbeGeom& g = w.probe;
  Eigen::Vector3d tip = w.probe_tip_true;
  double az = g.azimuth_deg * kDeg, tl = g.tilt_deg * kDeg;
  Eigen::Vector3d back(std::cos(az) * std::cos(tl), std::sin(az) * std::cos(tl), std::sin(tl));
  Eigen::Vector3d side(-std::sin(az), std::cos(az), 0);
  double hw = 0.5 * g.width_um;
  std::vector<Eigen::Vector3d> base = {
      tip, tip + g.taper_um * back + hw * side, tip + g.taper_um * back - hw * side,
      tip + g.length_um * back + hw * side, tip + g.length_um * back - hw * side};
  renderSolid(v, prism(base, g.thickness_um), g.transmission);
}

void renderGripper(const View& v) {
  const World& w = *v.w;
  const GripperGeom& g = w.gripper;
  Eigen::Vector3d c = w.gripperCentre();
  double az = g.azimuth_deg * kDeg;
  Eigen::Vector3d back(std::cos(az), std::sin(az), 0);
  Eigen::Vector3d open(-std::sin(az), std::cos(az), 0);
  for (int s : {-1, 1}) {
    Eigen::Vector3d inner =
        c + s * 0.5 * g.opening_um * open - Eigen::Vector3d(0, 0, 0.5 * g.jaw_height_um);
    Eigen::Vector3d outer = inner + s * g.jaw_width_um * open;
    // A slightly tapered jaw tip: the outer edge starts 30 % of a jaw width behind the inner one.
    std::vector<Eigen::Vector3d> base = {inner, outer + 0.3 * g.jaw_width_um * back,
                                         inner + g.jaw_length_um * back,
                                         outer + g.jaw_length_um * back};
    renderSolid(v, prism(base, g.jaw_height_um), g.transmission);
  }
}

std::vector<Eigen::Vector3d> ellipse(const Eigen::Vector3d& c, double a, double b, double ang,
                                     int n) {
  std::vector<Eigen::Vector3d> out;
  for (int i = 0; i < n; ++i) {
    double t = 2 * std::numbers::pi * i / n;
    double x = a * std::cos(t), y = b * std::sin(t);
    out.push_back(c + Eigen::Vector3d(x * std::cos(ang) - y * std::sin(ang),
                                      x * std::sin(ang) + y * std::cos(ang), 0));
  }
  return out;
}

void renderDust(const View& v) {
  const World& w = *v.w;
  double th = w.stages.at("sample").axes[2].pos * kDeg;
  for (const auto& d : w.dust) {
    Eigen::Vector2d p = w.sampleToWorld(d.p);
    Eigen::Vector3d c(p.x(), p.y(), 0.0);
    ImagePoint ip = v.px(c);
    double r_px = d.a_um / v.t.um_per_px + 40;
    if (ip.u_px < -r_px || ip.v_px < -r_px || ip.u_px > v.c->width + r_px ||
        ip.v_px > v.c->height + r_px) {
      continue;
    }
    auto base = ellipse(c, d.a_um, d.b_um, d.angle_rad + th, 14);
    renderSolid(v, prism(base, 0.5), d.transmission);
    if (d.a2_um > 0) {
      Eigen::Vector2d q = w.sampleToWorld(d.p + d.lobe_offset);
      auto lobe =
          ellipse(Eigen::Vector3d(q.x(), q.y(), 0), d.a2_um, d.b2_um, d.angle_rad + 1.1 + th, 12);
      renderSolid(v, prism(lobe, 0.5), std::sqrt(d.transmission));  // overlap darkens
    }
  }
}

void renderSpheres(const View& v) {
  const World& w = *v.w;
  for (const auto& s : w.spheres) {
    Eigen::Vector2d p = w.sampleToWorld(s.p);
    double R = 0.5 * s.d_um;
    Eigen::Vector3d c(p.x(), p.y(), R);
    ImagePoint ip = v.px(c);
    double R_px = R / v.t.um_per_px * v.distortionScale(ip);
    double sig = v.sigmaPx(v.depth(c));
    double ext = kSphereExtent * R_px + 4 * sig + 2;
    if (ip.u_px < -ext || ip.v_px < -ext || ip.u_px > v.c->width + ext ||
        ip.v_px > v.c->height + ext) {
      continue;
    }
    renderRadial(v, 0, ip.u_px, ip.v_px, R_px, sig, kSphereExtent, sphereTransmission);
  }
}

void renderEmbryo(const View& v) {
  const World& w = *v.w;
  if (!w.embryo) {
    return;
  }
  const auto& e = *w.embryo;
  double R = 0.5 * e.spec.diameter_um;
  Eigen::Vector2d p = w.embryoCentre();  // moved by the gripper's penetration, if any
  Eigen::Vector3d c(p.x(), p.y(), R);
  ImagePoint ip = v.px(c);
  double R_px = R / v.t.um_per_px;
  double sig = v.sigmaPx(v.depth(c));
  // Dent: where the probe presses, the chorion follows the indentation (Gaussian in arc length);
  // the permanent set stays when the probe leaves.
  double dent_px =
      std::max(w.contact_now.embryo_indentation_um, w.contact_now.embryo_set_um) / v.t.um_per_px;
  ImagePoint tp = v.px(w.probe_tip_true);
  double nx = tp.u_px - ip.u_px, ny = tp.v_px - ip.v_px;
  double nn = std::hypot(nx, ny);
  if (nn > 1e-9) {
    nx /= nn;
    ny /= nn;
  }
  const double dent_w = 80.0 / v.t.um_per_px;  // arc half-width of the dent
  cv::Mat& S = *v.S;
  double ext = R_px + 4 * sig + 4;
  int u0 = std::max(0, static_cast<int>(ip.u_px - ext)),
      u1 = std::min(S.cols - 1, static_cast<int>(ip.u_px + ext));
  int v0 = std::max(0, static_cast<int>(ip.v_px - ext)),
      v1 = std::min(S.rows - 1, static_cast<int>(ip.v_px + ext));
  const auto& Phi = phi();
  double ring_w = std::max(1.0, 2.0 / v.t.um_per_px);
  double ring_eff = std::sqrt(ring_w * ring_w + sig * sig);
  double ring_amp = 0.5 * ring_w / ring_eff;
  double yolk_r = 0.68 * R_px, yu = ip.u_px + 0.1 * R_px, yv = ip.v_px + 0.06 * R_px;
  for (int y = v0; y <= v1; ++y) {
    float* row = S.ptr<float>(y);
    for (int x = u0; x <= u1; ++x) {
      double dx = x - ip.u_px, dy = y - ip.v_px;
      double r = std::hypot(dx, dy);
      double rm = R_px;
      if (dent_px > 0 && r > 1e-9) {
        double chord = std::hypot(dx / r - nx, dy / r - ny) * R_px;
        rm -= dent_px * std::exp(-(chord * chord) / (dent_w * dent_w));
      }
      double sd = r - rm;
      double inside = 1.0 - Phi(sd / sig);
      double t = 1.0 - 0.04 * inside;                                        // perivitelline fluid
      t *= 1.0 - ring_amp * std::exp(-sd * sd / (2 * ring_eff * ring_eff));  // chorion
      double yd = std::hypot(x - yu, y - yv) - yolk_r;
      double yolk = 1.0 - Phi(yd / std::max(sig, 1.5));
      // Yolk granularity: a few incommensurate waves in the embryo's own frame (moves with it).
      double ex = (x - ip.u_px) / R_px, ey = (y - ip.v_px) / R_px;
      double mott = 0.035 * std::sin(23.0 * ex + 7.0 * ey + 1.3) * std::sin(5.0 * ex - 19.0 * ey) +
                    0.025 * std::sin(41.0 * ex - 29.0 * ey + 0.4) +
                    0.02 * std::sin(13.0 * ex + 37.0 * ey + 2.1);
      t *= 1.0 - yolk * (0.5 + mott);
      row[x] *= static_cast<float>(t);
    }
  }
}

void renderGlassSide(const View& v) {
  // The side camera sees the glass slide edge-on: a darker band below the surface line z = 0.
  double y = v.t.focus_z_um;
  double L = 20000;
  std::vector<Eigen::Vector3d> base = {
      {-L, y - 10, -3000}, {L, y - 10, -3000}, {-L, y + 10, -3000}, {L, y + 10, -3000}};
  renderSolid(v, prism(base, 3000), 0.62);
  // A darker line at the surface itself (the slide's top edge).
  std::vector<Eigen::Vector3d> line = {
      {-L, y - 10, -3}, {L, y - 10, -3}, {-L, y + 10, -3}, {L, y + 10, -3}};
  renderSolid(v, prism(line, 3), 0.55);
}

void renderCalibrationGlass(const View& v) {
  const World& w = *v.w;
  if (w.glass_kind == "none" || !v.c->top) {
    return;
  }
  // Sample-frame region seen by the camera: invert the weak perspective at z = 0 at the corners.
  Eigen::Matrix2d A = v.R.topLeftCorner<2, 2>();
  Eigen::Matrix2d Ai = A.inverse();
  double lo_x = 1e300, hi_x = -1e300, lo_y = 1e300, hi_y = -1e300;
  for (double cu : {0.0, 1.0}) {
    for (double cv : {0.0, 1.0}) {
      Eigen::Vector2d o((cu - 0.5) * v.c->width * v.c->pixel_um / v.t.M - v.c->tx_um,
                        (cv - 0.5) * v.c->height * v.c->pixel_um / v.t.M - v.c->ty_um);
      Eigen::Vector2d wp = Ai * o;
      Eigen::Vector2d sp = w.worldToSample(wp);
      lo_x = std::min(lo_x, sp.x());
      hi_x = std::max(hi_x, sp.x());
      lo_y = std::min(lo_y, sp.y());
      hi_y = std::max(hi_y, sp.y());
    }
  }
  double pitch = w.glass_pitch_um, f = w.glass_feature_um;
  long i0 = static_cast<long>(std::floor(lo_x / pitch)) - 1,
       i1 = static_cast<long>(std::ceil(hi_x / pitch)) + 1;
  long j0 = static_cast<long>(std::floor(lo_y / pitch)) - 1,
       j1 = static_cast<long>(std::ceil(hi_y / pitch)) + 1;
  if ((i1 - i0) * (j1 - j0) > 200000) {
    return;  // features far below a pixel: nothing to see
  }
  for (long i = i0; i <= i1; ++i) {
    for (long j = j0; j <= j1; ++j) {
      Eigen::Vector2d cs(i * pitch, j * pitch);
      Eigen::Vector2d cw = w.sampleToWorld(cs);
      std::vector<Eigen::Vector3d> base;
      if (w.glass_kind == "circles") {
        // A chrome disc: a flat radial profile, exactly blurred (and cached: all discs alike).
        Eigen::Vector3d c3(cw.x(), cw.y(), 0);
        ImagePoint ip = v.px(c3);
        double r_px = 0.5 * f / v.t.um_per_px * v.distortionScale(ip);
        double sig = v.sigmaPx(v.depth(c3));
        double ext = r_px + 4 * sig + 2;
        if (ip.u_px < -ext || ip.v_px < -ext || ip.u_px > v.c->width + ext ||
            ip.v_px > v.c->height + ext) {
          continue;
        }
        renderRadial(v, 1, ip.u_px, ip.v_px, r_px, sig, 1.0,
                     [](double rho) { return rho < 1.0 ? 0.12 : 1.0; });
        continue;
      } else {
        for (auto [a, b] :
             {std::pair{-1, -1}, std::pair{1, -1}, std::pair{1, 1}, std::pair{-1, 1}}) {
          Eigen::Vector2d q = w.sampleToWorld(cs + 0.5 * f * Eigen::Vector2d(a, b));
          base.emplace_back(q.x(), q.y(), 0);
        }
      }
      renderSolid(v, prism(base, 0.1), 0.12);
    }
  }
}

}  // namespace

cv::Mat World::render(CameraState& c, bool with_noise, std::uint64_t noise_seed) {
  View v;
  v.w = this;
  v.c = &c;
  v.t = truth(c);
  v.R = rotation(c);
  v.sigma_diff_um = 0.21 * optics.wavelength_um / v.t.na;

  const double gain = std::pow(10.0, c.gain_db / 20.0);
  // The backlight's slow flicker scales the whole frame (objects are transmissions of it); the
  // cached background holds the steady level.
  const double level = optics.background_gray * (light / optics.light_nominal) *
                       (c.exposure_us / c.exposure_nominal_us) * gain;
  const double flicker = lightNow() / std::max(1e-12, light);
  if (c.background.empty() || c.background_level != level || c.background.cols != c.width) {
    c.background.create(c.height, c.width, CV_32F);
    const double cx = 0.5 * (c.width - 1), cy = 0.5 * (c.height - 1);
    const double r2max = cx * cx + cy * cy;
    for (int y = 0; y < c.height; ++y) {
      float* row = c.background.ptr<float>(y);
      for (int x = 0; x < c.width; ++x) {
        double r2 = ((x - cx) * (x - cx) + (y - cy) * (y - cy)) / r2max;
        // Uneven illumination: vignetting and the backlight's linear fall-off across the field.
        double tilt =
            1.0 + c.illumination_tilt.x() * (x - cx) / cx + c.illumination_tilt.y() * (y - cy) / cy;
        row[x] = static_cast<float>(level * (1.0 - c.vignetting * r2) * tilt);
      }
    }
    c.background_level = level;
  }
  if (c.fixed_gain.size() != cv::Size(c.width, c.height)) {
    // Fixed-pattern noise: each pixel's own gain and offset, the same in every frame (seeded by
    // the world's seed and the camera).
    c.fixed_gain.create(c.height, c.width, CV_32F);
    c.fixed_offset.create(c.height, c.width, CV_32F);
    Rng fp(mixSeed(seed, hashName("fixed-pattern:" + c.name)));
    for (int y = 0; y < c.height; ++y) {
      float* g = c.fixed_gain.ptr<float>(y);
      float* o = c.fixed_offset.ptr<float>(y);
      for (int x = 0; x < c.width; ++x) {
        g[x] = static_cast<float>(1.0 + c.prnu * fp.normal());
        o[x] = static_cast<float>(c.dsnu_dn * fp.normal());
      }
    }
  }
  cv::Mat S = c.background.clone();
  v.S = &S;

  if (!c.top) {
    renderGlassSide(v);
  }
  renderCalibrationGlass(v);
  if (c.top) {
    renderDust(v);
  }
  renderEmbryo(v);
  renderSpheres(v);
  if (tools_visible) {
    renderGripper(v);
    renderProbe(v);
  }

  // The sensor: the light's flicker, then each pixel's fixed gain and offset (fixed-pattern noise
  // is part of the camera, with or without the temporal noise below).
  S *= flicker;
  cv::multiply(S, c.fixed_gain, S);
  S += c.fixed_offset;
  cv::Mat out(c.height, c.width, CV_8UC1);
  if (!with_noise) {
    S.convertTo(out, CV_8U);  // rounds and saturates
    return out;
  }
  // Shot noise (variance proportional to the signal through the conversion gain) and read noise.
  std::array<float, 512> sigma_lut{};
  for (std::size_t i = 0; i < sigma_lut.size(); ++i) {
    double s = static_cast<double>(i);
    sigma_lut[i] = static_cast<float>(
        std::sqrt(s * gain / c.e_per_dn + (c.read_noise_dn * gain) * (c.read_noise_dn * gain)));
  }
  Rng rng(noise_seed);
  const float* table = normal_table.data();
  const std::uint64_t shift = 64 - 12;  // 4096-entry table: stays in L1
  for (int y = 0; y < c.height; ++y) {
    const float* src = S.ptr<float>(y);
    std::uint8_t* dst = out.ptr<std::uint8_t>(y);
    for (int x = 0; x < c.width; ++x) {
      float s = src[x];
      int si = std::clamp(static_cast<int>(s), 0, 511);
      float val = std::clamp(s + sigma_lut[si] * table[rng.next() >> shift], 0.0f, 255.0f);
      dst[x] = static_cast<std::uint8_t>(static_cast<int>(val + 0.5f));  // round half up
    }
  }
  return out;
}

std::optional<ImagePoint> World::probeApexPx(const CameraState& c) const {
  // The probe is a prism: its end is an edge from the lower face's tip (probe_tip_true) up to the
  // upper face's tip, thickness_um higher. A camera sees whichever end of that edge projects
  // farther along the probe's image axis (from the holder towards the tip); in a tilted camera
  // the two ends lie a fraction of a pixel apart, about 0.17 px at 4x in the fine camera.
  const double az = probe.azimuth_deg * kDeg, tl = probe.tilt_deg * kDeg;
  const Eigen::Vector3d back(std::cos(az) * std::cos(tl), std::sin(az) * std::cos(tl),
                             std::sin(tl));
  const Eigen::Vector3d hi_tip = probe_tip_true + Eigen::Vector3d(0, 0, probe.thickness_um);
  auto lo = projectPx(c, probe_tip_true, false);
  auto hi = projectPx(c, hi_tip, false);
  auto behind = projectPx(c, probe_tip_true + probe.taper_um * back, false);
  if (!lo || !hi || !behind) {
    return std::nullopt;
  }
  const double au = lo->u_px - behind->u_px, av = lo->v_px - behind->v_px;
  const double along_lo = au * lo->u_px + av * lo->v_px;
  const double along_hi = au * hi->u_px + av * hi->v_px;
  return along_hi > along_lo ? hi : lo;
}

nlohmann::json World::truthJson(const CameraState& c) const {
  using nlohmann::json;
  CameraTruth t = truth(c);
  json cam = {{"name", t.name},
              {"width", t.width},
              {"height", t.height},
              {"pixel_um", t.pixel_um},
              {"M", t.M},
              {"kappa1_per_um2", t.kappa1_per_um2},
              {"alpha_deg", t.alpha_deg},
              {"beta_deg", t.beta_deg},
              {"gamma_deg", t.gamma_deg},
              {"tx_um", t.tx_um},
              {"ty_um", t.ty_um},
              {"focus_z_um", t.focus_z_um},
              {"na", t.na},
              {"dof_um", t.dof_um},
              {"um_per_px", t.um_per_px},
              {"convention",
               "R = Rz(alpha) Ry(beta) Rx(gamma), "
               "weak perspective, pixel centres at "
               "integers, centre ((w-1)/2, (h-1)/2)"}};
  json sph = json::array();
  for (std::size_t i = 0; i < spheres.size(); ++i) {
    const auto& s = spheres[i];
    Eigen::Vector2d p = sampleToWorld(s.p);
    double R = 0.5 * s.d_um;
    auto ip = projectPx(c, Eigen::Vector3d(p.x(), p.y(), R), true);
    if (!ip) {
      continue;
    }
    bool cluster = false;
    for (std::size_t j = 0; j < spheres.size(); ++j) {
      if (j != i && (spheres[j].p - s.p).norm() < 0.5 * (s.d_um + spheres[j].d_um) + 0.5) {
        cluster = true;
      }
    }
    double du = (ip->u_px - 0.5 * (c.width - 1)) * c.pixel_um;
    double dv = (ip->v_px - 0.5 * (c.height - 1)) * c.pixel_um;
    double rpx = R / t.um_per_px / (1.0 + c.kappa1 * (du * du + dv * dv));
    bool full = ip->u_px - rpx >= -0.5 && ip->v_px - rpx >= -0.5 &&
                ip->u_px + rpx <= c.width - 0.5 && ip->v_px + rpx <= c.height - 0.5;
    sph.push_back({{"id", s.id},
                   {"u_px", ip->u_px},
                   {"v_px", ip->v_px},
                   {"radius_px", rpx},
                   {"x_um", p.x()},
                   {"y_um", p.y()},
                   {"z_um", R},
                   {"diameter_um", s.d_um},
                   {"in_cluster", cluster},
                   {"fully_visible", full},
                   {"depth_um", depthUm(c, Eigen::Vector3d(p.x(), p.y(), R))}});
  }
  auto tip = projectPx(c, probe_tip_true, false);
  auto apex = probeApexPx(c);
  json probeJ = {{"u_px", tip->u_px},
                 {"v_px", tip->v_px},
                 {"apex_u_px", apex ? apex->u_px : tip->u_px},
                 {"apex_v_px", apex ? apex->v_px : tip->v_px},
                 {"in_image", projectPx(c, probe_tip_true, true).has_value()},
                 {"x_um", probe_tip_true.x()},
                 {"y_um", probe_tip_true.y()},
                 {"z_um", probe_tip_true.z()}};
  Eigen::Vector3d g = gripperCentre();
  auto gp = projectPx(c, g, false);
  json grip = {{"u_px", gp->u_px},
               {"v_px", gp->v_px},
               {"x_um", g.x()},
               {"y_um", g.y()},
               {"z_um", g.z()},
               {"opening_um", gripper.opening_um},
               {"in_image", projectPx(c, g, true).has_value()}};
  json contactJ = {{"sphere_id", contact_now.sphere_id},
                   {"probe_force_uN", contact_now.probe_force_uN},
                   {"gripper_force_uN", contact_now.gripper_force_uN},
                   {"probe_on_glass", contact_now.probe_on_glass},
                   {"embryo_indentation_um", contact_now.embryo_indentation_um},
                   {"embryo_force_uN", contact_now.embryo_force_uN}};
  json out = {{"camera", cam},          {"spheres", sph},          {"probe_tip", probeJ},
              {"gripper", grip},        {"contact", contactJ},     {"t_s", toSeconds(now)},
              {"zoom", zf.zoom},        {"focus_um", zf.focus_um}, {"light", light},
              {"light_now", lightNow()}};
  if (glass_kind != "none") {
    out["calibration_glass"] = {{"kind", glass_kind},
                                {"pitch_um", glass_pitch_um},
                                {"feature_um", glass_feature_um},
                                {"note", "features centred at sample-frame (i, j) * pitch, z = 0"}};
  }
  if (embryo) {
    Eigen::Vector2d ep = embryoCentre();
    auto eip = projectPx(c, Eigen::Vector3d(ep.x(), ep.y(), 0.5 * embryo->spec.diameter_um), false);
    out["embryo"] = {{"u_px", eip->u_px},
                     {"v_px", eip->v_px},
                     {"radius_px", 0.5 * embryo->spec.diameter_um / t.um_per_px},
                     {"x_um", ep.x()},
                     {"y_um", ep.y()},
                     {"diameter_um", embryo->spec.diameter_um},
                     {"penetration_um", embryo->penetration_um}};
  }
  return out;
}

}  // namespace umanip::sim::detail
