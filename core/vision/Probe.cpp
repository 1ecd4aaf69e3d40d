// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/Probe.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <opencv2/imgproc.hpp>

#include "core/vision/ImageChecks.h"
#include "core/vision/Sampling.h"
#include "core/vision/Spheres.h"

namespace umanip::vision {

namespace {

bool sampleBilinearF(const cv::Mat& img, double x, double y, double& out) {
  const double fx = std::floor(x);
  const double fy = std::floor(y);
  const int x0 = static_cast<int>(fx);
  const int y0 = static_cast<int>(fy);
  if (x0 < 0 || y0 < 0 || x0 + 1 >= img.cols || y0 + 1 >= img.rows) {
    return false;
  }
  const double ax = x - fx;
  const double ay = y - fy;
  const float* r0 = img.ptr<float>(y0) + x0;
  const float* r1 = img.ptr<float>(y0 + 1) + x0;
  const double top = r0[0] + ax * (r0[1] - r0[0]);
  const double bottom = r1[0] + ax * (r1[1] - r1[0]);
  out = top + ay * (bottom - top);
  return true;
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
  // The end's outline t(s) across the width: flat (a tipless cantilever: the tip is the mid-line
  // crossing, the thesis's rule), a symmetric point (two lines meeting inside), or a chisel (one
  // slanted line meeting a side edge). The apex is the intersection of the fitted lines.
  double s_tip = 0.0;
  double t_tip = t_mid;
  {
    const double hw = 0.5 * width;
    std::vector<Eigen::Vector2d> prof;  // (s, t)
    for (double so = -(hw - 1.5); so <= hw - 1.5 + 1e-9; so += 0.5) {
      double tt = 0.0;
      if (crossing(so, tt)) {
        prof.emplace_back(so, tt);
      }
    }
    if (prof.size() >= 5) {
      std::size_t imax = 0;
      double tmin = 1e300;
      for (std::size_t i = 0; i < prof.size(); ++i) {
        if (prof[i].y() > prof[imax].y()) {
          imax = i;
        }
        tmin = std::min(tmin, prof[i].y());
      }
      auto fitLine = [](const std::vector<Eigen::Vector2d>& q, double& a0, double& b1) {
        // t = a + b s, least squares
        if (q.size() < 3) {
          return false;
        }
        Eigen::Matrix2d A = Eigen::Matrix2d::Zero();
        Eigen::Vector2d y = Eigen::Vector2d::Zero();
        for (const auto& p : q) {
          const Eigen::Vector2d r(1.0, p.x());
          A += r * r.transpose();
          y += r * p.y();
        }
        const Eigen::Vector2d x = A.ldlt().solve(y);
        a0 = x(0);
        b1 = x(1);
        return x.allFinite();
      };
      if (prof[imax].y() - tmin > 1.0) {
        std::vector<Eigen::Vector2d> left(prof.begin(), prof.begin() + static_cast<long>(imax));
        std::vector<Eigen::Vector2d> right(prof.begin() + static_cast<long>(imax) + 1, prof.end());
        double al = 0, bl = 0, ar = 0, br = 0;
        const bool okl = fitLine(left, al, bl) && bl > 0.2;
        const bool okr = fitLine(right, ar, br) && br < -0.2;
        if (okl && okr) {
          s_tip = (ar - al) / (bl - br);
          t_tip = al + bl * s_tip;
        } else if (okl) {  // rises towards +s: the apex is on the +n side edge
          s_tip = cf[1] - c_mid;
          t_tip = al + bl * s_tip;
        } else if (okr) {
          s_tip = cf[0] - c_mid;
          t_tip = ar + br * s_tip;
        }
        if (!(std::abs(s_tip) <= hw + 1.0) || !(t_tip >= t_mid - 1.0) ||
            !(t_tip <= prof[imax].y() + hw)) {
          s_tip = prof[imax].x();  // the fit went astray: the outline's farthest sample
          t_tip = prof[imax].y();
        }
      }
    }
  }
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
  double dx = 0.0;
  double dy = 0.0;
  if (max_l.x > 0 && max_l.y > 0 && max_l.x + 1 < res.cols && max_l.y + 1 < res.rows) {
    // Least-squares quadratic f = c0 + c1 x + c2 y + c3 x^2 + c4 xy + c5 y^2 on the 3x3 grid.
    double s[3][3];
    for (int j = -1; j <= 1; ++j) {
      for (int i = -1; i <= 1; ++i) {
        s[j + 1][i + 1] = res.at<float>(max_l.y + j, max_l.x + i);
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
    // Closed form for the 3x3 grid: x = i, y = j in {-1, 0, 1}.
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
  TemplateMatch m;
  m.tip_u_px = roi->x + max_l.x + dx + tmpl.tip_u_px;
  m.tip_v_px = roi->y + max_l.y + dy + tmpl.tip_v_px;
  m.score = max_v;
  return m;
}

}  // namespace umanip::vision
