// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/ProbeSideSearch.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <opencv2/imgproc.hpp>

#include "core/vision/ImageChecks.h"
#include "core/vision/Sampling.h"
#include "core/vision/Spheres.h"

namespace umanip::vision {

namespace {

constexpr double kRayStepPx = 0.25;
constexpr double kRayHalfAngleRad = 80.0 * M_PI / 180.0;  // rays within this of the axis
constexpr int kRays = 161;
// Crossings within this of the farthest one along the axis make the tip (the extreme of a contour
// blurred by about a pixel is a flat arc; one ray's crossing alone carries its noise).
constexpr double kApexBandPx = 0.5;
// A candidate whose end, across the axis, is wider than this many bar widths plus the slack
// (blur) ends in a blob: a sphere or a speck touching it.
constexpr double kEndBlobFactor = 2.0;
constexpr double kEndBlobSlackPx = 4.0;
// The flattened view's tool replaces the plain view's when it is this much thinner (another tool).
constexpr double kThinnerFactor = 0.7;

struct Candidate {
  SideProbe probe;
  Eigen::Vector2d end = Eigen::Vector2d::Zero();    ///< farthest component pixel along the axis
  Eigen::Vector2d start = Eigen::Vector2d::Zero();  ///< darkest pixel near the end: inside the bar
  double bar_min = 0.0;
};

}  // namespace

std::string_view imageBorderName(ImageBorder b) noexcept {
  switch (b) {
    case ImageBorder::Any:
      return "any";
    case ImageBorder::Left:
      return "left";
    case ImageBorder::Right:
      return "right";
    case ImageBorder::Top:
      return "top";
    case ImageBorder::Bottom:
      return "bottom";
  }
  return "unknown";
}

namespace {

// The search on a smoothed image whose background level is bg. `spanning` counts the dark
// components across the whole view (the slide), for the caller's second try.
struct SearchCounts {
  int spanning = 0;
};

Expected<SideProbe> searchIn(const cv::Mat& sm, double bg, const ProbeSideSearchOptions& o,
                             const char* who, SearchCounts& counts) {
  const cv::Mat dark = sm < static_cast<float>(o.threshold_fraction * bg);
  cv::Mat labels;
  cv::Mat stats;
  cv::Mat centroids;
  const int n = cv::connectedComponentsWithStats(dark, labels, stats, centroids, 8, CV_32S);
  const int W = sm.cols;
  const int H = sm.rows;

  int& spanning = counts.spanning;
  int inside = 0, short_or_thick = 0, other_border = 0, end_blob = 0;
  std::vector<Candidate> cands;
  for (int c = 1; c < n; ++c) {
    const int x = stats.at<int>(c, cv::CC_STAT_LEFT);
    const int y = stats.at<int>(c, cv::CC_STAT_TOP);
    const int w = stats.at<int>(c, cv::CC_STAT_WIDTH);
    const int h = stats.at<int>(c, cv::CC_STAT_HEIGHT);
    const int area = stats.at<int>(c, cv::CC_STAT_AREA);
    if (std::max(w, h) < o.min_length_px) {
      ++short_or_thick;
      continue;
    }
    const bool left = x == 0;
    const bool right = x + w == W;
    const bool top = y == 0;
    const bool bottom = y + h == H;
    if ((left && right) || (top && bottom)) {
      ++spanning;  // the slide, or something else across the whole view
      continue;
    }
    if (!left && !right && !top && !bottom) {
      ++inside;  // a sphere, dust: not a tool entering the view
      continue;
    }
    // Second moments, and the entry: the mean of the component's pixels on the image border.
    Eigen::Vector2d sum = Eigen::Vector2d::Zero();
    Eigen::Matrix2d sxx = Eigen::Matrix2d::Zero();
    Eigen::Vector2d entry = Eigen::Vector2d::Zero();
    int n_entry = 0;
    for (int yy = y; yy < y + h; ++yy) {
      const int* row = labels.ptr<int>(yy);
      for (int xx = x; xx < x + w; ++xx) {
        if (row[xx] != c) {
          continue;
        }
        const Eigen::Vector2d p(xx, yy);
        sum += p;
        sxx += p * p.transpose();
        if (xx == 0 || yy == 0 || xx == W - 1 || yy == H - 1) {
          entry += p;
          ++n_entry;
        }
      }
    }
    const Eigen::Vector2d mean = sum / area;
    const Eigen::Matrix2d cov = sxx / area - mean * mean.transpose();
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> es(cov);
    Eigen::Vector2d d = es.eigenvectors().col(1);
    entry /= std::max(1, n_entry);
    if (d.dot(mean - entry) < 0.0) {
      d = -d;
    }
    double pmin = std::numeric_limits<double>::infinity();
    double pmax = -pmin;
    Eigen::Vector2d end = mean;
    for (int yy = y; yy < y + h; ++yy) {
      const int* row = labels.ptr<int>(yy);
      for (int xx = x; xx < x + w; ++xx) {
        if (row[xx] != c) {
          continue;
        }
        const double t = d.dot(Eigen::Vector2d(xx, yy) - entry);
        pmin = std::min(pmin, t);
        if (t > pmax) {
          pmax = t;
          end = Eigen::Vector2d(xx, yy);
        }
      }
    }
    const double length = std::max(1.0, pmax - pmin);
    const double width = area / length;
    if (length < o.min_length_px || length < o.min_elongation * width) {
      ++short_or_thick;
      continue;
    }
    Candidate cand;
    cand.end = end;
    cand.probe.axis_angle_rad = std::atan2(d.y(), d.x());
    cand.probe.width_px = width;
    cand.probe.length_px = length;
    // The border it enters from: the one its entry lies on (the nearest, for a corner).
    const double dl = entry.x(), dr = W - 1 - entry.x(), dt = entry.y(), db = H - 1 - entry.y();
    const double m = std::min({dl, dr, dt, db});
    cand.probe.border = m == dl   ? ImageBorder::Left
                        : m == dr ? ImageBorder::Right
                        : m == dt ? ImageBorder::Top
                                  : ImageBorder::Bottom;
    if (o.border != ImageBorder::Any && cand.probe.border != o.border) {
      ++other_border;
      continue;
    }
    // The darkest point of the bar near its end: where the rays start.
    // Across the axis near the end: a bar's end is no wider than the bar (a taper is narrower); a
    // sphere or a speck the end touches makes it a blob there, and the end would be the blob's.
    const double near_px = 3.0 * width + 4.0;
    const Eigen::Vector2d across(-d.y(), d.x());
    double qmin = std::numeric_limits<double>::infinity();
    double qmax = -qmin;
    cand.bar_min = std::numeric_limits<double>::infinity();
    for (int yy = y; yy < y + h; ++yy) {
      const int* row = labels.ptr<int>(yy);
      const float* srow = sm.ptr<float>(yy);
      for (int xx = x; xx < x + w; ++xx) {
        const Eigen::Vector2d p(xx, yy);
        if (row[xx] != c || d.dot(p - entry) < pmax - near_px) {
          continue;
        }
        qmin = std::min(qmin, across.dot(p));
        qmax = std::max(qmax, across.dot(p));
        if (srow[xx] < cand.bar_min) {
          cand.bar_min = srow[xx];
          cand.start = p;
        }
      }
    }
    if (qmax - qmin + 1.0 > kEndBlobFactor * width + kEndBlobSlackPx) {
      ++end_blob;
      continue;
    }
    cands.push_back(cand);
  }
  if (cands.empty()) {
    return makeError(ErrorCode::NotSupported,
                     std::string(who) + ": no probe in the side view (" + std::to_string(n - 1) +
                         " dark components: " + std::to_string(spanning) + " across the view, " +
                         std::to_string(inside) + " not entering from a border, " +
                         std::to_string(short_or_thick) + " too short or too thick, " +
                         std::to_string(end_blob) + " ending in a blob, " +
                         std::to_string(other_border) + " entering from another border than " +
                         std::string(imageBorderName(o.border)) + ")");
  }
  auto best = std::min_element(
      cands.begin(), cands.end(),
      [](const Candidate& a, const Candidate& b) { return a.probe.width_px < b.probe.width_px; });
  Candidate& k = *best;
  // The tip: the extreme along the axis of the half-level contour around the end.
  const Eigen::Vector2d d(std::cos(k.probe.axis_angle_rad), std::sin(k.probe.axis_angle_rad));
  const double level = 0.5 * (bg + k.bar_min);
  const double reach = (k.end - k.start).norm() + 3.0 * k.probe.width_px + 10.0;
  std::vector<Eigen::Vector2d> crossings;
  for (int r = 0; r < kRays; ++r) {
    const double a = k.probe.axis_angle_rad - kRayHalfAngleRad +
                     2.0 * kRayHalfAngleRad * r / static_cast<double>(kRays - 1);
    const Eigen::Vector2d dir(std::cos(a), std::sin(a));
    double prev = 0.0;
    bool have_prev = false;
    for (double s = 0.0; s <= reach; s += kRayStepPx) {
      const Eigen::Vector2d p = k.start + s * dir;
      double val = 0.0;
      if (!detail::sampleBilinearAs<float>(sm, p.x(), p.y(), val)) {
        break;
      }
      if (have_prev && prev < level && val >= level) {
        crossings.push_back(p - dir * (kRayStepPx * (val - level) / (val - prev)));
        break;
      }
      prev = val;
      have_prev = true;
    }
  }
  if (crossings.empty()) {
    return makeError(ErrorCode::NotSupported,
                     std::string(who) + ": the probe's end is not inside the image");
  }
  double far = -std::numeric_limits<double>::infinity();
  for (const auto& p : crossings) {
    far = std::max(far, d.dot(p));
  }
  Eigen::Vector2d tip = Eigen::Vector2d::Zero();
  int m = 0;
  for (const auto& p : crossings) {
    if (d.dot(p) >= far - kApexBandPx) {
      tip += p;
      ++m;
    }
  }
  tip /= m;
  SideProbe out = k.probe;
  out.tip_u_px = tip.x();
  out.tip_v_px = tip.y();
  out.candidates = static_cast<int>(cands.size());
  return out;
}

}  // namespace

cv::Mat flattenBackground(const cv::Mat& image, int kernel_px, double level) {
  if (kernel_px <= 0) {
    return image.clone();
  }
  const int kw = kernel_px | 1;
  cv::Mat closed;
  cv::morphologyEx(image, closed, cv::MORPH_CLOSE,
                   cv::getStructuringElement(cv::MORPH_RECT, cv::Size(kw, kw)), cv::Point(-1, -1),
                   1, cv::BORDER_REPLICATE);
  cv::Mat den;
  cv::max(closed, 1.0, den);
  cv::Mat out;
  cv::divide(image, den, out, level, image.depth());
  return out;
}

Expected<SideProbe> findProbeSide(const cv::Mat& image, const ProbeSideSearchOptions& o) {
  const char* who = "findProbeSide";
  if (Status s = checkMono8(image, who); !s) {
    return s;
  }
  auto bad = [&](const std::string& field, double value, const std::string& want) {
    return makeError(ErrorCode::InvalidArgument, std::string(who) + ": " + field + "=" +
                                                     std::to_string(value) + ": expected " + want);
  };
  if (!(o.threshold_fraction > 0.0 && o.threshold_fraction < 1.0)) {
    return bad("threshold_fraction", o.threshold_fraction, "in (0, 1)");
  }
  if (!(o.smoothing_sigma_px >= 0.0 && o.smoothing_sigma_px <= 10.0)) {
    return bad("smoothing_sigma_px", o.smoothing_sigma_px, "in [0, 10] px");
  }
  if (!(o.min_length_px >= 4.0) || !std::isfinite(o.min_length_px)) {
    return bad("min_length_px", o.min_length_px, ">= 4 px");
  }
  if (!(o.min_elongation >= 1.0) || !std::isfinite(o.min_elongation)) {
    return bad("min_elongation", o.min_elongation, ">= 1");
  }
  if (o.flatten_kernel_px < 0 || o.flatten_kernel_px > 255) {
    return bad("flatten_kernel_px", o.flatten_kernel_px, "in [0, 255] px");
  }
  auto bg_or = backgroundLevel(image);
  if (!bg_or) {
    return bg_or.error().withContext(who);
  }
  const double bg = *bg_or;
  cv::Mat sm;
  image.convertTo(sm, CV_32F);
  if (o.smoothing_sigma_px > 0.0) {
    const int k = detail::kernelSize(o.smoothing_sigma_px);
    cv::GaussianBlur(sm, sm, cv::Size(k, k), o.smoothing_sigma_px, o.smoothing_sigma_px,
                     cv::BORDER_REPLICATE);
  }
  SearchCounts counts;
  auto found = searchIn(sm, bg, o, who, counts);
  if (counts.spanning == 0 || o.flatten_kernel_px <= 0) {
    return found;
  }
  // Something dark across the view joins the probe: the slide's edge-on band, whose blurred ramp
  // the probe's end reaches into when it is low over the slide. Divided by the background closed
  // over a window wider than the probe (the bar and the spheres' rings vanish from the closing;
  // the slide's broad ramp stays), the slide becomes background and the probe stands alone.
  const cv::Mat flat = flattenBackground(sm, o.flatten_kernel_px, bg);
  SearchCounts again;
  auto flattened = searchIn(flat, bg, o, who, again);
  if (!flattened) {
    if (found) {
      return found;
    }
    return makeError(ErrorCode::NotSupported,
                     found.error().message() +
                         "; with the background flattened: " + flattened.error().message());
  }
  // The probe is the thinnest tool: the flattened view's when it shows a thinner one (the probe
  // the slide hid, beside a gripper's jaws), else the plain view's (the same tool, its
  // template without the division's noise).
  if (found && !(flattened->width_px < kThinnerFactor * found->width_px)) {
    return found;
  }
  flattened->background_flattened = true;
  return flattened;
}

}  // namespace umanip::vision
