// SPDX-License-Identifier: GPL-3.0-or-later
// Deformation of a membrane from the images (thesis 5.2.3: "the deformation and velocity of the
// contact point are calculated by the Lucas-Kanade optical flow estimation method with subpixel
// accuracy"). Two sets of points are tracked by pyramidal Lucas-Kanade from the frame where
// contact began:
//   - the contact set: the point just behind the contact point and the corners on the indenter
//     there (its rigid tip, which the membrane follows while they touch);
//   - the body set: corners of the embryo's own texture (the yolk) far from the contact, whose
//     motion is that of the whole body (a holding gripper that gives way, a drifting dish).
// The deformation is the contact set's displacement less the body's, along the image direction
// of the push. Encoders alone see the contact set's motion only, so a body that moves (thesis
// 5.2: "the holding gripper may be penetrated into the embryo") reads as deformation; the images
// see it.
//
// Each frame is tracked against the reference frame (not the previous one), with the previous
// estimate as the starting flow, so errors do not accumulate over a run of thousands of frames.
// A point is kept while its forward-backward error (tracked back to the reference) stays below
// fb_max_px; each set's displacement is the median of its points (robust to a point that slips
// onto the dent's moving edge). The lamp's light varies (flicker: 1 % on the simulated bench over
// 7 s): each frame is scaled by the ratio of the reference's grey to its own over the body's
// disc where the reference is flat (the mean of the middle half of the pixels' ratios) before it is
// tracked, since a gain change of 1 % on the yolk's faint texture and the illumination's slope
// moves its Lucas-Kanade points by up to a pixel (the deformation read 2 um short at 40 um on the
// bench without this). Free functions and a small value class; any thread.
#pragma once

#include <vector>

#include <opencv2/core/mat.hpp>
#include <opencv2/core/types.hpp>

#include "devices/api/Status.h"

namespace umanip::vision {

struct ContactFlowOptions {
  int window_px = 13;             ///< LK window on the probe (odd): its end, not the chorion
  int body_window_px = 31;        ///< LK window in the body: the yolk's texture is coarse
  int pyramid_levels = 3;         ///< handles displacements of about window * 2^levels
  double fb_max_px = 0.5;         ///< forward-backward error above which a point is dropped
  int contact_points = 12;        ///< corners sought on the indenter
  double contact_radius_px = 14;  ///< the disc behind the contact point they are sought in
  double contact_seed_px = 10;    ///< the set's first point: this far behind the contact point
  int body_points = 40;           ///< corners sought in the body
  /// Body disc radius about the centre, as a fraction of the contact-centre distance: the yolk,
  /// whose granules give texture, not the clear perivitelline fluid between it and the chorion.
  double body_fraction = 0.55;
  double body_exclusion = 0.3;  ///< no body point within this fraction of that distance of
                                ///< the contact point (the dent moves there)
  int min_contact_points = 1;   ///< fewer left: tracking lost
  int min_body_points = 4;
};

struct ContactFlowStep {
  cv::Point2d contact_px;       ///< the contact set's median displacement since the reference
  cv::Point2d body_px;          ///< the body set's
  double deformation_px = 0.0;  ///< (contact - body) along the push direction
  int contact_points = 0;       ///< points still tracked
  int body_points = 0;
};

class ContactFlow {
 public:
  explicit ContactFlow(ContactFlowOptions options = {}) : m_opt(options) {}

  /// Picks the points on the reference frame (Mono8 or Mono16). contact_px: the contact point;
  /// centre_px: the body's centre (the embryo's); push_dir: the image direction of the push (the
  /// indenter moves along it, toward the centre). Refuses a bad image, points outside it, a
  /// contact at the centre, or too few trackable corners (named).
  Status start(const cv::Mat& reference, cv::Point2d contact_px, cv::Point2d centre_px,
               cv::Point2d push_dir);
  /// Tracks a later frame of the same camera against the reference.
  Expected<ContactFlowStep> track(const cv::Mat& frame);

  bool started() const noexcept { return !m_ref.empty(); }
  /// Where the points are now (for an overlay): the contact set, then the body set.
  const std::vector<cv::Point2f>& contactPoints() const noexcept { return m_contact_now; }
  const std::vector<cv::Point2f>& bodyPoints() const noexcept { return m_body_now; }

 private:
  Expected<cv::Mat> toMono8(const cv::Mat& image) const;

  ContactFlowOptions m_opt;
  double m_scale = 1.0;  ///< Mono16 to Mono8, fixed at the reference frame
  cv::Mat m_ref;
  cv::Mat m_body_mask;           ///< the body set's disc, where flat: the light's reference
  double m_ref_body_mean = 0.0;  ///< the reference frame's mean grey there
  std::vector<cv::Mat> m_ref_pyr;
  cv::Point2d m_dir;
  std::vector<cv::Point2f> m_contact_ref, m_contact_now;
  std::vector<cv::Point2f> m_body_ref, m_body_now;
};

}  // namespace umanip::vision
