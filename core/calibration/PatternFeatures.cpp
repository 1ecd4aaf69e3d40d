// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/calibration/PatternFeatures.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <map>
#include <numbers>
#include <string>
#include <utility>

#include <Eigen/Dense>
#include <opencv2/imgproc.hpp>

#include "core/common/Statistics.h"
#include "devices/api/Checks.h"

namespace umanip::calib {

namespace {

constexpr double kPi = std::numbers::pi;

Status bad(std::string_view who, const std::string& what) {
  return makeError(ErrorCode::InvalidArgument, std::string(who) + ": " + what);
}

Status checkInputs(const cv::Mat& gray, const PatternOptions& o, std::string_view who) {
  if (gray.empty()) {
    return bad(who, "the image is empty");
  }
  if (gray.type() != CV_8UC1 && gray.type() != CV_32FC1) {
    return bad(
        who, "image type " + cv::typeToString(gray.type()) + " is not CV_8UC1 or CV_32FC1 (mono)");
  }
  if (Status s = checkPositive(who, "pitch_um", o.pitch_um); !s) {
    return s;
  }
  if (Status s = checkPositive(who, "feature_um", o.feature_um); !s) {
    return s;
  }
  if (!(o.feature_um < o.pitch_um)) {
    return bad(who, "feature_um=" + formatNumber(o.feature_um) + " must be below pitch_um=" +
                        formatNumber(o.pitch_um) + " (the features must not touch)");
  }
  if (o.min_features < 3) {
    return bad(who, "min_features=" + std::to_string(o.min_features) + " must be >= 3");
  }
  if (o.border_margin_px < 0) {
    return bad(who, "border_margin_px=" + std::to_string(o.border_margin_px) + " must be >= 0");
  }
  if (Status s = checkInRange(who, "max_lattice_residual", o.max_lattice_residual, 0.01, 0.45);
      !s) {
    return s;
  }
  if (!(o.min_area_ratio > 0.0 && o.max_area_ratio > o.min_area_ratio) ||
      !std::isfinite(o.max_area_ratio)) {
    return bad(who, "area ratio range [" + formatNumber(o.min_area_ratio) + ", " +
                        formatNumber(o.max_area_ratio) + "] is empty");
  }
  return {};
}

/// Bilinear sample of a CV_32FC1 image; false when the 2x2 neighbourhood is outside.
bool sampleAt(const cv::Mat& img, double x, double y, double& out) {
  const double fx = std::floor(x), fy = std::floor(y);
  const int x0 = static_cast<int>(fx), y0 = static_cast<int>(fy);
  if (x0 < 0 || y0 < 0 || x0 + 1 >= img.cols || y0 + 1 >= img.rows) {
    return false;
  }
  const double ax = x - fx, ay = y - fy;
  const float* r0 = img.ptr<float>(y0) + x0;
  const float* r1 = img.ptr<float>(y0 + 1) + x0;
  const double top = r0[0] + ax * (double(r0[1]) - double(r0[0]));
  const double bottom = r1[0] + ax * (double(r1[1]) - double(r1[0]));
  out = top + ay * (bottom - top);
  return true;
}

// ---------------------------------------------------------------------------------------------
// Step 1: flat field and segmentation.

struct Prepared {
  cv::Mat raw;   ///< CV_32F copy of the input
  cv::Mat flat;  ///< raw / quadratic background: ~1 on the glass, the features' transmission in
  double dark_level = 0.0;  ///< flat level inside the features
  double threshold = 0.0;   ///< midpoint between dark_level and 1
  cv::Mat mask;             ///< CV_8U, 255 where flat < threshold
};

/// Quadratic surface through the pixels of `raw` where `use` holds (sampled every `step`).
Eigen::Matrix<double, 6, 1> fitQuadratic(const cv::Mat& raw, const cv::Mat& use, int step) {
  const double sx = 2.0 / raw.cols, sy = 2.0 / raw.rows;
  Eigen::Matrix<double, 6, 6> AtA = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> Atb = Eigen::Matrix<double, 6, 1>::Zero();
  for (int y = 0; y < raw.rows; y += step) {
    const float* r = raw.ptr<float>(y);
    const std::uint8_t* u = use.ptr<std::uint8_t>(y);
    const double yn = y * sy - 1.0;
    for (int x = 0; x < raw.cols; x += step) {
      if (u[x] == 0) {
        continue;
      }
      const double xn = x * sx - 1.0;
      Eigen::Matrix<double, 6, 1> a;
      a << 1.0, xn, yn, xn * xn, xn * yn, yn * yn;
      AtA.selfadjointView<Eigen::Lower>().rankUpdate(a);
      Atb += a * double(r[x]);
    }
  }
  Eigen::Matrix<double, 6, 6> full = AtA.selfadjointView<Eigen::Lower>();
  return full.ldlt().solve(Atb);
}

cv::Mat evalQuadratic(const Eigen::Matrix<double, 6, 1>& c, cv::Size size) {
  cv::Mat out(size, CV_32F);
  const double sx = 2.0 / size.width, sy = 2.0 / size.height;
  for (int y = 0; y < size.height; ++y) {
    float* r = out.ptr<float>(y);
    const double yn = y * sy - 1.0;
    for (int x = 0; x < size.width; ++x) {
      const double xn = x * sx - 1.0;
      r[x] = static_cast<float>(c(0) + c(1) * xn + c(2) * yn + c(3) * xn * xn + c(4) * xn * yn +
                                c(5) * yn * yn);
    }
  }
  return out;
}

Expected<Prepared> prepare(const cv::Mat& gray, std::string_view who) {
  Prepared p;
  gray.convertTo(p.raw, CV_32F);
  double lo = 0, hi = 0;
  cv::minMaxLoc(p.raw, &lo, &hi);
  if (!std::isfinite(lo) || !std::isfinite(hi)) {
    return bad(who, "the image holds non-finite values");
  }
  if (!(hi > 0.0) || hi - lo < 1e-6 * std::max(1.0, std::abs(hi))) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": the image has no contrast (min " + formatNumber(lo) +
                         ", max " + formatNumber(hi) + ")");
  }
  // Otsu on an 8-bit rendering of the range, for the first bright mask.
  cv::Mat g8;
  p.raw.convertTo(g8, CV_8U, 255.0 / (hi - lo), -lo * 255.0 / (hi - lo));
  cv::Mat bright;
  cv::threshold(g8, bright, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
  const int step = std::max(1, std::min(gray.cols, gray.rows) / 200);
  Eigen::Matrix<double, 6, 1> c = fitQuadratic(p.raw, bright, step);
  cv::Mat bg;
  for (int it = 0; it < 2; ++it) {
    bg = evalQuadratic(c, gray.size());
    if (!c.allFinite()) {
      return bad(who, "no bright background found");
    }
    cv::Mat ratio;
    cv::divide(p.raw, bg, ratio);
    bright = ratio > 0.8;
    c = fitQuadratic(p.raw, bright, step);
  }
  bg = evalQuadratic(c, gray.size());
  double bmin = 0;
  cv::minMaxLoc(bg, &bmin, nullptr);
  if (!(bmin > 0.0)) {
    return bad(who, "no bright background found (the fitted background reaches " +
                        formatNumber(bmin) + ")");
  }
  cv::divide(p.raw, bg, p.flat);
  // Dark level: Otsu on the flat-fielded image, then the median of the dark class.
  cv::Mat f8;
  p.flat.convertTo(f8, CV_8U, 200.0);
  const double t_otsu = cv::threshold(f8, bright, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
  std::vector<double> dark;
  for (int y = 0; y < f8.rows; y += step) {
    const std::uint8_t* r = f8.ptr<std::uint8_t>(y);
    const float* f = p.flat.ptr<float>(y);
    for (int x = 0; x < f8.cols; x += step) {
      if (r[x] <= t_otsu) {
        dark.push_back(f[x]);
      }
    }
  }
  p.dark_level = dark.empty() ? 1.0 : median(dark);
  if (!(p.dark_level < 0.85)) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": no dark features (their level is " +
                         formatNumber(p.dark_level) + " of the background)");
  }
  p.threshold = 0.5 * (1.0 + p.dark_level);
  p.mask = p.flat < p.threshold;
  return p;
}

