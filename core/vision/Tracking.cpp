// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/Tracking.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

#include <Eigen/Dense>

#include "core/vision/ImageChecks.h"

namespace umanip::vision {

ImageMotion ImageMotion::fromScale(double px_per_um) {
  ImageMotion m;
  m.J_px_per_um(0, 0) = px_per_um;
  m.J_px_per_um(1, 1) = px_per_um;
  return m;
}

ImageMotion ImageMotion::fromJacobian(const Eigen::Matrix<double, 2, 3>& J_px_per_um) {
  ImageMotion m;
  m.J_px_per_um = J_px_per_um;
  return m;
}

std::string_view trackStateName(TrackState s) noexcept {
  switch (s) {
    case TrackState::Tracking:
      return "tracking";
    case TrackState::Coasting:
      return "coasting";
    case TrackState::Lost:
      return "lost";
  }
  return "unknown";
}

// ---- PointKalman
// ---------------------------------------------------------------------------------

PointKalman::PointKalman(const Eigen::Vector2d& z_px, const KalmanConfig& cfg) : m_cfg(cfg) {
  m_x << z_px.x(), z_px.y(), 0.0, 0.0;
  m_P.setZero();
  const double r2 = cfg.meas_sigma_px * cfg.meas_sigma_px;
  const double v2 = cfg.init_vel_sigma_px_s * cfg.init_vel_sigma_px_s;
  m_P.diagonal() << r2, r2, v2, v2;
}

void PointKalman::predict(double dt_s, const Eigen::Vector2d& control_px_s) {
  if (!(dt_s > 0.0) || !std::isfinite(dt_s)) {
    return;
  }
  Eigen::Matrix4d A = Eigen::Matrix4d::Identity();
  A(0, 2) = dt_s;
  A(1, 3) = dt_s;
  m_x = A * m_x;
  m_x.head<2>() += dt_s * control_px_s;  // B u: the commanded motion
  // Discrete white-acceleration noise.
  const double q = m_cfg.accel_sigma_px_s2 * m_cfg.accel_sigma_px_s2;
  const double dt2 = dt_s * dt_s;
  Eigen::Matrix4d Q = Eigen::Matrix4d::Zero();
  for (int i = 0; i < 2; ++i) {
    Q(i, i) = q * dt2 * dt2 / 4.0;
    Q(i, i + 2) = Q(i + 2, i) = q * dt2 * dt_s / 2.0;
    Q(i + 2, i + 2) = q * dt2;
  }
  m_P = A * m_P * A.transpose() + Q;
}

void PointKalman::update(const Eigen::Vector2d& z_px) {
  const double r2 = m_cfg.meas_sigma_px * m_cfg.meas_sigma_px;
  // H = [I 0]
  const Eigen::Matrix2d S = m_P.topLeftCorner<2, 2>() + r2 * Eigen::Matrix2d::Identity();
  const Eigen::Matrix<double, 4, 2> K = m_P.leftCols<2>() * S.inverse();
  m_x += K * (z_px - m_x.head<2>());
  Eigen::Matrix4d IKH = Eigen::Matrix4d::Identity();
  IKH.leftCols<2>() -= K;
  // Joseph form keeps P symmetric positive.
  m_P = IKH * m_P * IKH.transpose() + K * (r2 * Eigen::Matrix2d::Identity()) * K.transpose();
}

void PointKalman::rescale(const Eigen::Vector2d& centre_px, double ratio, double ratio_sigma) {
  if (!(ratio > 0.0) || !std::isfinite(ratio) || !std::isfinite(ratio_sigma)) {
    return;
  }
  const Eigen::Vector2d rel = m_x.head<2>() - centre_px;
  m_x.head<2>() = centre_px + ratio * rel;
  m_x.tail<2>() *= ratio;
  m_P *= ratio * ratio;
  const double s2 = ratio_sigma * ratio_sigma * rel.squaredNorm();
  m_P(0, 0) += s2;
  m_P(1, 1) += s2;
}

double PointKalman::positionSigmaPx() const {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> es(m_P.topLeftCorner<2, 2>());
  return std::sqrt(std::max(0.0, es.eigenvalues()(1)));
}

// ---- SphereTracker
// -------------------------------------------------------------------------------

namespace {

cv::Rect squareAround(const Eigen::Vector2d& c, double half, const cv::Size& size) {
  const int h = static_cast<int>(std::ceil(half));
  const int x = static_cast<int>(std::lround(c.x())) - h;
  const int y = static_cast<int>(std::lround(c.y())) - h;
  return clipRoi(size, cv::Rect(x, y, 2 * h + 1, 2 * h + 1));
}

}  // namespace

SphereTracker::SphereTracker(SphereDetectorParams detector, TrackerConfig config)
    : m_det(detector), m_cfg(std::move(config)) {}

void SphereTracker::reset() {
  m_internal.clear();
  m_tracks.clear();
  m_next_id = 1;
  m_frame = 0;
  m_background = 0.0;
}

const TrackedSphere* SphereTracker::find(int id) const noexcept {
  for (const auto& t : m_tracks) {
    if (t.id == id) {
      return &t;
    }
  }
  return nullptr;
}

Status SphereTracker::fullFrame(const cv::Mat& image, bool only_lost) {
  ++m_full_scans;
  SphereDetectorParams p = m_det;
  p.background_level = m_det.background_level;
  auto det = detectSpheres(image, p);
  if (!det) {
    return det.error();
  }
  m_background = det->background_level;
  std::vector<bool> used(det->spheres.size(), false);
  // Detections already owned by a live track are not candidates.
  for (std::size_t j = 0; j < det->spheres.size(); ++j) {
    const Sphere& s = det->spheres[j];
    for (const auto& t : m_internal) {
      if (t.pub.state != TrackState::Lost && t.pub.detected &&
          std::hypot(t.pub.u_px - s.u_px, t.pub.v_px - s.v_px) < std::max(2.0, s.radius_px)) {
        used[j] = true;
      }
    }
  }
  // Lost (and, when only_lost is false, all) tracks take their nearest free detection, greedily
  // by distance.
  struct Cand {
    double d;
    std::size_t track;
    std::size_t det;
  };
  std::vector<Cand> cands;
  for (std::size_t i = 0; i < m_internal.size(); ++i) {
    Track& t = m_internal[i];
    if (only_lost && t.pub.state != TrackState::Lost) {
      continue;
    }
    if (t.pub.detected) {
      continue;
    }
    const Eigen::Vector2d pred = t.kf.positionPx();
    const double gate = 2.0 * t.pub.radius_px + 3.0 * t.kf.positionSigmaPx() + 2.0;
    for (std::size_t j = 0; j < det->spheres.size(); ++j) {
      if (used[j]) {
        continue;
      }
      const double d = std::hypot(det->spheres[j].u_px - pred.x(), det->spheres[j].v_px - pred.y());
      if (d < gate) {
        cands.push_back({d, i, j});
      }
    }
  }
  std::sort(cands.begin(), cands.end(), [](const Cand& a, const Cand& b) { return a.d < b.d; });
  std::vector<bool> track_done(m_internal.size(), false);
  for (const auto& c : cands) {
    if (track_done[c.track] || used[c.det]) {
      continue;
    }
    Track& t = m_internal[c.track];
    const Sphere& s = det->spheres[c.det];
    // Re-acquired: the old velocity estimate is what lost it; restart the filter here.
    t.kf = PointKalman({s.u_px, s.v_px}, m_cfg.kalman);
    t.pub.measured = s;
    t.pub.radius_px = s.radius_px;
    t.pub.detected = true;
    t.pub.state = TrackState::Tracking;
    t.pub.missed_frames = 0;
    t.pub.roi = cv::Rect(0, 0, image.cols, image.rows);
    t.lost_frames = 0;
    track_done[c.track] = true;
    used[c.det] = true;
  }
  if (m_cfg.add_new_tracks) {
    for (std::size_t j = 0; j < det->spheres.size(); ++j) {
      if (used[j]) {
        continue;
      }
      const Sphere& s = det->spheres[j];
      // Not a new sphere if a coasting track is predicted on it.
      bool near_live = false;
      for (const auto& t : m_internal) {
        if (t.pub.state != TrackState::Lost &&
            (t.kf.positionPx() - Eigen::Vector2d(s.u_px, s.v_px)).norm() < s.radius_px) {
          near_live = true;
        }
      }
      if (near_live) {
        continue;
      }
      Track t;
      t.kf = PointKalman({s.u_px, s.v_px}, m_cfg.kalman);
      t.pub.id = m_next_id++;
      t.pub.measured = s;
      t.pub.radius_px = s.radius_px;
      t.pub.detected = true;
      t.pub.state = TrackState::Tracking;
      t.pub.roi = cv::Rect(0, 0, image.cols, image.rows);
      m_internal.push_back(t);
    }
  }
  return {};
}

void SphereTracker::publish() {
  m_tracks.clear();
  for (auto& t : m_internal) {
    const Eigen::Vector2d p = t.kf.positionPx();
    t.pub.u_px = p.x();
    t.pub.v_px = p.y();
    t.pub.residual_velocity_px_s = t.kf.residualVelocityPxS();
    m_tracks.push_back(t.pub);
  }
}

Expected<std::vector<TrackedSphere>> SphereTracker::step(const cv::Mat& image, double dt_s,
                                                         const Eigen::Vector3d& stage_v_um_s) {
  m_full_scans = 0;
  ++m_frame;
  if (Status s = checkMono8(image, "SphereTracker"); !s) {
    return s;
  }
  if (!std::isfinite(dt_s) || dt_s < 0.0 || !stage_v_um_s.allFinite()) {
    return makeError(ErrorCode::InvalidArgument,
                     "SphereTracker: dt_s=" + std::to_string(dt_s) +
                         " or the stage velocity is not finite and >= 0");
  }
  const Eigen::Vector2d control = m_cfg.motion.imageVelocityPxS(stage_v_um_s);
  bool any_live = false;
  for (auto& t : m_internal) {
    t.kf.predict(dt_s, control);
    t.pub.detected = false;
    any_live = any_live || t.pub.state != TrackState::Lost;
  }
  if (!any_live) {
    if (Status s = fullFrame(image, false); !s) {
      publish();
      return s;
    }
  } else {
    SphereDetectorParams p = m_det;
    p.background_level = m_background;
    bool any_lost = false;
    for (auto& t : m_internal) {
      if (t.pub.state == TrackState::Lost) {
        ++t.lost_frames;
        any_lost = true;
        continue;
      }
      // The background under this sphere where it was last measured (the frame's level is too
      // bright for the vignetted edges: the ROI's threshold would join the sphere to its border).
      p.background_level =
          t.pub.measured.background_level > 0.0 ? t.pub.measured.background_level : m_background;
      const Eigen::Vector2d pred = t.kf.positionPx();
      const double sigma = t.kf.positionSigmaPx();
      const double half = 1.2 * t.pub.radius_px + m_cfg.roi_margin_px + 3.0 * sigma;
      t.pub.roi = squareAround(pred, half, image.size());
      bool found = false;
      if (t.pub.roi.width >= 2 * t.pub.radius_px + 4 &&
          t.pub.roi.height >= 2 * t.pub.radius_px + 4) {
        auto det = detectSpheres(image, p, t.pub.roi);
        if (!det && det.error().code() == ErrorCode::InvalidArgument &&
            det.error().message().find("saturated") != std::string::npos) {
          return det.error();  // the whole frame is unusable, not just this ROI
        }
        if (det) {
          const double gate = std::max(0.5 * t.pub.radius_px, 3.0 * sigma + 1.0);
          double best = std::numeric_limits<double>::infinity();
          const Sphere* hit = nullptr;
          for (const auto& s : det->spheres) {
            const double d = std::hypot(s.u_px - pred.x(), s.v_px - pred.y());
            if (d < gate && d < best) {
              best = d;
              hit = &s;
            }
          }
          if (hit) {
            t.kf.update({hit->u_px, hit->v_px});
            t.pub.measured = *hit;
            t.pub.radius_px = hit->radius_px;
            found = true;
          }
        }
      }
      if (found) {
        t.pub.detected = true;
        t.pub.state = TrackState::Tracking;
        t.pub.missed_frames = 0;
      } else {
        ++t.pub.missed_frames;
        t.pub.state =
            t.pub.missed_frames > m_cfg.max_missed_frames ? TrackState::Lost : TrackState::Coasting;
        any_lost = any_lost || t.pub.state == TrackState::Lost;
      }
    }
    const bool periodic = m_cfg.reacquire_every_frames > 0 &&
                          m_frame % static_cast<std::uint64_t>(m_cfg.reacquire_every_frames) == 0;
    if (any_lost || periodic) {
      if (Status s = fullFrame(image, true); !s) {
        publish();
        return s;
      }
    }
  }
  m_internal.erase(std::remove_if(m_internal.begin(), m_internal.end(),
                                  [&](const Track& t) {
                                    return t.pub.state == TrackState::Lost &&
                                           t.lost_frames > m_cfg.max_lost_frames;
                                  }),
                   m_internal.end());
  publish();
  return m_tracks;
}

// ---- FeatureTracker
// ------------------------------------------------------------------------------

FeatureTracker::FeatureTracker(std::string name, FeatureDetector detect, TrackerConfig config,
                               int roi_half_px)
    : m_detect(std::move(detect)), m_cfg(std::move(config)), m_roi_half(roi_half_px) {
  m_pub.name = std::move(name);
}

void FeatureTracker::reset() {
  m_initialised = false;
  std::string name = std::move(m_pub.name);
  m_pub = TrackedFeature();
  m_pub.name = std::move(name);
}

void FeatureTracker::rescale(const Eigen::Vector2d& centre_px, double ratio, double ratio_sigma) {
  if (!m_initialised || m_pub.state == TrackState::Lost || !(ratio > 0.0) ||
      !std::isfinite(ratio)) {
    return;
  }
  m_kf.rescale(centre_px, ratio, ratio_sigma);
  m_pub.u_px = m_kf.positionPx().x();
  m_pub.v_px = m_kf.positionPx().y();
}

Expected<TrackedFeature> FeatureTracker::step(const cv::Mat& image, double dt_s,
                                              const Eigen::Vector3d& stage_v_um_s) {
  if (Status s = checkMono8(image, "FeatureTracker " + m_pub.name); !s) {
    return s;
  }
  if (!std::isfinite(dt_s) || dt_s < 0.0 || !stage_v_um_s.allFinite()) {
    return makeError(ErrorCode::InvalidArgument,
                     "FeatureTracker " + m_pub.name + ": dt_s or the stage velocity is invalid");
  }
  m_pub.detected = false;
  Expected<Eigen::Vector2d> z = Status(ErrorCode::NotSupported, "not searched");
  if (m_initialised && m_pub.state != TrackState::Lost) {
    m_kf.predict(dt_s, m_cfg.motion.imageVelocityPxS(stage_v_um_s));
    const double half = m_roi_half + 3.0 * m_kf.positionSigmaPx();
    m_pub.roi = squareAround(m_kf.positionPx(), half, image.size());
    if (m_pub.roi.width >= 8 && m_pub.roi.height >= 8) {
      z = m_detect(image, m_pub.roi);
    }
  }
  if (!z && (!m_initialised || m_pub.state == TrackState::Lost)) {
    m_pub.roi = cv::Rect(0, 0, image.cols, image.rows);
    z = m_detect(image, cv::Rect());
    if (z) {
      m_kf = PointKalman(*z, m_cfg.kalman);
      m_initialised = true;
      m_pub.state = TrackState::Tracking;
      m_pub.missed_frames = 0;
      m_pub.measured_px = *z;
      m_pub.detected = true;
      m_pub.last_error = Status();
      m_pub.u_px = z->x();
      m_pub.v_px = z->y();
      return m_pub;
    }
  } else if (z) {
    m_kf.update(*z);
  }
  if (z) {
    m_pub.state = TrackState::Tracking;
    m_pub.missed_frames = 0;
    m_pub.measured_px = *z;
    m_pub.detected = true;
    m_pub.last_error = Status();
  } else {
    m_pub.last_error = z.error();
    if (m_initialised && m_pub.state != TrackState::Lost) {
      ++m_pub.missed_frames;
      m_pub.state =
          m_pub.missed_frames > m_cfg.max_missed_frames ? TrackState::Lost : TrackState::Coasting;
    }
  }
  if (m_initialised) {
    m_pub.u_px = m_kf.positionPx().x();
    m_pub.v_px = m_kf.positionPx().y();
  }
  return m_pub;
}

}  // namespace umanip::vision
