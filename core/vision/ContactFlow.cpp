// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/ContactFlow.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <string>

#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "core/common/Statistics.h"
#include "core/vision/ImageChecks.h"

namespace umanip::vision {

namespace {

bool inside(const cv::Mat& img, cv::Point2d p) {
  return std::isfinite(p.x) && std::isfinite(p.y) && p.x >= 0 && p.y >= 0 && p.x < img.cols &&
         p.y < img.rows;
}

/// Corners of `img` inside `mask`, best first.
std::vector<cv::Point2f> corners(const cv::Mat& img, const cv::Mat& mask, int count,
                                 double min_distance) {
  std::vector<cv::Point2f> pts;
  if (count <= 0 || cv::countNonZero(mask) == 0) {
    return pts;
  }
  // On a smoothed copy: the sensor's noise makes corners of its own in a flat region (the
  // perivitelline fluid), which nothing moves.
  cv::Mat smooth;
  cv::GaussianBlur(img, smooth, cv::Size(0, 0), 1.5);
  cv::goodFeaturesToTrack(smooth, pts, count, 0.05, min_distance, mask, 7);
  if (!pts.empty()) {
    cv::cornerSubPix(img, pts, cv::Size(3, 3), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::EPS | cv::TermCriteria::COUNT, 20, 0.01));
  }
  return pts;
}

}  // namespace

Expected<cv::Mat> ContactFlow::toMono8(const cv::Mat& image) const {
  if (image.empty()) {
    return makeError(ErrorCode::InvalidArgument, "contact flow: empty image");
  }
  if (image.type() == CV_8UC1) {
    return image;
  }
  if (image.type() == CV_16UC1) {
    cv::Mat out;
    image.convertTo(out, CV_8U, m_scale);
    return out;
  }
  return makeError(ErrorCode::InvalidArgument, "contact flow: image of type " +
                                                   std::to_string(image.type()) +
                                                   " (Mono8 or Mono16 expected)");
}