// ---------------------------------------------------------------------------------------------
// Step 2: candidates.

struct Blob {
  Eigen::Vector2d c;  ///< centroid of the dark component
  double area = 0;
};

struct Candidates {
  std::vector<Blob> blobs;
  int total = 0, border = 0, shape = 0;
};

Candidates findCandidates(const Prepared& p, int margin) {
  Candidates out;
  cv::Mat labels, stats, centroids;
  const int n = cv::connectedComponentsWithStats(p.mask, labels, stats, centroids, 8, CV_32S);
  // Second moments per component.
  std::vector<std::array<double, 3>> m2(static_cast<std::size_t>(n), {0, 0, 0});
  for (int y = 0; y < labels.rows; ++y) {
    const int* l = labels.ptr<int>(y);
    for (int x = 0; x < labels.cols; ++x) {
      if (l[x] > 0) {
        const double dx = x - centroids.at<double>(l[x], 0);
        const double dy = y - centroids.at<double>(l[x], 1);
        auto& m = m2[static_cast<std::size_t>(l[x])];
        m[0] += dx * dx;
        m[1] += dx * dy;
        m[2] += dy * dy;
      }
    }
  }
  std::vector<Blob> compact;
  for (int k = 1; k < n; ++k) {
    const int area = stats.at<int>(k, cv::CC_STAT_AREA);
    if (area < 4) {
      continue;  // noise specks: not even candidates
    }
    ++out.total;
    const int x = stats.at<int>(k, cv::CC_STAT_LEFT), y = stats.at<int>(k, cv::CC_STAT_TOP);
    const int w = stats.at<int>(k, cv::CC_STAT_WIDTH), h = stats.at<int>(k, cv::CC_STAT_HEIGHT);
    if (x < margin || y < margin || x + w > p.mask.cols - margin || y + h > p.mask.rows - margin) {
      ++out.border;
      continue;
    }
    const auto& m = m2[static_cast<std::size_t>(k)];
    const double a = m[0] / area, b = m[1] / area, c = m[2] / area;
    const double tr = 0.5 * (a + c), dd = std::sqrt(0.25 * (a - c) * (a - c) + b * b);
    const double l1 = tr + dd, l2 = tr - dd;
    // Disc: lambda = r^2 / 4, area = 4 pi sqrt(l1 l2); square: area = 0.955 * 4 pi sqrt(l1 l2).
    const double fill = area / (4.0 * kPi * std::sqrt(std::max(l1 * l2, 1e-12)));
    if (!(l2 > 0.0) || l1 / l2 > 2.25 || fill < 0.8 || fill > 1.2) {
      ++out.shape;
      continue;
    }
    compact.push_back({{centroids.at<double>(k, 0), centroids.at<double>(k, 1)}, double(area)});
  }
  // About the median size (the features are many and alike; dust sizes vary).
  std::vector<double> areas;
  for (const auto& b : compact) {
    areas.push_back(b.area);
  }
  const double med = median(areas);
  for (const auto& b : compact) {
    if (b.area < 0.4 * med || b.area > 2.5 * med) {
      ++out.shape;
    } else {
      out.blobs.push_back(b);
    }
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Step 3: lattice.

struct Lattice {
  Eigen::Vector2d o = Eigen::Vector2d::Zero();      ///< image position of index (0, 0)
  Eigen::Matrix2d L = Eigen::Matrix2d::Identity();  ///< columns: step in i, step in j
  std::vector<Eigen::Vector2i> idx;                 ///< per blob
  std::vector<char> ok;                             ///< per blob: on the lattice
  double rms_px = 0;
  int rejected = 0;
};

double wrapQuarter(double a) {  // into [-pi/4, pi/4)
  const double q = kPi / 2;
  return a - q * std::floor((a + q / 2) / q);
}

Expected<Lattice> fitLattice(const std::vector<Blob>& blobs, const Eigen::Vector2d& centre,
                             const PatternOptions& o, std::string_view who) {
  const int n = static_cast<int>(blobs.size());
  // Nearest-neighbour distances: blobs sorted by u, each scanned outwards until the u distance
  // alone exceeds the best distance so far (O(n log n) for a lattice).
  std::vector<int> order(static_cast<std::size_t>(n));
  for (int k = 0; k < n; ++k) {
    order[static_cast<std::size_t>(k)] = k;
  }
  std::sort(order.begin(), order.end(),
            [&](int a, int b) { return blobs[a].c.x() < blobs[b].c.x(); });
  auto at = [&](int r) -> const Eigen::Vector2d& {
    return blobs[order[static_cast<std::size_t>(r)]].c;
  };
  std::vector<double> nn(static_cast<std::size_t>(n), 1e300);
  for (int r = 0; r < n; ++r) {
    double& best = nn[static_cast<std::size_t>(r)];
    for (int q = r + 1; q < n && at(q).x() - at(r).x() < best; ++q) {
      best = std::min(best, (at(q) - at(r)).norm());
    }
    for (int q = r - 1; q >= 0 && at(r).x() - at(q).x() < best; --q) {
      best = std::min(best, (at(q) - at(r)).norm());
    }
  }
  const double pitch0 = median(nn);
  // Neighbour offsets near one pitch (both directions of each pair); their angle modulo 90 deg.
  std::vector<Eigen::Vector2d> offs;
  double s4 = 0, c4 = 0;
  for (int r = 0; r < n; ++r) {
    for (int q = r + 1; q < n && at(q).x() - at(r).x() < 1.3 * pitch0; ++q) {
      const Eigen::Vector2d d = at(q) - at(r);
      const double len = d.norm();
      if (len > 0.7 * pitch0 && len < 1.3 * pitch0) {
        offs.push_back(d);
        offs.push_back(-d);
        const double phi = std::atan2(d.y(), d.x());
        s4 += 2.0 * std::sin(4 * phi);  // the same for -d
        c4 += 2.0 * std::cos(4 * phi);
      }
    }
  }
  const double theta = 0.25 * std::atan2(s4, c4);
  const Eigen::Vector2d e1(std::cos(theta), std::sin(theta)), e2(-std::sin(theta), std::cos(theta));
  Eigen::Vector2d a1 = Eigen::Vector2d::Zero(), a2 = Eigen::Vector2d::Zero();
  int n1 = 0, n2 = 0, aligned = 0;
  for (const auto& d : offs) {
    const double phi = std::atan2(d.y(), d.x());
    if (std::abs(wrapQuarter(phi - theta)) > 12.0 * kPi / 180.0) {
      continue;
    }
    ++aligned;
    const double p1 = d.dot(e1), p2 = d.dot(e2);
    if (std::abs(p1) > std::abs(p2)) {
      a1 += p1 > 0 ? d : Eigen::Vector2d(-d);
      ++n1;
    } else {
      a2 += p2 > 0 ? d : Eigen::Vector2d(-d);
      ++n2;
    }
  }
  if (offs.empty() || n1 == 0 || n2 == 0 || aligned < 0.7 * static_cast<double>(offs.size())) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": irregular lattice: of " + std::to_string(offs.size()) +
                         " neighbour offsets near the spacing " + formatNumber(pitch0) +
                         " px, only " + std::to_string(aligned) +
                         " lie within 12 degrees of two perpendicular axes");
  }
  Lattice lat;
  lat.L.col(0) = a1 / n1;
  lat.L.col(1) = a2 / n2;
  if (!(std::abs(lat.L.determinant()) > 0.25 * pitch0 * pitch0)) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": irregular lattice: the neighbour offsets give steps " +
                         formatNumber(lat.L(0, 0)) + "," + formatNumber(lat.L(1, 0)) + " and " +
                         formatNumber(lat.L(0, 1)) + "," + formatNumber(lat.L(1, 1)) + " px");
  }
  // The origin: the blob nearest the image centre.
  int k0 = 0;
  for (int k = 1; k < n; ++k) {
    if ((blobs[k].c - centre).norm() < (blobs[k0].c - centre).norm()) {
      k0 = k;
    }
  }
  lat.o = blobs[k0].c;
  const double tol = o.max_lattice_residual;
  lat.idx.assign(static_cast<std::size_t>(n), Eigen::Vector2i::Zero());
  lat.ok.assign(static_cast<std::size_t>(n), 0);
  std::vector<double> res(static_cast<std::size_t>(n), 0.0);
  // Blob k at lattice coordinates q takes the nearest site if it is near enough and no closer blob
  // holds it (a blob that loses its site to a closer one is dropped).
  auto place = [&](int k, const Eigen::Vector2d& q, std::map<std::pair<int, int>, int>& site) {
    const auto ks = static_cast<std::size_t>(k);
    const Eigen::Vector2i r(static_cast<int>(std::lround(q.x())),
                            static_cast<int>(std::lround(q.y())));
    res[ks] = (q - r.cast<double>()).norm();
    if (res[ks] > tol) {
      return;
    }
    lat.idx[ks] = r;
    auto [it, fresh] = site.emplace(std::pair{r.x(), r.y()}, k);
    if (!fresh) {
      if (res[ks] >= res[static_cast<std::size_t>(it->second)]) {
        return;
      }
      lat.ok[static_cast<std::size_t>(it->second)] = 0;
      it->second = k;
    }
    lat.ok[ks] = 1;
  };
  // Grow: assign within a radius (in pitches), refit, double the radius.
  for (double radius = 2.5;; radius *= 2.0) {
    const Eigen::Matrix2d Li = lat.L.inverse();
    bool covered = true;
    std::map<std::pair<int, int>, int> site;
    for (int k = 0; k < n; ++k) {
      auto ks = static_cast<std::size_t>(k);
      lat.ok[ks] = 0;
      const Eigen::Vector2d q = Li * (blobs[k].c - lat.o);
      if (q.cwiseAbs().maxCoeff() > radius) {
        covered = false;
        continue;
      }
      place(k, q, site);
    }
    // Affine refit: c = o + L idx.
    Eigen::Matrix3d AtA = Eigen::Matrix3d::Zero();
    Eigen::Matrix<double, 3, 2> Atb = Eigen::Matrix<double, 3, 2>::Zero();
    int m = 0;
    for (int k = 0; k < n; ++k) {
      if (lat.ok[static_cast<std::size_t>(k)]) {
        const Eigen::Vector3d a(1.0, lat.idx[static_cast<std::size_t>(k)].x(),
                                lat.idx[static_cast<std::size_t>(k)].y());
        AtA += a * a.transpose();
        Atb += a * blobs[k].c.transpose();
        ++m;
      }
    }
    Eigen::FullPivLU<Eigen::Matrix3d> lu(AtA);
    if (m >= 3 && lu.rank() == 3) {
      const Eigen::Matrix<double, 3, 2> X = lu.solve(Atb);
      lat.o = X.row(0).transpose();
      lat.L.col(0) = X.row(1).transpose();
      lat.L.col(1) = X.row(2).transpose();
    }
    if (covered) {
      break;
    }
  }
  // Final assignment with the final fit; residual statistics.
  {
    const Eigen::Matrix2d Li = lat.L.inverse();
    std::map<std::pair<int, int>, int> site;
    for (int k = 0; k < n; ++k) {
      auto ks = static_cast<std::size_t>(k);
      lat.ok[ks] = 0;
      const Eigen::Vector2d q = Li * (blobs[k].c - lat.o);
      place(k, q, site);
    }
  }
  double se = 0;
  int m = 0;
  for (int k = 0; k < n; ++k) {
    if (lat.ok[static_cast<std::size_t>(k)]) {
      const Eigen::Vector2d pred =
          lat.o + lat.L * lat.idx[static_cast<std::size_t>(k)].cast<double>();
      se += (blobs[k].c - pred).squaredNorm();
      ++m;
    } else {
      ++lat.rejected;
    }
  }
  lat.rms_px = m > 0 ? std::sqrt(se / m) : 0.0;
  if (m < 0.5 * n) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": irregular lattice: only " + std::to_string(m) + " of " +
                         std::to_string(n) + " candidate features lie within " + formatNumber(tol) +
                         " pitch of a lattice site");
  }
  const double l1 = lat.L.col(0).norm(), l2 = lat.L.col(1).norm();
  const double cosang = lat.L.col(0).dot(lat.L.col(1)) / (l1 * l2);
  if (l1 / l2 > 2.0 || l2 / l1 > 2.0 || std::abs(cosang) > 0.5) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) + ": irregular lattice: steps of " + formatNumber(l1) +
                         " and " + formatNumber(l2) + " px at cos(angle)=" + formatNumber(cosang));
  }
  return lat;
}

