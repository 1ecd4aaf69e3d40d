// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/Disc.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <opencv2/imgproc.hpp>

#include "core/common/Statistics.h"
#include "core/vision/Sampling.h"
#include "devices/api/Checks.h"

namespace umanip::vision {

namespace {

constexpr std::string_view kWho = "disc";

struct Circle {
  double u = 0.0, v = 0.0, r = 0.0;
};

/// Algebraic (Kasa) circle fit, then Gauss-Newton on the geometric distances.
bool fitCircle(const std::vector<Eigen::Vector2d>& p, Circle& c) {
  if (p.size() < 5) {
    return false;
  }
  Eigen::MatrixXd A(static_cast<Eigen::Index>(p.size()), 3);
  Eigen::VectorXd b(static_cast<Eigen::Index>(p.size()));
  for (std::size_t i = 0; i < p.size(); ++i) {
    const auto k = static_cast<Eigen::Index>(i);
    A(k, 0) = p[i].x();
    A(k, 1) = p[i].y();
    A(k, 2) = 1.0;
    b(k) = p[i].squaredNorm();
  }
  const Eigen::Vector3d s = A.colPivHouseholderQr().solve(b);
  c.u = 0.5 * s(0);
  c.v = 0.5 * s(1);
  const double r2 = s(2) + c.u * c.u + c.v * c.v;
  if (!(r2 > 0.0)) {
    return false;
  }
  c.r = std::sqrt(r2);
  for (int it = 0; it < 10; ++it) {
    Eigen::Matrix3d JtJ = Eigen::Matrix3d::Zero();
    Eigen::Vector3d Jtr = Eigen::Vector3d::Zero();
    for (const auto& q : p) {
      const double dx = q.x() - c.u, dy = q.y() - c.v;
      const double d = std::hypot(dx, dy);
      if (d < 1e-9) {
        continue;
      }
      const Eigen::Vector3d j(-dx / d, -dy / d, -1.0);
      const double res = d - c.r;
      JtJ += j * j.transpose();
      Jtr += j * res;
    }
    const Eigen::Vector3d step = JtJ.ldlt().solve(-Jtr);
    c.u += step(0);
    c.v += step(1);
    c.r += step(2);
    if (step.norm() < 1e-6) {
      break;
    }
  }
  return std::isfinite(c.u) && std::isfinite(c.v) && c.r > 0.0;
}

}  // namespace

Status checkDiscOptions(const DiscOptions& o) {
  if (Status s = checkPositive(kWho, "min_radius_px", o.min_radius_px); !s) {
    return s;
  }
  if (!(o.max_radius_px > o.min_radius_px)) {
    return makeError(ErrorCode::InvalidArgument,
                     "disc: max_radius_px=" + formatNumber(o.max_radius_px) +
                         " must exceed min_radius_px=" + formatNumber(o.min_radius_px));
  }
  if (o.rays < 16) {
    return makeError(ErrorCode::InvalidArgument,
                     "disc: rays=" + std::to_string(o.rays) + " (at least 16)");
  }
  if (Status s = checkInRange(kWho, "search_fraction", o.search_fraction, 0.01, 0.5); !s) {
    return s;
  }
  if (Status s = checkInRange(kWho, "min_dip", o.min_dip, 0.0, 1.0); !s) {
    return s;
  }
  if (Status s = checkInRange(kWho, "min_coverage", o.min_coverage, 0.05, 1.0); !s) {
    return s;
  }
  if (o.coarse_size_px < 64) {
    return makeError(ErrorCode::InvalidArgument,
                     "disc: coarse_size_px=" + std::to_string(o.coarse_size_px) + " (at least 64)");
  }
  return {};
}

Expected<DiscDetection> detectDisc(const cv::Mat& image, const DiscOptions& o) {
  if (Status s = checkDiscOptions(o); !s) {
    return s;
  }
  if (image.empty() || (image.type() != CV_8UC1 && image.type() != CV_16UC1)) {
    return makeError(
        ErrorCode::InvalidArgument,
        "disc: the image is empty or not Mono8/Mono16 (type " + std::to_string(image.type()) + ")");
  }
  cv::Mat f;
  image.convertTo(f, CV_32F, image.type() == CV_16UC1 ? 1.0 / 257.0 : 1.0);

  // Coarse: Hough circles on the reduced image of the thin dark lines (a black top-hat: the
  // closing less the image, which keeps what is darker than its surround over less than the
  // kernel). The ring stands out there; the yolk's edge, a step, and its broad mottling do not,
  // so a faint, defocused ring is not outvoted by the yolk.
  const double scale =
      std::min(1.0, static_cast<double>(o.coarse_size_px) / std::max(f.cols, f.rows));
  const int kernel = 2 * static_cast<int>(std::ceil(1.5 / scale)) + 1;
  cv::Mat lines;
  cv::morphologyEx(f, lines, cv::MORPH_BLACKHAT,
                   cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(kernel, kernel)));
  cv::Mat small;
  cv::resize(lines, small, cv::Size(), scale, scale, cv::INTER_AREA);
  cv::GaussianBlur(small, small, cv::Size(0, 0), 1.0);
  cv::Mat small8;
  cv::normalize(small, small8, 0, 255, cv::NORM_MINMAX, CV_8U);
  const int rmin = std::max(2, static_cast<int>(std::floor(o.min_radius_px * scale)));
  const int rmax = std::max(rmin + 1, static_cast<int>(std::ceil(o.max_radius_px * scale)));
  std::vector<cv::Vec3f> found;
  cv::HoughCircles(small8, found, cv::HOUGH_GRADIENT, 1.0, std::max(small8.cols, small8.rows), 60.0,
                   12.0, rmin, rmax);
  if (found.empty()) {
    return makeError(ErrorCode::NotSupported, "disc: no circle of radius " +
                                                  formatNumber(o.min_radius_px) + " to " +
                                                  formatNumber(o.max_radius_px) + " px is seen");
  }
  Circle c{found[0][0] / scale, found[0][1] / scale, found[0][2] / scale};