Status ContactFlow::start(const cv::Mat& reference, cv::Point2d contact_px, cv::Point2d centre_px,
                          cv::Point2d push_dir) {
  m_ref.release();
  m_contact_ref.clear();
  m_body_ref.clear();
  if (reference.type() == CV_16UC1) {
    double hi = 0;
    cv::minMaxLoc(reference, nullptr, &hi);
    m_scale = hi > 0 ? 250.0 / hi : 1.0;  // headroom for a brighter later frame
  } else {
    m_scale = 1.0;
  }
  auto img = toMono8(reference);
  if (!img) {
    return img.error();
  }
  if (Status s = checkMono8(*img, "contact flow"); !s) {
    return s;
  }
  if (!inside(*img, contact_px) || !inside(*img, centre_px)) {
    return makeError(ErrorCode::OutOfRange,
                     "contact flow: the contact point or the body's centre "
                     "is outside the " +
                         std::to_string(img->cols) + " x " + std::to_string(img->rows) + " image");
  }
  const double n = std::hypot(push_dir.x, push_dir.y);
  const double dist = std::hypot(centre_px.x - contact_px.x, centre_px.y - contact_px.y);
  if (!(n > 1e-9) || !(dist > 4 * m_opt.contact_radius_px)) {
    return makeError(ErrorCode::InvalidArgument,
                     "contact flow: no push direction, or the contact point is within " +
                         std::to_string(4 * m_opt.contact_radius_px) +
                         " px of the body's centre (the body would have no texture apart from "
                         "the dent)");
  }
  m_dir = push_dir / n;

  // Contact set: the indenter just behind the contact point (it comes from -dir).
  cv::Mat cmask = cv::Mat::zeros(img->size(), CV_8U);
  const cv::Point2d behind = contact_px - m_dir * m_opt.contact_radius_px;
  cv::circle(cmask, cv::Point(cvRound(behind.x), cvRound(behind.y)),
             static_cast<int>(std::lround(m_opt.contact_radius_px)), cv::Scalar(255), cv::FILLED);
  // The point just behind the contact itself leads the set: a tapered tip is one corner (its
  // apex) between two straight edges, which a window of window_px holds together.
  m_contact_ref = {cv::Point2f(static_cast<float>(contact_px.x - m_opt.contact_seed_px * m_dir.x),
                               static_cast<float>(contact_px.y - m_opt.contact_seed_px * m_dir.y))};
  for (const cv::Point2f& q : corners(*img, cmask, m_opt.contact_points, 3.0)) {
    if (std::hypot(q.x - m_contact_ref[0].x, q.y - m_contact_ref[0].y) > 3.0) {
      m_contact_ref.push_back(q);
    }
  }
  // Body set: a disc about the centre, away from the contact.
  cv::Mat bmask = cv::Mat::zeros(img->size(), CV_8U);
  cv::circle(bmask, cv::Point(cvRound(centre_px.x), cvRound(centre_px.y)),
             static_cast<int>(std::lround(m_opt.body_fraction * dist)), cv::Scalar(255),
             cv::FILLED);
  cv::circle(bmask, cv::Point(cvRound(contact_px.x), cvRound(contact_px.y)),
             static_cast<int>(std::lround(m_opt.body_exclusion * dist)), cv::Scalar(0), cv::FILLED);
  m_body_ref = corners(*img, bmask, m_opt.body_points, 8.0);
  if (static_cast<int>(m_contact_ref.size()) < m_opt.min_contact_points ||
      static_cast<int>(m_body_ref.size()) < m_opt.min_body_points) {
    const auto c = m_contact_ref.size(), b = m_body_ref.size();
    m_contact_ref.clear();
    m_body_ref.clear();
    return makeError(ErrorCode::InvalidState,
                     "contact flow: too few corners to track (" + std::to_string(c) +
                         " on the indenter, at least " + std::to_string(m_opt.min_contact_points) +
                         "; " + std::to_string(b) + " in the body, at least " +
                         std::to_string(m_opt.min_body_points) + ")");
  }
  m_ref = *img;
  // The light's reference: the body's disc where the reference is nearly flat (under 1.5 grey
  // levels a pixel), where a texture that moves (a body giving way) leaves the ratio alone.
  {
    cv::Mat gx, gy, mag;
    cv::Sobel(*img, gx, CV_32F, 1, 0, 3, 1.0 / 8.0);
    cv::Sobel(*img, gy, CV_32F, 0, 1, 3, 1.0 / 8.0);
    cv::magnitude(gx, gy, mag);
    m_body_mask = bmask & (mag < 1.5);
  }
  m_ref_pyr.clear();
  const int w = std::max(m_opt.window_px, m_opt.body_window_px);
  cv::buildOpticalFlowPyramid(m_ref, m_ref_pyr, cv::Size(w, w), m_opt.pyramid_levels);
  m_contact_now = m_contact_ref;
  m_body_now = m_body_ref;
  return Status{};
}