// ---------------------------------------------------------------------------------------------
// Step 4: sub-pixel refinement.

struct Gradients {
  cv::Mat gx, gy;    ///< Sobel of the smoothed flat image, per pixel
  cv::Mat gx0, gy0;  ///< Sobel of the flat image itself
};

/// smoothed: gx, gy (the circles' edge fit); else gx0, gy0 (the squares' sides).
Gradients gradients(const cv::Mat& flat, bool smoothed) {
  Gradients g;
  if (smoothed) {
    cv::Mat s;
    cv::GaussianBlur(flat, s, cv::Size(5, 5), 1.0, 1.0, cv::BORDER_REPLICATE);
    cv::Sobel(s, g.gx, CV_32F, 1, 0, 3, 1.0 / 8.0, 0, cv::BORDER_REPLICATE);
    cv::Sobel(s, g.gy, CV_32F, 0, 1, 3, 1.0 / 8.0, 0, cv::BORDER_REPLICATE);
  } else {
    cv::Sobel(flat, g.gx0, CV_32F, 1, 0, 3, 1.0 / 8.0, 0, cv::BORDER_REPLICATE);
    cv::Sobel(flat, g.gy0, CV_32F, 0, 1, 3, 1.0 / 8.0, 0, cv::BORDER_REPLICATE);
  }
  return g;
}

