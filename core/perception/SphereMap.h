// SPDX-License-Identifier: GPL-3.0-or-later
// The sphere map of one top camera (thesis 3.1.1-3.1.2): every single sphere in view, tracked with
// its identity by vision::SphereTracker, whose Kalman prediction moves with the sample stage (the
// spheres lie on the sample): the stage's commanded x-y velocity through the engine's Jacobian of
// (camera, sample stage) when it holds one. The detector's expected radius, which rejects dust of
// sphere size, comes from the spheres' diameter (config, um) and that Jacobian (px per um =
// sqrt |det| of its x-y block); without a Jacobian from a radius in px given in the config; with
// neither, the detector's accepted range.
// Each tick: one ROI detection per live track (the full frame only when a track is lost, every
// rescan_frames frames for spheres that came into view, and, while nothing is tracked, every
// rescan_s), so the map stays cheap at the engine's rate.
// Publishes "sphere/<id>" features and a circle overlay per sphere in view. Engine thread only.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "core/perception/Perception.h"
#include "core/vision/Tracking.h"

namespace umanip {

struct SphereMapConfig {
  std::string camera = "fine";
  std::string stage = "sample";  ///< the stage the spheres move with
  /// The spheres' diameter (um; the sample's datasheet); 0: unknown.
  double diameter_um = 0.0;
  /// The expected radius (px) while no Jacobian of (camera, stage) is held; 0: unknown.
  double radius_px = 0.0;
  vision::SphereDetectorParams detector;  ///< expected_radius_px is set by the map
  vision::TrackerConfig tracker;          ///< motion is set by the map
  /// A full-frame scan for spheres that came into view (pushed in, uncovered) every this many
  /// frames while tracking (the tracker's reacquire_every_frames).
  int rescan_frames = 30;
  /// While nothing is tracked, the full frame is searched this often (s), not every frame.
  double rescan_s = 1.0;
  std::string feature_prefix = "sphere/";
};

/// Checks a sphere-map config: InvalidArgument naming the field and value.
Status checkSphereMapConfig(const SphereMapConfig& c);

/// One sphere of the map.
struct MappedSphere {
  int id = 0;
  double u_px = 0.0;  ///< filtered position
  double v_px = 0.0;
  double radius_px = 0.0;
  vision::TrackState state = vision::TrackState::Lost;
  bool detected = false;  ///< detected in the last frame
};

struct SphereMapView {
  std::string camera;
  double frame_t_s = 0.0;             ///< mid-exposure time of the last frame processed
  double expected_radius_px = 0.0;    ///< what the detector expects now (0: its accepted range)
  std::vector<MappedSphere> spheres;  ///< every track the tracker holds, lost ones included
};

class SphereMap final : public Perception {
 public:
  /// The config is checked first (checkSphereMapConfig); use create() for an error value.
  static Expected<std::unique_ptr<SphereMap>> create(SphereMapConfig config);
  explicit SphereMap(SphereMapConfig config);

  void perceive(const PerceptionInput& in, PerceptionOutput& out) override;

  /// The current map (engine thread; tasks read it through the session).
  SphereMapView map() const;
  /// The expected radius (px) now: from the diameter and the Jacobian, else the config's radius_px,
  /// else 0 (the detector's range).
  double expectedRadiusPx() const noexcept { return m_expected_radius_px; }
  /// Full-frame scans made so far (diagnostics, tests of the cost).
  int fullFrameScans() const noexcept { return m_full_scans; }
  const SphereMapConfig& config() const noexcept { return m_config; }

 private:
  void updateModel(const PerceptionInput& in);

  SphereMapConfig m_config;
  vision::SphereTracker m_tracker;
  std::optional<ImageJacobian> m_j;
  double m_expected_radius_px = 0.0;
  std::optional<Timestamp> m_last_frame_t;
  std::optional<Timestamp> m_next_empty_scan;
  double m_frame_t_s = 0.0;
  int m_full_scans = 0;
  std::string m_last_error;
};

}  // namespace umanip
