// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/perception/SphereMap.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>

#include "core/perception/PipelineSupport.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

Status badField(const std::string& field, double value, const std::string& want) {
  return makeError(ErrorCode::InvalidArgument,
                   "sphere map: " + field + "=" + formatNumber(value) + ": expected " + want);
}

/// The x-y block of a Jacobian (the sample stage's rotation, a third column, moves the spheres
/// about the rotation centre, which no constant image velocity describes; the Kalman filter's
/// residual velocity learns it).
Eigen::Matrix<double, 2, 3> xyColumns(const ImageJacobian& j) {
  Eigen::Matrix<double, 2, 3> j3 = Eigen::Matrix<double, 2, 3>::Zero();
  for (Eigen::Index c = 0; c < std::min<Eigen::Index>(2, j.cols()); ++c) {
    j3.col(c) = j.col(c);
  }
  return j3;
}

/// The config as the tracker uses it: no motion until a Jacobian comes, the expected radius of the
/// config, the periodic rescan.
SphereMapConfig prepared(SphereMapConfig c) {
  c.tracker.reacquire_every_frames = c.rescan_frames;
  c.tracker.motion = vision::ImageMotion{};
  c.detector.expected_radius_px = c.radius_px;
  return c;
}

}  // namespace

Status checkSphereMapConfig(const SphereMapConfig& c) {
  if (c.camera.empty() || c.stage.empty()) {
    return makeError(ErrorCode::InvalidArgument, "sphere map: camera='" + c.camera + "', stage='" +
                                                     c.stage + "': both are needed");
  }
  if (!(c.diameter_um >= 0.0) || !std::isfinite(c.diameter_um)) {
    return badField("diameter_um", c.diameter_um, ">= 0 um (0: unknown)");
  }
  if (!(c.radius_px >= 0.0) || !std::isfinite(c.radius_px)) {
    return badField("radius_px", c.radius_px, ">= 0 px (0: unknown)");
  }
  if (c.rescan_frames < 0) {
    return badField("rescan_frames", c.rescan_frames, ">= 0 (0: never)");
  }
  if (!(c.rescan_s >= 0.0) || !std::isfinite(c.rescan_s)) {
    return badField("rescan_s", c.rescan_s, ">= 0 s");
  }
  return {};
}

Expected<std::unique_ptr<SphereMap>> SphereMap::create(SphereMapConfig config) {
  if (Status s = checkSphereMapConfig(config); !s) {
    return s;
  }
  return std::make_unique<SphereMap>(std::move(config));
}

SphereMap::SphereMap(SphereMapConfig config)
    : m_config(prepared(std::move(config))),
      m_tracker(m_config.detector, m_config.tracker),
      m_expected_radius_px(m_config.radius_px) {}

void SphereMap::updateModel(const PerceptionInput& in) {
  const ImageJacobian* j = perception_detail::jacobianFor(in, m_config.camera, m_config.stage);
  if (perception_detail::sameJacobian(m_j, j)) {
    return;
  }
  m_j = j ? std::optional<ImageJacobian>(*j) : std::nullopt;
  double r = m_config.radius_px;
  vision::ImageMotion motion;
  if (m_j && m_j->cols() >= 2) {
    motion = vision::ImageMotion::fromJacobian(xyColumns(*m_j));
    if (m_config.diameter_um > 0.0) {
      const double px_per_um = std::sqrt(std::abs(m_j->leftCols<2>().determinant()));
      r = 0.5 * m_config.diameter_um * px_per_um;
    }
  }
  m_tracker.setMotion(motion);
  if (r != m_expected_radius_px) {
    m_expected_radius_px = r;
    m_config.detector.expected_radius_px = r;
    m_tracker.setDetector(m_config.detector);
  }
}

void SphereMap::perceive(const PerceptionInput& in, PerceptionOutput& out) {
  updateModel(in);
  const FramePtr frame = perception_detail::newFrame(in, m_config.camera);
  bool stepped = false;
  if (frame) {
    bool any_live = false;
    for (const auto& t : m_tracker.tracks()) {
      any_live = any_live || t.state != vision::TrackState::Lost;
    }
    // With nothing tracked the tracker scans the full frame: at most every rescan_s.
    if (any_live || !m_next_empty_scan || in.now >= *m_next_empty_scan) {
      const Timestamp tf = frame->timestamp;
      const double dt = m_last_frame_t ? std::max(0.0, toSeconds(tf - *m_last_frame_t)) : 0.0;
      Eigen::Vector3d v =
          perception_detail::frameToFrameVelocity(in, m_config.stage, m_last_frame_t, tf);
      m_last_frame_t = tf;
      m_frame_t_s = toSeconds(tf);
      v.z() = 0.0;  // the rotation (see xyColumns)
      auto tracks = m_tracker.step(frame->image, dt, v);
      m_full_scans += m_tracker.fullFrameScans();
      stepped = true;
      if (!tracks) {
        if (tracks.error().message() != m_last_error) {
          m_last_error = tracks.error().message();
          out.events.emplace_back("sphere_map_error", m_config.camera + ": " + m_last_error);
        }
      } else {
        m_last_error.clear();
      }
      bool live_now = false;
      for (const auto& t : m_tracker.tracks()) {
        live_now = live_now || t.state != vision::TrackState::Lost;
      }
      if (!live_now) {
        m_next_empty_scan = in.now + fromSeconds(m_config.rescan_s);
      }
    }
  }
  for (const auto& t : m_tracker.tracks()) {
    FeatureState f;
    f.name = m_config.feature_prefix + std::to_string(t.id);
    f.camera = m_config.camera;
    f.position = {t.u_px, t.v_px};
    f.valid = t.state != vision::TrackState::Lost;
    f.frame_t_s = m_frame_t_s;
    f.detected = stepped && t.detected;  // a detection belongs to the tick of its frame
    if (f.detected) {
      f.measured = {t.measured.u_px, t.measured.v_px};
    }
    out.features[f.name] = f;
    if (f.valid) {
      out.overlays.push_back({Overlay::Shape::Circle,
                              m_config.camera,
                              {f.position},
                              t.radius_px,
                              1.0,
                              t.state == vision::TrackState::Tracking ? Rgba{0, 200, 255, 255}
                                                                      : Rgba{0, 120, 160, 255},
                              "sphere"});
    }
  }
}

SphereMapView SphereMap::map() const {
  SphereMapView v;
  v.camera = m_config.camera;
  v.frame_t_s = m_frame_t_s;
  v.expected_radius_px = m_expected_radius_px;
  for (const auto& t : m_tracker.tracks()) {
    v.spheres.push_back({t.id, t.u_px, t.v_px, t.radius_px, t.state, t.detected});
  }
  return v;
}

}  // namespace umanip