/// Directional derivative profile of the smoothed flat image along (p + s n), s in [-w, w] at
/// steps h; the offset s of its maximum (log-parabola vertex) and its value. False when the
/// profile leaves the image or the maximum is at an end.
bool edgePeak(const Gradients& g, const Eigen::Vector2d& p, const Eigen::Vector2d& n, double w,
              double& s_out, double& peak_out) {
  constexpr double h = 0.5;
  const int k = static_cast<int>(std::ceil(w / h));
  std::vector<double> v(static_cast<std::size_t>(2 * k + 1));
  for (int i = -k; i <= k; ++i) {
    const Eigen::Vector2d q = p + (i * h) * n;
    double gx = 0, gy = 0;
    if (!sampleAt(g.gx, q.x(), q.y(), gx) || !sampleAt(g.gy, q.x(), q.y(), gy)) {
      return false;
    }
    v[static_cast<std::size_t>(i + k)] = gx * n.x() + gy * n.y();
  }
  const auto best = std::max_element(v.begin(), v.end());
  const auto ib = static_cast<int>(best - v.begin());
  if (ib == 0 || ib == 2 * k || !(*best > 0.0)) {
    return false;
  }
  const double a = v[static_cast<std::size_t>(ib - 1)], b = *best,
               c = v[static_cast<std::size_t>(ib + 1)];
  double d = 0;
  if (a > 0 && c > 0) {  // Gaussian peak: parabola through the logs
    const double la = std::log(a), lb = std::log(b), lc = std::log(c);
    const double den = la - 2 * lb + lc;
    d = den < -1e-12 ? 0.5 * (la - lc) / den : 0.0;
  } else {
    const double den = a - 2 * b + c;
    d = den < -1e-12 ? 0.5 * (a - c) / den : 0.0;
  }
  d = std::clamp(d, -0.5, 0.5);
  s_out = (ib - k + d) * h;
  peak_out = b;
  return true;
}

