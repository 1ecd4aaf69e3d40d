// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/GripperSearch.h"

#include <algorithm>
#include <cmath>
#include <string>

#include <Eigen/Core>
#include <opencv2/imgproc.hpp>

#include "core/vision/ImageChecks.h"
#include "core/vision/Sampling.h"
#include "core/vision/Spheres.h"

namespace umanip::vision {

namespace {

// The refinement stops when the direction moves less than this (rad): well below what the
// inner-edge fits resolve over a jaw's length.
constexpr double kSettledRad = 1e-4;
// Dark: below this fraction of the background (the detector's and the sphere detector's rule).
constexpr double kDarkFraction = 0.9;
// The border test samples the mean of the pixels 1-3 px inside each side (the outermost row can
// carry a sensor's edge artefact; three rows average the noise).
constexpr int kBorderInset = 1;
constexpr int kBorderRows = 3;
// The refined opening's inner edges must be seen over at least this many openings behind the tips
// (the refinement's window reaches refine_roi_openings >= 1 behind them; real jaws fill it, chance
// pairs of spheres, dust or the probe's edges give a few scan lines).
constexpr double kMinEdgeOpenings = 0.5;
// Along the jaws behind the tips, at least this fraction of the samples must be dark (a speck of
// background through a scratch or a sphere's bright lens centre on a jaw may break the run).
constexpr double kJawDarkFraction = 0.9;

/// Step 1: two dark runs at least min_jaw_px long with a bright gap of at least min_gap_px between
/// them, on one side of the image just inside its border (lengths along the border: a jaw crossing
/// it obliquely looks wider, never narrower).
bool jawsCrossBorder(const cv::Mat& img, double dark_level, double min_jaw_px, double min_gap_px) {
  auto side = [&](int n, auto at) {
    int run_start = -1;
    int prev_end = -1;  // end of the last dark run at least a jaw long
    for (int i = 0; i <= n; ++i) {
      double sum = 0.0;
      if (i < n) {
        for (int k = 0; k < kBorderRows; ++k) {
          sum += at(i, kBorderInset + k);
        }
      }
      const bool dark = i < n && sum / kBorderRows < dark_level;
      if (dark && run_start < 0) {
        run_start = i;
      } else if (!dark && run_start >= 0) {
        if (i - run_start >= min_jaw_px) {
          if (prev_end >= 0 && run_start - prev_end >= min_gap_px) {
            return true;
          }
          prev_end = i;
        }
        run_start = -1;
      }
    }
    return false;
  };
  const int W = img.cols;
  const int H = img.rows;
  auto px = [&](int x, int y) { return static_cast<double>(img.at<std::uint8_t>(y, x)); };
  return side(W, [&](int i, int k) { return px(i, k); }) ||
         side(W, [&](int i, int k) { return px(i, H - 1 - k); }) ||
         side(H, [&](int i, int k) { return px(k, i); }) ||
         side(H, [&](int i, int k) { return px(W - 1 - k, i); });
}

/// Step 4: dark along each jaw, from just behind its tip corner to the image border.
bool jawsRunOut(const cv::Mat& img, const GripperCentre& c, double dark_level, double depth_px) {
  const Eigen::Vector2d a(std::cos(c.axis_angle_rad), std::sin(c.axis_angle_rad));
  const Eigen::Vector2d n(-a.y(), a.x());
  for (int jaw = 0; jaw < 2; ++jaw) {
    // Jaw 1 lies on the -normal side of its inner edge, jaw 2 on the + side (Gripper.h).
    const Eigen::Vector2d corner = jaw == 0 ? Eigen::Vector2d(c.tip1_u_px, c.tip1_v_px)
                                            : Eigen::Vector2d(c.tip2_u_px, c.tip2_v_px);
    const Eigen::Vector2d start = corner + (jaw == 0 ? -depth_px : depth_px) * n - depth_px * a;
    int samples = 0;
    int dark = 0;
    for (double t = 0.0;; t += 1.0) {
      const Eigen::Vector2d p = start - t * a;
      double v = 0.0;
      if (!detail::sampleBilinear(img, p.x(), p.y(), v)) {
        break;
      }
      ++samples;
      dark += v < dark_level ? 1 : 0;
    }
    if (samples == 0 || dark < kJawDarkFraction * samples) {
      return false;
    }
  }
  return true;
}

}  // namespace

Expected<GripperSearch> GripperSearch::create(const cv::Mat& image, GripperSearchOptions options) {
  if (Status s = checkMono8(image, "gripper search"); !s) {
    return s;
  }
  auto bad = [](const std::string& field, double value, const std::string& want) {
    return makeError(ErrorCode::InvalidArgument, "gripper search: " + field + "=" +
                                                     std::to_string(value) + ": expected " + want);
  };
  if (options.directions < 4) {
    return bad("directions", options.directions, ">= 4");
  }
  if (options.directions_per_step < 1) {
    return bad("directions_per_step", options.directions_per_step, ">= 1");
  }
  if (options.scale < 0 || options.scale > 8) {
    return bad("scale", options.scale, "0..8");
  }
  if (options.refine_iterations < 1) {
    return bad("refine_iterations", options.refine_iterations, ">= 1");
  }
  const GripperTopParams& d = options.detector;
  if (!(d.min_opening_px > 0.0)) {
    return bad("detector.min_opening_px", d.min_opening_px, "> 0");
  }
  if (!(d.max_opening_px > d.min_opening_px)) {
    return bad("detector.max_opening_px", d.max_opening_px, "> detector.min_opening_px");
  }
  if (!(d.min_jaw_width_px > 0.0)) {
    return bad("detector.min_jaw_width_px", d.min_jaw_width_px, "> 0");
  }
  if (!(options.refine_roi_openings >= 1.0) || !std::isfinite(options.refine_roi_openings)) {
    return bad("refine_roi_openings", options.refine_roi_openings, ">= 1");
  }
  auto bg = backgroundLevel(image);
  if (!bg) {
    return bg.error().withContext("gripper search");
  }
  GripperSearch s;
  s.m_image = image;
  s.m_opt = options;
  s.m_background = *bg;
  if (s.m_opt.scale == 0) {
    s.m_opt.scale =
        std::clamp(static_cast<int>(std::floor(d.min_jaw_width_px / kMinScanJawPx)), 1, 4);
    // Jaws that may be too narrow for a reduced scan: first the cheap scan at half size (a quarter
    // of the cost: it sees the jaws of twice kMinScanJawPx and more), the full size only if that
    // finds nothing.
    s.m_fallback_full_size = s.m_opt.scale == 1 && image.cols >= 400;
    if (s.m_fallback_full_size) {
      s.m_opt.scale = 2;
    }
  }
  if (!jawsCrossBorder(image, kDarkFraction * *bg, d.min_jaw_width_px, d.min_opening_px)) {
    s.m_done = true;
    s.m_result = makeError(ErrorCode::NotSupported,
                           "gripper search: no gripper (no two jaws cross the image border)");
    return s;
  }
  s.reduce();
  return s;
}

void GripperSearch::reduce() {
  if (m_opt.scale > 1) {
    cv::resize(m_image, m_small, cv::Size(), 1.0 / m_opt.scale, 1.0 / m_opt.scale, cv::INTER_AREA);
  } else {
    m_small = m_image;
  }
}

double GripperSearch::fractionDone() const noexcept {
  const int passes = m_fallback_full_size ? 2 : 1;
  return m_done ? 1.0
                : static_cast<double>(m_pass * m_opt.directions + m_next) /
                      (passes * m_opt.directions + 1);
}

bool GripperSearch::step() {
  if (m_done) {
    return true;
  }
  if (m_refining) {
    refineStep();
    return m_done;
  }
  // The scan: lengths in the reduced image's pixels.
  const double spacing = 2.0 * M_PI / m_opt.directions;
  const double k = 1.0 / m_opt.scale;
  for (int n = 0; n < m_opt.directions_per_step && m_next < m_opt.directions; ++n, ++m_next) {
    GripperTopParams p = m_opt.detector;
    p.axis_angle_rad = -M_PI + m_next * spacing;
    p.min_opening_px = m_opt.detector.min_opening_px * k;
    p.max_opening_px = m_opt.detector.max_opening_px * k;
    p.min_jaw_width_px = m_opt.detector.min_jaw_width_px * k;
    p.level_tips_tolerance_px = m_opt.detector.level_tips_tolerance_px * k;
    auto c = detectGripperCentreTop(m_small, p);
    if (c && c->edge_points > m_best_points) {
      m_best_points = c->edge_points;
      m_best = *c;
    }
  }
  if (m_next >= m_opt.directions) {
    if (!m_best && m_fallback_full_size && m_pass == 0) {
      m_pass = 1;
      m_next = 0;
      m_opt.scale = 1;
      reduce();
      return false;
    }
    startRefinement();
  }
  return m_done;
}

void GripperSearch::startRefinement() {
  if (!m_best) {
    m_done = true;
    m_refining = false;
    m_result = makeError(ErrorCode::NotSupported,
                         "gripper search: no gripper (no two jaws with an opening between them) in "
                         "the image");
    return;
  }
  // On the full image, in a window around the scan's opening.
  const double k = m_opt.scale;
  const int half = static_cast<int>(std::ceil(m_opt.refine_roi_openings * k * m_best->opening_px));
  const int cu = static_cast<int>(std::lround(k * m_best->u_px));
  const int cv0 = static_cast<int>(std::lround(k * m_best->v_px));
  m_refine_roi = cv::Rect(cu - half, cv0 - half, 2 * half + 1, 2 * half + 1) &
                 cv::Rect(0, 0, m_image.cols, m_image.rows);
  m_refine_params = m_opt.detector;
  m_refine_params.axis_angle_rad = m_best->axis_angle_rad;
  m_refine_it = 0;
  m_refining = true;
}

void GripperSearch::refineStep() {
  // The fitted inner edges give the direction, which is used again until it settles.
  auto c = detectGripperCentreTop(m_image, m_refine_params, m_refine_roi);
  ++m_refine_it;
  bool settled = !c;
  if (c) {
    m_found = GripperFound{m_refine_params, *c};
    const double change =
        std::abs(std::remainder(c->axis_angle_rad - m_refine_params.axis_angle_rad, 2 * M_PI));
    m_refine_params.axis_angle_rad = c->axis_angle_rad;
    settled = change < kSettledRad;
  }
  if (settled || m_refine_it >= m_opt.refine_iterations) {
    finish();
  }
}

Expected<GripperFound> GripperSearch::verdict() const {
  const std::string near =
      " near (" + std::to_string(m_refine_roi.x + m_refine_roi.width / 2) + ", " +
      std::to_string(m_refine_roi.y + m_refine_roi.height / 2) + ") px, " +
      std::to_string(static_cast<int>(std::lround(m_best->axis_angle_rad * 180.0 / M_PI))) + " deg";
  if (!m_found) {
    return makeError(ErrorCode::NotSupported,
                     "gripper search: an opening in the reduced image but none at full "
                     "resolution" +
                         near);
  }
  if (0.5 * m_found->centre.edge_points < kMinEdgeOpenings * m_found->centre.opening_px) {
    return makeError(ErrorCode::NotSupported, "gripper search: an opening" + near +
                                                  ", but its edges are only " +
                                                  std::to_string(m_found->centre.edge_points / 2) +
                                                  " px long (not a pair of jaws)");
  }
  const double depth = std::max(2.0, 0.5 * m_opt.detector.min_jaw_width_px);
  if (!jawsRunOut(m_image, m_found->centre, kDarkFraction * m_background, depth)) {
    return makeError(ErrorCode::NotSupported,
                     "gripper search: an opening" + near +
                         ", but its jaws do not run out of the image (spheres or dust)");
  }
  return *m_found;
}

void GripperSearch::finish() {
  m_refining = false;
  Expected<GripperFound> v = verdict();
  if (!v && m_fallback_full_size && m_pass == 0) {
    // The half-size scan's best was something else: the full-size scan, from the start.
    m_pass = 1;
    m_next = 0;
    m_best.reset();
    m_best_points = 0;
    m_found.reset();
    m_opt.scale = 1;
    reduce();
    return;
  }
  m_done = true;
  m_result = std::move(v);
}

}  // namespace umanip::vision
