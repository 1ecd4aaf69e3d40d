// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/Gripper.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>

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

double median(std::vector<double> v) {
  if (v.empty()) {
    return 0.0;
  }
  std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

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
      // Half-level crossings: from A's darkest sample forward, from B's darkest backward.
      const double la = 0.5 * (bg + a.min);
      const double lb = 0.5 * (bg + b.min);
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
    const double level = 0.5 * (bg + jaw_min);
    const double d_first = 2.0 * params.smoothing_sigma_px + 2.0;
    const double d_last = std::max(d_first + 2.0, std::min(0.6 * jaw_w, d_first + 12.0));
    std::vector<std::pair<double, double>> pts;  // (depth, t)
    for (double depth = d_first; depth <= d_last; depth += 1.0) {
      double prev = 0.0;
      bool have_prev = false;
      for (double t = t_start; t <= reach; t += 0.25) {
        const double s = c0 + c1 * t - side * depth;
        double val = 0.0;
        if (!at(t, s, val)) {
          break;  // left the ROI inside the jaw: no end here
        }
        if (have_prev && prev < level && val >= level) {
          pts.emplace_back(depth, t - 0.25 + 0.25 * (level - prev) / (val - prev));
          break;
        }
        prev = val;
        have_prev = true;
      }
    }
    double e0 = 0.0;
    double e1 = 0.0;
    int n = 0;
    if (!fitEdge(pts, e0, e1, n)) {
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
  return out;
}

}  // namespace umanip::vision