struct Geometry {
  double r_px = 0;       ///< disc radius, or half the square's side (mean scale)
  double gap_px = 0;     ///< smallest free distance between neighbouring features
  double margin_px = 0;  ///< window margin outside the feature (inside half the gap)
};

Geometry geometry(const Lattice& lat, const PatternOptions& o) {
  Geometry g;
  const double pitch = std::sqrt(std::abs(lat.L.determinant()));
  const double pmin = std::min(lat.L.col(0).norm(), lat.L.col(1).norm());
  g.r_px = 0.5 * o.feature_um / o.pitch_um * pitch;
  g.gap_px = pmin - 2.0 * g.r_px * (pmin / pitch);
  g.margin_px = std::clamp(std::min(0.5 * g.gap_px, 3.0 + 0.15 * g.r_px), 1.0, 1e9);
  return g;
}

/// Background-normalised intensity centroid of a disc (see the header).
bool momentCentre(const cv::Mat& raw, Eigen::Vector2d& c, const Geometry& g, int border) {
  const double rw = g.r_px + g.margin_px;
  const double ring_in = rw + 0.5;
  const double ring_out = std::max(ring_in + 1.0, std::min(rw + 2.5, rw + 0.5 * g.gap_px - 0.5));
  for (int it = 0; it < 4; ++it) {
    // The disc and its blurred edge must be inside the border margin; the rest of the window and
    // the ring may be cut by the image (their weights are about zero).
    const double need = g.r_px + std::min(g.margin_px, 4.0);
    if (c.x() - need < border || c.y() - need < border || c.x() + need > raw.cols - 1 - border ||
        c.y() + need > raw.rows - 1 - border) {
      return false;
    }
    const int x0 = std::max(0, static_cast<int>(std::floor(c.x() - ring_out))),
              x1 = std::min(raw.cols - 1, static_cast<int>(std::ceil(c.x() + ring_out)));
    const int y0 = std::max(0, static_cast<int>(std::floor(c.y() - ring_out))),
              y1 = std::min(raw.rows - 1, static_cast<int>(std::ceil(c.y() + ring_out)));
    // Plane through the ring (local background).
    Eigen::Matrix3d AtA = Eigen::Matrix3d::Zero();
    Eigen::Vector3d Atb = Eigen::Vector3d::Zero();
    for (int y = y0; y <= y1; ++y) {
      const float* r = raw.ptr<float>(y);
      for (int x = x0; x <= x1; ++x) {
        const double d = std::hypot(x - c.x(), y - c.y());
        if (d >= ring_in && d <= ring_out) {
          const Eigen::Vector3d a(1.0, x - c.x(), y - c.y());
          AtA += a * a.transpose();
          Atb += a * double(r[x]);
        }
      }
    }
    const Eigen::Vector3d P = AtA.ldlt().solve(Atb);
    if (!P.allFinite() || !(P(0) > 0.0)) {
      return false;
    }
    double sw = 0, su = 0, sv = 0;
    for (int y = y0; y <= y1; ++y) {
      const float* r = raw.ptr<float>(y);
      for (int x = x0; x <= x1; ++x) {
        const double dx = x - c.x(), dy = y - c.y();
        if (dx * dx + dy * dy <= rw * rw) {
          const double w = 1.0 - r[x] / (P(0) + P(1) * dx + P(2) * dy);
          sw += w;
          su += w * dx;
          sv += w * dy;
        }
      }
    }
    if (!(sw > 0.0)) {
      return false;
    }
    const Eigen::Vector2d step(su / sw, sv / sw);
    c += step;
    if (step.norm() > g.r_px) {
      return false;
    }
    if (step.norm() < 1e-3) {
      break;
    }
  }
  return true;
}