Expected<ContactFlowStep> ContactFlow::track(const cv::Mat& frame) {
  if (m_ref.empty()) {
    return makeError(ErrorCode::InvalidState, "contact flow: track() before start()");
  }
  auto img = toMono8(frame);
  if (!img) {
    return img.error();
  }
  if (img->size() != m_ref.size()) {
    return makeError(ErrorCode::InvalidArgument, "contact flow: the frame's size changed");
  }
  // The light's change since the reference (see the header): the pixels' ratios
  // over the body's disc (every third row and column), which a body that moves (a gripper that
  // gives way) changes only where its faint texture's edges pass.
  std::vector<double> ratios;
  for (int y = 0; y < m_ref.rows; y += 3) {
    const auto* mk = m_body_mask.ptr<unsigned char>(y);
    const auto* r0 = m_ref.ptr<unsigned char>(y);
    const auto* r1 = img->ptr<unsigned char>(y);
    for (int x = 0; x < m_ref.cols; x += 3) {
      if (mk[x] && r1[x] > 8 && r0[x] > 8) {
        ratios.push_back(static_cast<double>(r0[x]) / r1[x]);
      }
    }
  }
  if (ratios.size() >= 100) {
    // The mean of the middle half (the 8-bit ratios are coarse: a median would snap to them).
    std::sort(ratios.begin(), ratios.end());
    const std::size_t q = ratios.size() / 4;
    const double gain = std::accumulate(ratios.begin() + static_cast<std::ptrdiff_t>(q),
                                        ratios.end() - static_cast<std::ptrdiff_t>(q), 0.0) /
                        static_cast<double>(ratios.size() - 2 * q);
    if (std::isfinite(gain) && gain > 0.5 && gain < 2.0 && std::abs(gain - 1.0) > 1e-4) {
      cv::Mat scaled;  // not in place: the frame's pixels may be the caller's
      img->convertTo(scaled, CV_8U, gain);
      *img = scaled;
    }
  }
  const int wmax = std::max(m_opt.window_px, m_opt.body_window_px);
  std::vector<cv::Mat> pyr;
  cv::buildOpticalFlowPyramid(*img, pyr, cv::Size(wmax, wmax), m_opt.pyramid_levels);
  const cv::TermCriteria term(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 40, 0.003);

  // One set: forward from the reference (starting at the last estimate), back to check.
  auto run = [&](std::vector<cv::Point2f>& ref, std::vector<cv::Point2f>& now,
                 std::vector<double>& dx, std::vector<double>& dy, int window) {
    const cv::Size win(window, window);
    std::vector<cv::Point2f> fwd = now, back = ref;
    std::vector<unsigned char> ok_f, ok_b;
    std::vector<float> err;
    cv::calcOpticalFlowPyrLK(m_ref_pyr, pyr, ref, fwd, ok_f, err, win, m_opt.pyramid_levels, term,
                             cv::OPTFLOW_USE_INITIAL_FLOW);
    cv::calcOpticalFlowPyrLK(pyr, m_ref_pyr, fwd, back, ok_b, err, win, m_opt.pyramid_levels, term,
                             cv::OPTFLOW_USE_INITIAL_FLOW);
    std::vector<cv::Point2f> keep_ref, keep_now;
    for (std::size_t i = 0; i < ref.size(); ++i) {
      const double fb = std::hypot(back[i].x - ref[i].x, back[i].y - ref[i].y);
      if (ok_f[i] && ok_b[i] && fb <= m_opt.fb_max_px && inside(*img, fwd[i])) {
        keep_ref.push_back(ref[i]);
        keep_now.push_back(fwd[i]);
        dx.push_back(fwd[i].x - ref[i].x);
        dy.push_back(fwd[i].y - ref[i].y);
      }
    }
    ref = std::move(keep_ref);
    now = std::move(keep_now);
  };
  std::vector<double> cx, cy, bx, by;
  run(m_contact_ref, m_contact_now, cx, cy, m_opt.window_px);
  run(m_body_ref, m_body_now, bx, by, m_opt.body_window_px);
  if (static_cast<int>(cx.size()) < m_opt.min_contact_points ||
      static_cast<int>(bx.size()) < m_opt.min_body_points) {
    return makeError(ErrorCode::InvalidState, "contact flow: tracking lost (" +
                                                  std::to_string(cx.size()) +
                                                  " indenter points and " +
                                                  std::to_string(bx.size()) + " body points left)");
  }
  ContactFlowStep s;
  s.contact_px = {median(cx), median(cy)};
  s.body_px = {median(bx), median(by)};
  s.deformation_px = (s.contact_px - s.body_px).dot(m_dir);
  s.contact_points = static_cast<int>(cx.size());
  s.body_points = static_cast<int>(bx.size());
  return s;
}

}  // namespace umanip::vision
