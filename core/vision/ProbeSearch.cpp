// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/ProbeSearch.h"

#include <algorithm>
#include <cmath>

#include <opencv2/imgproc.hpp>

#include "core/vision/ImageChecks.h"

namespace umanip::vision {

Expected<ProbeSearch> ProbeSearch::create(const cv::Mat& image, ProbeSearchOptions options) {
  if (Status s = checkMono8(image, "probe search"); !s) {
    return s;
  }
  if (options.directions < 4 || options.directions_per_step < 1 || options.scale < 0 ||
      options.scale > 8 || !(options.refined_tolerance_rad > 0.0)) {
    return makeError(ErrorCode::InvalidArgument,
                     "probe search: directions >= 4, directions_per_step >= 1, scale 0..8 and a "
                     "positive refined_tolerance_rad are needed");
  }
  ProbeSearch s;
  s.m_image = image;
  s.m_opt = options;
  if (s.m_opt.scale == 0) {
    s.m_opt.scale = image.cols > 800 ? 2 : 1;
  }
  if (s.m_opt.scale > 1) {
    cv::resize(image, s.m_small, cv::Size(), 1.0 / s.m_opt.scale, 1.0 / s.m_opt.scale,
               cv::INTER_AREA);
  } else {
    s.m_small = image;
  }
  return s;
}

double ProbeSearch::fractionDone() const noexcept {
  return m_done ? 1.0 : static_cast<double>(m_next) / (m_opt.directions + 1);
}

bool ProbeSearch::step() {
  if (m_done) {
    return true;
  }
  // The scan: each direction with a tolerance of half the spacing, so the directions cover the
  // turn. Widths scale with the reduced image.
  const double spacing = 2.0 * M_PI / m_opt.directions;
  for (int k = 0; k < m_opt.directions_per_step && m_next < m_opt.directions; ++k, ++m_next) {
    ProbeTopParams p = m_opt.detector;
    p.axis_angle_rad = -M_PI + m_next * spacing;
    p.angle_tolerance_rad = 0.5 * spacing;
    p.min_width_px = std::max(2.0, m_opt.detector.min_width_px / m_opt.scale);
    p.max_width_px = std::max(p.min_width_px + 1.0, m_opt.detector.max_width_px / m_opt.scale);
    auto tip = detectProbeTipTop(m_small, p);
    if (tip && tip->edge_points > m_best_points) {
      m_best_points = tip->edge_points;
      m_best_angle_rad = tip->axis_angle_rad;
    }
  }
  if (m_next >= m_opt.directions) {
    finish();
  }
  return m_done;
}

void ProbeSearch::finish() {
  m_done = true;
  if (!m_best_angle_rad) {
    m_result = makeError(ErrorCode::NotSupported,
                         "probe search: no probe (no two long parallel edges) in the image");
    return;
  }
  // Refine on the full image around the scan's direction, then decide which end is the tip: of
  // the two directions along the edges, the one whose tip has the dark probe behind it and the
  // bright background ahead of it.
  cv::Mat gray;
  m_image.convertTo(gray, CV_64F);
  auto at = [&gray](double u, double v) {
    const int x = std::clamp(static_cast<int>(std::lround(u)), 0, gray.cols - 1);
    const int y = std::clamp(static_cast<int>(std::lround(v)), 0, gray.rows - 1);
    return gray.at<double>(y, x);
  };
  const double spacing = 2.0 * M_PI / m_opt.directions;
  double best_contrast = -1e300;
  std::optional<ProbeFound> found;
  for (double flip : {0.0, M_PI}) {
    ProbeTopParams p = m_opt.detector;
    p.axis_angle_rad = std::remainder(*m_best_angle_rad + flip, 2 * M_PI);
    p.angle_tolerance_rad = std::max(m_opt.refined_tolerance_rad, 0.5 * spacing);
    auto tip = detectProbeTipTop(m_image, p);
    if (!tip) {
      continue;
    }
    const double du = std::cos(tip->axis_angle_rad), dv = std::sin(tip->axis_angle_rad);
    const double reach = std::max(4.0, 0.5 * tip->width_px);
    const double contrast = at(tip->u_px + reach * du, tip->v_px + reach * dv) -
                            at(tip->u_px - reach * du, tip->v_px - reach * dv);
    if (contrast > best_contrast) {
      best_contrast = contrast;
      ProbeFound f;
      f.params = p;
      f.params.axis_angle_rad = tip->axis_angle_rad;
      f.params.angle_tolerance_rad = m_opt.refined_tolerance_rad;
      f.tip = *tip;
      found = f;
    }
  }
  if (!found || best_contrast <= 0.0) {
    m_result = makeError(ErrorCode::NotSupported,
                         "probe search: parallel edges but no end with the probe behind it (the "
                         "probe's tip is not in the image)");
    return;
  }
  // The tip again with the final tolerance, so the result is what the tracker will measure.
  if (auto tip = detectProbeTipTop(m_image, found->params)) {
    found->tip = *tip;
  }
  m_result = *found;
}

}  // namespace umanip::vision