/// Ellipse through gradient-maximum edge points on rays from c.
bool edgeFitCentre(const Gradients& grad, Eigen::Vector2d& c, const Geometry& g, int border,
                   cv::Size size) {
  const double w = std::max(1.5, g.margin_px);
  if (c.x() - g.r_px - w < border || c.y() - g.r_px - w < border ||
      c.x() + g.r_px + w > size.width - 1 - border ||
      c.y() + g.r_px + w > size.height - 1 - border) {
    return false;
  }
  for (int pass = 0; pass < 2; ++pass) {
    const int rays = std::clamp(static_cast<int>(2 * kPi * g.r_px), 16, 360);
    std::vector<cv::Point2f> pts;
    std::vector<double> peaks;
    for (int k = 0; k < rays; ++k) {
      const double a = 2 * kPi * k / rays;
      const Eigen::Vector2d n(std::cos(a), std::sin(a));
      double s = 0, pk = 0;
      if (edgePeak(grad, c + g.r_px * n, n, w, s, pk)) {
        const Eigen::Vector2d e = c + (g.r_px + s) * n;
        pts.emplace_back(static_cast<float>(e.x()), static_cast<float>(e.y()));
        peaks.push_back(pk);
      }
    }
    if (pts.size() < 8) {
      return false;
    }
    const double pmed = median(peaks);
    std::vector<cv::Point2f> keep;
    for (std::size_t k = 0; k < pts.size(); ++k) {
      if (peaks[k] > 0.5 * pmed) {
        keep.push_back(pts[k]);
      }
    }
    if (keep.size() < 8) {
      return false;
    }
    const cv::RotatedRect e = cv::fitEllipseDirect(keep);
    const Eigen::Vector2d nc(e.center.x, e.center.y);
    if (!nc.allFinite() || (nc - c).norm() > 0.5 * g.r_px) {
      return false;
    }
    c = nc;
  }
  return true;
}

struct Line {
  Eigen::Vector2d p, d;  ///< a point and the unit direction
};

bool intersect(const Line& a, const Line& b, Eigen::Vector2d& x) {
  Eigen::Matrix2d A;
  A.col(0) = a.d;
  A.col(1) = -b.d;
  if (std::abs(A.determinant()) < 0.2) {
    return false;
  }
  const Eigen::Vector2d t = A.inverse() * (b.p - a.p);
  x = a.p + t(0) * a.d;
  return true;
}