  // Fine: the ring's darkest point along rays, twice (the second from the first fit's centre).
  cv::Mat sm;
  cv::GaussianBlur(f, sm, cv::Size(0, 0), 1.0);
  std::vector<Eigen::Vector2d> pts;
  for (int pass = 0; pass < 2; ++pass) {
    pts.clear();
    const double half = o.search_fraction * c.r;
    const int n = std::max(8, static_cast<int>(std::ceil(2.0 * half)));
    for (int k = 0; k < o.rays; ++k) {
      const double a = 2.0 * std::numbers::pi * k / o.rays;
      const double ca = std::cos(a), sa = std::sin(a);
      std::vector<double> prof;
      prof.reserve(static_cast<std::size_t>(n) + 1);
      bool ok = true;
      for (int i = 0; i <= n && ok; ++i) {
        const double r = c.r - half + 2.0 * half * i / n;
        double val = 0.0;
        ok = detail::sampleBilinearAs<float>(sm, c.u + r * ca, c.v + r * sa, val);
        prof.push_back(val);
      }
      if (!ok) {
        continue;  // the ring leaves the image here
      }
      const auto it = std::min_element(prof.begin() + 1, prof.end() - 1);
      const auto i = static_cast<std::size_t>(it - prof.begin());
      const double med = median(prof);
      if (!(med > 0.0) || (med - *it) / med < o.min_dip) {
        continue;  // no ring here (the probe, a jaw or the glass hides it)
      }
      // Sub-sample: a parabola through the minimum and its neighbours.
      const double y0 = prof[i - 1], y1 = prof[i], y2 = prof[i + 1];
      const double den = y0 - 2.0 * y1 + y2;
      const double off = den > 0.0 ? 0.5 * (y0 - y2) / den : 0.0;
      const double r = c.r - half + 2.0 * half * (static_cast<double>(i) + off) / n;
      pts.emplace_back(c.u + r * ca, c.v + r * sa);
    }
    // Robust fit: drop points beyond 3 robust sigmas of the circle, refit.
    for (int round = 0; round < 3; ++round) {
      Circle fc;
      if (!fitCircle(pts, fc)) {
        return makeError(
            ErrorCode::NotSupported,
            "disc: the ring's points (" + std::to_string(pts.size()) + ") do not make a circle");
      }
      std::vector<double> res;
      for (const auto& q : pts) {
        res.push_back(std::abs(std::hypot(q.x() - fc.u, q.y() - fc.v) - fc.r));
      }
      const double lim = std::max(0.3, 3.0 * 1.4826 * median(res));
      std::vector<Eigen::Vector2d> keep;
      for (std::size_t i = 0; i < pts.size(); ++i) {
        if (res[i] <= lim) {
          keep.push_back(pts[i]);
        }
      }
      c = fc;
      if (keep.size() == pts.size()) {
        break;
      }
      pts = std::move(keep);
    }
  }
  const double coverage = static_cast<double>(pts.size()) / o.rays;
  if (coverage < o.min_coverage) {
    return makeError(ErrorCode::NotSupported, "disc: the ring is seen on " +
                                                  std::to_string(pts.size()) + " of " +
                                                  std::to_string(o.rays) + " rays (fewer than " +
                                                  formatNumber(100.0 * o.min_coverage) + " %)");
  }
  if (c.r < o.min_radius_px || c.r > o.max_radius_px) {
    return makeError(ErrorCode::NotSupported, "disc: the ring's radius " + formatNumber(c.r) +
                                                  " px is outside " +
                                                  formatNumber(o.min_radius_px) + " to " +
                                                  formatNumber(o.max_radius_px) + " px");
  }
  double ss = 0.0;
  for (const auto& q : pts) {
    const double d = std::hypot(q.x() - c.u, q.y() - c.v) - c.r;
    ss += d * d;
  }
  DiscDetection out;
  out.u_px = c.u;
  out.v_px = c.v;
  out.radius_px = c.r;
  out.points = static_cast<int>(pts.size());
  out.rms_px = std::sqrt(ss / static_cast<double>(pts.size()));
  // A circle's centre from N points spread around it: each coordinate's variance 2 s^2 / N.
  out.sigma_px = out.rms_px * std::sqrt(2.0 / static_cast<double>(pts.size()));
  return out;
}

}  // namespace umanip::vision
