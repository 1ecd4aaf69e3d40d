// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/Gripper.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "core/common/Statistics.h"
#include "core/vision/ImageChecks.h"
#include "core/vision/Sampling.h"
#include "core/vision/Spheres.h"

namespace umanip::vision {

namespace {

constexpr double kStepPx = 0.5;       // sample spacing along a scan line
constexpr double kScanGapPx = 1.0;    // spacing of the scan lines
constexpr double kAgreementPx = 2.0;  // pairs within this of the common mid-line and width

struct Run {
  int i0 = 0;
  int i1 = 0;
  int imin = 0;
  double min = 0.0;
  bool cut0 = false;  // the run starts at the ROI's border
  bool cut1 = false;
};

struct Pair {
  double t = 0.0;
  double sa = 0.0;  // inner edge of the -normal jaw
  double sb = 0.0;  // inner edge of the +normal jaw
  double mina = 0.0;
  double minb = 0.0;
  double wa = 0.0;
  double wb = 0.0;
};

// The background next to an edge: the median of kWindowSamples samples from kFarPx beyond the
// edge. The background is not flat (vignetting: 4 % from the centre to the corners in the
// simulator), and with the image-wide level the half level was 1-2 DN too low near the image
// centre: the jaws' inner edges and ends 0.03-0.06 px into the jaws (simulator, any zoom). A local
// level off the image-wide one by more than kLocalTolerance is something else (a sphere's rim or
// centre beyond the end, in the gap) and the image-wide level is used.
constexpr double kFarPx = 12.0;
constexpr int kFarSamples = static_cast<int>(kFarPx / kStepPx);
constexpr double kLocalTolerance = 0.06;
constexpr int kWindowSamples = 8;

/// s = c0 + c1 t by least squares with two passes of 3-sigma rejection; false if degenerate.
bool fitEdge(std::vector<std::pair<double, double>> pts, double& c0, double& c1, int& kept) {
  for (int pass = 0; pass < 3; ++pass) {
    if (pts.size() < 4) {
      return false;
    }
    double st = 0.0;
    double ss = 0.0;
    double stt = 0.0;
    double sts = 0.0;
    const double n = static_cast<double>(pts.size());
    for (const auto& [t, s] : pts) {
      st += t;
      ss += s;
      stt += t * t;
      sts += t * s;
    }
    const double den = n * stt - st * st;
    if (!(std::abs(den) > 1e-9)) {
      return false;
    }
    c1 = (n * sts - st * ss) / den;
    c0 = (ss - c1 * st) / n;
    double se = 0.0;
    for (const auto& [t, s] : pts) {
      se += (s - c0 - c1 * t) * (s - c0 - c1 * t);
    }
    const double cut = std::max(3.0 * std::sqrt(se / n), 0.15);
    std::vector<std::pair<double, double>> in;
    for (const auto& p : pts) {
      if (std::abs(p.second - c0 - c1 * p.first) <= cut) {
        in.push_back(p);
      }
    }
    if (in.size() == pts.size()) {
      break;
    }
    pts.swap(in);
  }
  kept = static_cast<int>(pts.size());
  return pts.size() >= 4;
}

// fitLineLmeds keeps the points within this of its line (at least): only gross departures
// (a sphere or speck at some depths: pixels) are its to remove; small ones are fitEdge's.
constexpr double kLmedsMinCutPx = 0.5;

/// s = c0 + c1 t through the points, robust to up to half of them lying off the line (a sphere
/// or speck touching a jaw's end lengthens it at some depths only, and those points can form a
/// trend of their own that a least-squares fit with 3-sigma rejection follows: simulator, zoom 2,
/// a jaw end fitted 12 px short): the line through two of the points with the least median
/// residual, then fitEdge on the points near it.
bool fitLineLmeds(const std::vector<std::pair<double, double>>& pts, double& c0, double& c1,
                  int& kept) {
  const std::size_t n = pts.size();
  if (n < 4) {
    return false;
  }
  double best_med = std::numeric_limits<double>::infinity();
  double b0 = 0.0;
  double b1 = 0.0;
  std::vector<double> res(n);
  for (std::size_t i = 0; i < n; ++i) {
    for (std::size_t j = i + 1; j < n; ++j) {
      const double dt = pts[j].first - pts[i].first;
      if (!(std::abs(dt) > 1e-6)) {
        continue;
      }
      const double k1 = (pts[j].second - pts[i].second) / dt;
      const double k0 = pts[i].second - k1 * pts[i].first;
      for (std::size_t k = 0; k < n; ++k) {
        res[k] = std::abs(pts[k].second - k0 - k1 * pts[k].first);
      }
      const double med = median(res);
      if (med < best_med) {
        best_med = med;
        b0 = k0;
        b1 = k1;
      }
    }
  }
  if (!std::isfinite(best_med)) {
    return false;
  }
  const double cut = std::max(3.0 * 1.4826 * best_med, kLmedsMinCutPx);
  std::vector<std::pair<double, double>> in;
  for (const auto& p : pts) {
    if (std::abs(p.second - b0 - b1 * p.first) <= cut) {
      in.push_back(p);
    }
  }
  if (2 * in.size() < n) {
    return false;
  }
  return fitEdge(std::move(in), c0, c1, kept);
}

/// The median of `samples` when it is within kLocalTolerance of the image-wide background `bg`,
/// otherwise `bg`.
double localBackground(std::vector<double> samples, double bg) {
  const double m = median(std::move(samples));
  return std::abs(m - bg) <= kLocalTolerance * bg ? m : bg;
}

/// localBackground of prof[first .. last]; `bg` when that is outside the profile or has a NaN.
double windowBackground(const std::vector<double>& prof, int first, int last, double bg) {
  if (first < 0 || last < first || last >= static_cast<int>(prof.size())) {
    return bg;
  }
  std::vector<double> w(prof.begin() + first, prof.begin() + last + 1);
  for (double x : w) {
    if (std::isnan(x)) {
      return bg;
    }
  }
  return localBackground(std::move(w), bg);
}

}  // namespace

Expected<GripperCentre> detectGripperCentreTop(const cv::Mat& image, const GripperTopParams& params,
                                               const cv::Rect& roi_in) {
  const char* who = "detectGripperCentreTop";
  if (Status s = checkMono8(image, who); !s) {
    return s;
  }
  if (!std::isfinite(params.axis_angle_rad) || !(params.min_opening_px > 0.0) ||
      !(params.max_opening_px > params.min_opening_px) || !(params.min_jaw_width_px > 0.0) ||
      !(params.smoothing_sigma_px >= 0.0 && params.smoothing_sigma_px <= 10.0) ||
      !(params.level_tips_tolerance_px >= 0.0)) {
    return makeError(ErrorCode::InvalidArgument,
                     std::string(who) +
                         ": axis_angle_rad=" + std::to_string(params.axis_angle_rad) +
                         " opening [" + std::to_string(params.min_opening_px) + ", " +
                         std::to_string(params.max_opening_px) +
                         "] px min_jaw_width_px=" + std::to_string(params.min_jaw_width_px) +
                         " smoothing_sigma_px=" + std::to_string(params.smoothing_sigma_px) +
                         ": not a valid parameter set");
  }
  auto roi_or = resolveRoi(image, roi_in, who);
  if (!roi_or) {
    return roi_or.error();
  }
  const cv::Rect roi = *roi_or;
  if (roi.width < 16 || roi.height < 16) {
    return makeError(ErrorCode::OutOfRange, std::string(who) + ": ROI of " +
                                                std::to_string(roi.width) + "x" +
                                                std::to_string(roi.height) + " px is too small");
  }
  auto bg_or = backgroundLevel(image(roi));
  if (!bg_or) {
    return bg_or.error().withContext(who);
  }
  const double bg = *bg_or;
  const double thr = 0.9 * bg;
  cv::Mat sm;
  if (params.smoothing_sigma_px > 0.0) {
    const int k = detail::kernelSize(params.smoothing_sigma_px);
    cv::GaussianBlur(image(roi), sm, cv::Size(k, k), params.smoothing_sigma_px,
                     params.smoothing_sigma_px, cv::BORDER_REPLICATE);
  } else {
    sm = image(roi);
  }

  // Scan frame: t along the axis (towards the tips), s along the normal, origin at the ROI centre.
  const double du = std::cos(params.axis_angle_rad);
  const double dv = std::sin(params.axis_angle_rad);
  const double nu = -dv;
  const double nv = du;
  const double cu = 0.5 * (sm.cols - 1);
  const double cv0 = 0.5 * (sm.rows - 1);
  const double reach = 0.5 * std::hypot(sm.cols, sm.rows);
  auto at = [&](double t, double s, double& out) {
    return detail::sampleBilinear(sm, cu + t * du + s * nu, cv0 + t * dv + s * nv, out);
  };
  const int ns = static_cast<int>(2.0 * reach / kStepPx) + 1;
  constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
  std::vector<double> prof(static_cast<std::size_t>(ns));
  std::vector<Pair> pairs;
  std::vector<Run> runs;
  for (double t = -reach; t <= reach; t += kScanGapPx) {
    for (int i = 0; i < ns; ++i) {
      double val = 0.0;
      prof[static_cast<std::size_t>(i)] = at(t, -reach + i * kStepPx, val) ? val : kNaN;
    }
    runs.clear();
    for (int i = 0; i < ns;) {
      const double val = prof[static_cast<std::size_t>(i)];
      if (std::isnan(val) || val >= thr) {
        ++i;
        continue;
      }
      Run r;
      r.i0 = i;
      r.imin = i;
      r.min = val;
      r.cut0 = i == 0 || std::isnan(prof[static_cast<std::size_t>(i - 1)]);
      while (i < ns && !std::isnan(prof[static_cast<std::size_t>(i)]) &&
             prof[static_cast<std::size_t>(i)] < thr) {
        if (prof[static_cast<std::size_t>(i)] < r.min) {
          r.min = prof[static_cast<std::size_t>(i)];
          r.imin = i;
        }
        ++i;
      }
      r.i1 = i - 1;
      r.cut1 = i >= ns || std::isnan(prof[static_cast<std::size_t>(i)]);
      runs.push_back(r);
    }
    for (std::size_t k = 0; k + 1 < runs.size(); ++k) {
      const Run& a = runs[k];
      const Run& b = runs[k + 1];
      const double wa = (a.i1 - a.i0 + 1) * kStepPx;
      const double wb = (b.i1 - b.i0 + 1) * kStepPx;
      const double gap = (b.i0 - a.i1) * kStepPx;
      if ((wa < params.min_jaw_width_px && !a.cut0) || (wb < params.min_jaw_width_px && !b.cut1) ||
          gap < params.min_opening_px || gap > params.max_opening_px) {
        continue;
      }
      // Half-level crossings: from A's darkest sample forward, from B's darkest backward. The
      // half level lies between the run's darkest value and the background next to its edge:
      // kWindowSamples from kFarPx into the gap, when the gap leaves that far from both runs.
      const int a_first = a.i1 + kFarSamples;
      const int b_last = b.i0 - kFarSamples;
      const bool wide = a_first + kWindowSamples - 1 <= b_last;
      const double bg_a =
          wide ? windowBackground(prof, a_first, a_first + kWindowSamples - 1, bg) : bg;
      const double bg_b =
          wide ? windowBackground(prof, b_last - kWindowSamples + 1, b_last, bg) : bg;
      const double la = 0.5 * (bg_a + a.min);
      const double lb = 0.5 * (bg_b + b.min);
      int ia = a.imin;
      while (ia + 1 < b.i0 && prof[static_cast<std::size_t>(ia + 1)] < la) {
        ++ia;
      }
      int ib = b.imin;
      while (ib - 1 > a.i1 && prof[static_cast<std::size_t>(ib - 1)] < lb) {
        --ib;
      }
      const double pa0 = prof[static_cast<std::size_t>(ia)];
      const double pa1 = prof[static_cast<std::size_t>(ia + 1)];
      const double pb0 = prof[static_cast<std::size_t>(ib)];
      const double pb1 = prof[static_cast<std::size_t>(ib - 1)];
      if (!(pa1 > pa0) || !(pb1 > pb0)) {
        continue;
      }
      const double sa = -reach + (ia + (la - pa0) / (pa1 - pa0)) * kStepPx;
      const double sb = -reach + (ib - (lb - pb0) / (pb1 - pb0)) * kStepPx;
      pairs.push_back({t, sa, sb, a.min, b.min, wa, wb});
    }
  }
  if (pairs.size() < 5) {
    return makeError(ErrorCode::NotSupported,
                     std::string(who) + ": no two jaws with an opening of " +
                         std::to_string(params.min_opening_px) + "-" +
                         std::to_string(params.max_opening_px) + " px along the axis (" +
                         std::to_string(pairs.size()) + " scan lines)");
  }

  // The common mid-line: mode of the pairs' mid-points (1 px bins), then the median width.
  double mode_mid = 0.0;
  {
    const int nb = static_cast<int>(2.0 * reach) + 3;
    std::vector<int> hist(static_cast<std::size_t>(nb), 0);
    for (const auto& p : pairs) {
      const int b = std::clamp(static_cast<int>(0.5 * (p.sa + p.sb) + reach + 1.0), 0, nb - 1);
      ++hist[static_cast<std::size_t>(b)];
    }
    int best = 0;
    int best_n = -1;
    for (int b = 1; b + 1 < nb; ++b) {
      const int n = hist[static_cast<std::size_t>(b - 1)] + hist[static_cast<std::size_t>(b)] +
                    hist[static_cast<std::size_t>(b + 1)];
      if (n > best_n) {
        best_n = n;
        best = b;
      }
    }
    std::vector<double> mids;
    for (const auto& p : pairs) {
      const double m = 0.5 * (p.sa + p.sb);
      if (std::abs(m - (best - reach - 0.5)) <= kAgreementPx) {
        mids.push_back(m);
      }
    }
    mode_mid = median(mids);
  }
  std::vector<Pair> kept;
  {
    std::vector<double> widths;
    for (const auto& p : pairs) {
      if (std::abs(0.5 * (p.sa + p.sb) - mode_mid) <= kAgreementPx) {
        widths.push_back(p.sb - p.sa);
      }
    }
    const double w_med = median(widths);
    for (const auto& p : pairs) {
      if (std::abs(0.5 * (p.sa + p.sb) - mode_mid) <= kAgreementPx &&
          std::abs(p.sb - p.sa - w_med) <= kAgreementPx) {
        kept.push_back(p);
      }
    }
  }
  std::vector<std::pair<double, double>> ea;
  std::vector<std::pair<double, double>> eb;
  std::vector<double> mins_a;
  std::vector<double> mins_b;
  std::vector<double> ws_a;
  std::vector<double> ws_b;
  std::vector<double> ts;
  for (const auto& p : kept) {
    ea.emplace_back(p.t, p.sa);
    eb.emplace_back(p.t, p.sb);
    mins_a.push_back(p.mina);
    mins_b.push_back(p.minb);
    ws_a.push_back(p.wa);
    ws_b.push_back(p.wb);
    ts.push_back(p.t);
  }
  double a0 = 0.0;
  double a1 = 0.0;
  double b0 = 0.0;
  double b1 = 0.0;
  int na = 0;
  int nb = 0;
  if (!fitEdge(ea, a0, a1, na) || !fitEdge(eb, b0, b1, nb)) {
    return makeError(ErrorCode::NotSupported,
                     std::string(who) + ": the inner edges of the jaws could not be fitted (" +
                         std::to_string(kept.size()) + " consistent scan lines)");
  }

  // Each jaw's end: the first half-level crossing along +t, walking from the middle of the jaws'
  // scan lines (inside both jaws; chance pairs beyond the tips are few), at depths inside the
  // jaw; a line through them (t as a function of the depth), extrapolated to the inner edge
  // (depth 0). A sphere lying on a jaw keeps it dark; one beyond the tips is never reached.
  const double t_start = median(ts);
  auto jawTip = [&](double c0, double c1, double side, double jaw_min, double jaw_w,
                    double& t_tip) {
    const double d_first = 2.0 * params.smoothing_sigma_px + 2.0;
    const double d_last = std::max(d_first + 2.0, std::min(0.6 * jaw_w, d_first + 12.0));
    // The first crossing of `level` along +t from t_start at `depth` inside the jaw, or NaN.
    auto crossing = [&](double depth, double level) {
      double prev = 0.0;
      bool have_prev = false;
      for (double t = t_start; t <= reach; t += 0.25) {
        const double s = c0 + c1 * t - side * depth;
        double val = 0.0;
        if (!at(t, s, val)) {
          break;  // left the ROI inside the jaw: no end here
        }
        if (have_prev && prev < level && val >= level) {
          return t - 0.25 + 0.25 * (level - prev) / (val - prev);
        }
        prev = val;
        have_prev = true;
      }
      return kNaN;
    };
    // First with the image-wide background, then again with the background beyond this end: the
    // median of the samples kFarPx beyond the first crossings at all depths (a sphere touching the
    // end at a few depths does not move it).
    std::vector<double> depths;
    std::vector<double> beyond;
    for (double depth = d_first; depth <= d_last; depth += 1.0) {
      const double t_end = crossing(depth, 0.5 * (bg + jaw_min));
      if (std::isnan(t_end)) {
        continue;
      }
      depths.push_back(depth);
      for (int k = 0; k < kWindowSamples; ++k) {
        const double t = t_end + kFarPx + k * kStepPx;
        double val = 0.0;
        if (at(t, c0 + c1 * t - side * depth, val)) {
          beyond.push_back(val);
        }
      }
    }
    const bool enough = !beyond.empty() && 2 * beyond.size() >= kWindowSamples * depths.size();
    const double level = 0.5 * ((enough ? localBackground(std::move(beyond), bg) : bg) + jaw_min);
    std::vector<std::pair<double, double>> pts;  // (depth, t)
    for (double depth : depths) {
      const double t_end = crossing(depth, level);
      if (!std::isnan(t_end)) {
        pts.emplace_back(depth, t_end);
      }
    }
    double e0 = 0.0;
    double e1 = 0.0;
    int n = 0;
    if (!fitLineLmeds(pts, e0, e1, n)) {
      return false;
    }
    t_tip = e0;
    return true;
  };
  double ta = 0.0;
  double tb = 0.0;
  // Jaw A lies on the -normal side of its inner edge (depth grows towards -s), jaw B on the +.
  if (!jawTip(a0, a1, 1.0, median(mins_a), median(ws_a), ta) ||
      !jawTip(b0, b1, -1.0, median(mins_b), median(ws_b), tb)) {
    return makeError(ErrorCode::NotSupported,
                     std::string(who) + ": the jaw ends are not inside the ROI");
  }
  // Mirror-image jaws end level across the axis: a speck or sphere touching one jaw's end can only
  // lengthen its dark silhouette, so when the two ends disagree the shorter one is both ends.
  if (params.level_tips_tolerance_px > 0.0 && std::abs(ta - tb) > params.level_tips_tolerance_px) {
    ta = tb = std::min(ta, tb);
  }
  auto toImage = [&](double t, double s, double& u, double& v) {
    u = roi.x + cu + t * du + s * nu;
    v = roi.y + cv0 + t * dv + s * nv;
  };
  GripperCentre out;
  toImage(ta, a0 + a1 * ta, out.tip1_u_px, out.tip1_v_px);
  toImage(tb, b0 + b1 * tb, out.tip2_u_px, out.tip2_v_px);
  out.u_px = 0.5 * (out.tip1_u_px + out.tip2_u_px);
  out.v_px = 0.5 * (out.tip1_v_px + out.tip2_v_px);
  const double tm = 0.5 * (ta + tb);
  out.opening_px = (b0 + b1 * tm) - (a0 + a1 * tm);
  out.edge_points = na + nb;
  out.axis_angle_rad = std::remainder(params.axis_angle_rad + std::atan(0.5 * (a1 + b1)), 2 * M_PI);
  return out;
}

}  // namespace umanip::vision