/// One side of a square (thesis 4.2.1: Sobel edges, then a line fit). The side is scanned across
/// pixel rows (a side within 45 degrees of the image's v axis) or columns (otherwise); on each
/// row the edge is the centroid of the Sobel derivative along the outward normal over a window
/// centred on the current line (an erf edge's derivative is symmetric along any line across it,
/// so the centroid is the edge for any sub-pixel phase and any slant); a least-squares line
/// x = c0 + c1 y (or y = c0 + c1 x) through the row centroids, with 3-sigma outliers dropped,
/// re-centres the windows, three times. Scanning along the pixel grid keeps the windows' ends off
/// the edge profile: a window turned with the edge cuts the grid unevenly and biases the slope.
bool sideLine(const Gradients& grad, const Eigen::Vector2d& mid, const Eigen::Vector2d& dir,
              const Eigen::Vector2d& n, double half, double w, int border, Line& out) {
  const cv::Mat& gx = grad.gx0;
  const cv::Mat& gy = grad.gy0;
  const bool rows = std::abs(dir.y()) >= std::abs(dir.x());
  // In scan coordinates: s runs along the scan lines (x for rows), t across them (y for rows).
  auto sOf = [&](const Eigen::Vector2d& p) { return rows ? p.x() : p.y(); };
  auto tOf = [&](const Eigen::Vector2d& p) { return rows ? p.y() : p.x(); };
  const double ds_dt = rows ? dir.x() / dir.y() : dir.y() / dir.x();
  double c0 = sOf(mid) - ds_dt * tOf(mid), c1 = ds_dt;  // s = c0 + c1 t
  const double t_half = half * std::abs(rows ? dir.y() : dir.x());
  const double s_half = w / std::abs(rows ? n.x() : n.y());  // the window across, along s
  const int t0 = static_cast<int>(std::ceil(tOf(mid) - t_half));
  const int t1 = static_cast<int>(std::floor(tOf(mid) + t_half));
  const int s_max = rows ? gx.cols : gx.rows, t_max = rows ? gx.rows : gx.cols;
  if (t1 - t0 < 2 || t0 < border || t1 > t_max - 1 - border) {
    return false;
  }
  std::vector<double> ts, ss;
  std::vector<char> use;
  for (int it = 0; it < 3; ++it) {
    ts.clear();
    ss.clear();
    for (int t = t0; t <= t1; ++t) {
      const double sc = c0 + c1 * t;
      const int a = static_cast<int>(std::ceil(sc - s_half)),
                b = static_cast<int>(std::floor(sc + s_half));
      if (a < border || b > s_max - 1 - border) {
        return false;
      }
      double sw = 0, sm = 0;
      for (int sp = a; sp <= b; ++sp) {
        const int x = rows ? sp : t, y = rows ? t : sp;
        const double g = gx.at<float>(y, x) * n.x() + gy.at<float>(y, x) * n.y();
        sw += g;
        sm += g * sp;
      }
      if (sw > 0.0) {
        ts.push_back(t);
        ss.push_back(sm / sw);
      }
    }
    use.assign(ts.size(), 1);
    for (int pass = 0; pass < 2; ++pass) {
      double St = 0, Ss = 0, Stt = 0, Sts = 0, N = 0;
      for (std::size_t k = 0; k < ts.size(); ++k) {
        if (use[k]) {
          St += ts[k];
          Ss += ss[k];
          Stt += ts[k] * ts[k];
          Sts += ts[k] * ss[k];
          N += 1;
        }
      }
      const double den = N * Stt - St * St;
      if (N < 3 || !(den > 0.0)) {
        return false;
      }
      c1 = (N * Sts - St * Ss) / den;
      c0 = (Ss - c1 * St) / N;
      std::vector<double> r;
      for (std::size_t k = 0; k < ts.size(); ++k) {
        r.push_back(std::abs(ss[k] - c0 - c1 * ts[k]));
      }
      const double lim = std::max(0.1, 3.0 * 1.4826 * median(r));
      for (std::size_t k = 0; k < ts.size(); ++k) {
        use[k] = r[k] <= lim ? 1 : 0;
      }
    }
  }
  const double tm = tOf(mid);
  const Eigen::Vector2d p =
      rows ? Eigen::Vector2d(c0 + c1 * tm, tm) : Eigen::Vector2d(tm, c0 + c1 * tm);
  Eigen::Vector2d d = rows ? Eigen::Vector2d(c1, 1.0) : Eigen::Vector2d(1.0, c1);
  out.p = p;
  out.d = d.normalized();
  return std::abs(out.d.dot(dir)) > std::cos(0.2);
}

/// The four corners of the square at blob centre c: order (-,-), (+,-), (-,+), (+,+) in (i, j).
bool squareCorners(const Gradients& grad, const Eigen::Vector2d& c, const Lattice& lat,
                   const PatternOptions& o, const Geometry& g, int border,
                   std::array<Eigen::Vector2d, 4>& corners) {
  const double h = 0.5 * o.feature_um / o.pitch_um;  // half side in lattice units
  const double w = std::max(2.5, std::min(g.margin_px + 1.0, 0.45 * g.gap_px));
  std::array<Line, 4> lines;  // +i side, -i side, +j side, -j side
  for (int s = 0; s < 4; ++s) {
    const int axis = s / 2;  // 0: the side across the i axis
    const double sign = (s % 2 == 0) ? 1.0 : -1.0;
    const Eigen::Vector2d across = lat.L.col(axis), along = lat.L.col(1 - axis);
    const Eigen::Vector2d mid = c + sign * h * across;
    const Eigen::Vector2d dir = along.normalized();
    Eigen::Vector2d n(-dir.y(), dir.x());
    if (n.dot(sign * across) < 0) {
      n = -n;
    }
    const double side_px = 2.0 * h * along.norm();
    const double skip = std::min(0.3 * side_px, 2.0 + g.margin_px + 0.05 * side_px);
    const double half = 0.5 * side_px - skip;
    if (half < 1.0) {
      return false;
    }
    if (!sideLine(grad, mid, dir, n, half, w, border, lines[static_cast<std::size_t>(s)])) {
      return false;
    }
  }
  const double tol = std::max(1.5, 0.15 * 2.0 * g.r_px);
  int k = 0;
  for (int sj : {-1, 1}) {
    for (int si : {-1, 1}) {
      const Line& li = lines[si > 0 ? 0 : 1];
      const Line& lj = lines[sj > 0 ? 2 : 3];
      Eigen::Vector2d x;
      if (!intersect(li, lj, x)) {
        return false;
      }
      const Eigen::Vector2d nominal = c + si * h * lat.L.col(0) + sj * h * lat.L.col(1);
      if ((x - nominal).norm() > tol) {
        return false;
      }
      corners[static_cast<std::size_t>(k++)] = x;
    }
  }
  return true;
}

enum class Kind { Circles, Squares };

Expected<PatternDetection> detect(const cv::Mat& gray, const PatternOptions& o, Kind kind) {
  const std::string_view who = kind == Kind::Circles ? "detectCircleGrid" : "detectSquareGrid";
  if (Status s = checkInputs(gray, o, who); !s) {
    return s;
  }
  auto prep = prepare(gray, who);
  if (!prep) {
    return prep.error();
  }
  Candidates cand = findCandidates(*prep, o.border_margin_px);
  PatternDetection out;
  out.candidates = cand.total;
  out.rejected_border = cand.border;
  out.rejected_shape = cand.shape;
  const int per = kind == Kind::Circles ? 1 : 4;
  auto tooFew = [&](int found) {
    return makeError(
        ErrorCode::InvalidArgument,
        std::string(who) + ": found " + std::to_string(found) + " features (" +
            std::to_string(cand.total) + " dark components, " + std::to_string(cand.border) +
            " cut by the border, " + std::to_string(cand.shape) +
            " of the wrong shape or size), min_features=" + std::to_string(o.min_features));
  };
  if (static_cast<int>(cand.blobs.size()) * per < o.min_features || cand.blobs.size() < 3) {
    return tooFew(static_cast<int>(cand.blobs.size()) * per);
  }
  const Eigen::Vector2d centre(0.5 * (gray.cols - 1), 0.5 * (gray.rows - 1));
  auto lat_or = fitLattice(cand.blobs, centre, o, who);
  if (!lat_or) {
    return lat_or.error();
  }
  Lattice& lat = *lat_or;
  out.rejected_lattice = lat.rejected;
  const Geometry geo = geometry(lat, o);
  // Size check against the expected area (dust of about the median size but off-lattice is
  // already gone; this catches dust sitting on a missing feature's site).
  const double expected_area = kind == Kind::Circles
                                   ? kPi * geo.r_px * geo.r_px
                                   : std::abs(lat.L.determinant()) * (o.feature_um / o.pitch_um) *
                                         (o.feature_um / o.pitch_um);
  Gradients grad;
  const bool need_grad = kind == Kind::Squares || o.circle_method == CircleMethod::EdgeFit;
  if (need_grad) {
    grad = gradients(prep->flat, kind == Kind::Circles);
  }
  struct Found {
    Eigen::Vector2i idx;
    std::vector<Eigen::Vector2d> px;
    double dist_to_centre;
  };
  std::vector<Found> found;
  for (std::size_t k = 0; k < cand.blobs.size(); ++k) {
    if (!lat.ok[k]) {
      continue;
    }
    const Blob& b = cand.blobs[k];
    const double ratio = b.area / expected_area;
    if (ratio < o.min_area_ratio || ratio > o.max_area_ratio) {
      ++out.rejected_shape;
      continue;
    }
    Found f{lat.idx[k], {}, 0.0};
    if (kind == Kind::Circles) {
      Eigen::Vector2d c = b.c;
      const bool ok = o.circle_method == CircleMethod::Moments
                          ? momentCentre(prep->raw, c, geo, o.border_margin_px)
                          : edgeFitCentre(grad, c, geo, o.border_margin_px, gray.size());
      if (!ok) {
        ++out.rejected_fit;
        continue;
      }
      f.px.push_back(c);
      f.dist_to_centre = (c - centre).norm();
    } else {
      std::array<Eigen::Vector2d, 4> corners;
      if (!squareCorners(grad, b.c, lat, o, geo, o.border_margin_px, corners)) {
        ++out.rejected_fit;
        continue;
      }
      f.px.assign(corners.begin(), corners.end());
      f.dist_to_centre =
          (0.25 * (corners[0] + corners[1] + corners[2] + corners[3]) - centre).norm();
    }
    found.push_back(std::move(f));
  }
  if (static_cast<int>(found.size()) * per < o.min_features) {
    return tooFew(static_cast<int>(found.size()) * per);
  }
  // Index origin: the accepted feature nearest the image centre.
  const auto origin =
      std::min_element(found.begin(), found.end(), [](const auto& a, const auto& b) {
        return a.dist_to_centre < b.dist_to_centre;
      })->idx;
  std::sort(found.begin(), found.end(), [](const Found& a, const Found& b) {
    return a.idx.y() != b.idx.y() ? a.idx.y() < b.idx.y() : a.idx.x() < b.idx.x();
  });
  const double half = 0.5 * o.feature_um;
  for (const auto& f : found) {
    const int i = f.idx.x() - origin.x(), j = f.idx.y() - origin.y();
    const Eigen::Vector3d base(i * o.pitch_um, j * o.pitch_um, 0.0);
    if (kind == Kind::Circles) {
      out.features.push_back({f.px[0], base, i, j});
    } else {
      const std::array<Eigen::Vector3d, 4> off = {
          Eigen::Vector3d(-half, -half, 0), Eigen::Vector3d(half, -half, 0),
          Eigen::Vector3d(-half, half, 0), Eigen::Vector3d(half, half, 0)};
      for (std::size_t c = 0; c < 4; ++c) {
        out.features.push_back({f.px[c], base + off[c], i, j});
      }
    }
  }
  out.step_i_px = lat.L.col(0);
  out.step_j_px = lat.L.col(1);
  out.pitch_px = std::sqrt(std::abs(lat.L.determinant()));
  out.angle_rad = std::atan2(out.step_i_px.y(), out.step_i_px.x());
  out.lattice_rms_px = lat.rms_px;
  return out;
}

}  // namespace

Expected<PatternDetection> detectCircleGrid(const cv::Mat& gray, const PatternOptions& options) {
  return detect(gray, options, Kind::Circles);
}

Expected<PatternDetection> detectSquareGrid(const cv::Mat& gray, const PatternOptions& options) {
  return detect(gray, options, Kind::Squares);
}

std::vector<Correspondence> toCorrespondences(const PatternDetection& detection) {
  std::vector<Correspondence> out;
  out.reserve(detection.features.size());
  for (const auto& f : detection.features) {
    out.push_back({f.pattern_um, f.image_px});
  }
  return out;
}

}  // namespace umanip::calib
