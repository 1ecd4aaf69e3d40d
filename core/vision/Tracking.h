// SPDX-License-Identifier: GPL-3.0-or-later
// Real-time tracking (thesis 3.1.2): one Kalman filter per image feature, its prediction placing
// the region of interest where the feature is detected in the next frame; full-frame
// re-acquisition when a feature is lost; identities kept across frames.
//
// Model, per feature, state x = (u, v, du, dv) in px and px/s:
//   u_k = u_{k-1} + dt (du_{k-1} + b_k),   du_k = du_{k-1} + w,
// where b_k = J * v_stage is the COMMANDED stage velocity (um/s) mapped to px/s by an image
// Jacobian J (2x3, px per um; see ImageMotion), the control input B u of (3.2). du is the
// unmodelled residual velocity (a random walk driven by white acceleration noise), so a wrong
// Jacobian or an uncommanded drift is learnt instead of lost.
//
// Thread: a tracker is used by one thread (the engine thread); it is not synchronised. The free
// detectors it calls are reentrant.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core/mat.hpp>

#include "core/vision/Spheres.h"
#include "devices/api/Status.h"

namespace umanip::vision {

/// Maps a stage velocity (x, y, z in um/s) to an image velocity (px/s).
struct ImageMotion {
  Eigen::Matrix<double, 2, 3> J_px_per_um = Eigen::Matrix<double, 2, 3>::Zero();

  /// u = s x, v = s y (an aligned top camera): s = M / pixel_um.
  static ImageMotion fromScale(double px_per_um);
  static ImageMotion fromJacobian(const Eigen::Matrix<double, 2, 3>& J_px_per_um);
  Eigen::Vector2d imageVelocityPxS(const Eigen::Vector3d& stage_v_um_s) const {
    return J_px_per_um * stage_v_um_s;
  }
};

struct KalmanConfig {
  double accel_sigma_px_s2 = 400.0;  ///< white acceleration noise driving the residual velocity
  double meas_sigma_px = 0.15;       ///< detection noise
  double init_vel_sigma_px_s = 50.0;
};

/// Constant-velocity Kalman filter of one image point with a velocity control input.
class PointKalman {
 public:
  PointKalman() = default;
  PointKalman(const Eigen::Vector2d& z_px, const KalmanConfig& cfg);

  /// Time update over dt_s with the commanded image velocity (px/s).
  void predict(double dt_s, const Eigen::Vector2d& control_px_s);
  /// Measurement update with a detected position.
  void update(const Eigen::Vector2d& z_px);
  /// The image magnified by ratio about centre_px (a zoom): position, velocity and their
  /// uncertainty scale with it; ratio_sigma (the ratio's own uncertainty) adds its effect on the
  /// position, ratio_sigma |x - centre|, to the position's variance.
  void rescale(const Eigen::Vector2d& centre_px, double ratio, double ratio_sigma = 0.0);

  Eigen::Vector2d positionPx() const { return m_x.head<2>(); }
  /// Residual velocity (px/s), on top of the commanded one.
  Eigen::Vector2d residualVelocityPxS() const { return m_x.tail<2>(); }
  /// 1-sigma position uncertainty (px), the larger axis.
  double positionSigmaPx() const;
  const Eigen::Matrix4d& covariance() const { return m_P; }

 private:
  KalmanConfig m_cfg;
  Eigen::Vector4d m_x = Eigen::Vector4d::Zero();
  Eigen::Matrix4d m_P = Eigen::Matrix4d::Identity();
};

struct TrackerConfig {
  KalmanConfig kalman;
  ImageMotion motion;              ///< commanded stage velocity -> px/s (zero: no control input)
  double roi_margin_px = 6.0;      ///< ROI half-size = feature half-size + margin + 3 sigma
  int max_missed_frames = 3;       ///< misses in a row before a track is lost
  int max_lost_frames = 30;        ///< a lost track is dropped after this many frames
  bool add_new_tracks = true;      ///< spheres: re-acquisition may start new identities
  int reacquire_every_frames = 0;  ///< >0: also scan the full frame periodically for new spheres
};

enum class TrackState : std::uint8_t { Tracking, Coasting, Lost };
std::string_view trackStateName(TrackState s) noexcept;

struct TrackedSphere {
  int id = 0;
  TrackState state = TrackState::Tracking;
  Sphere measured;    ///< last detection (valid when state == Tracking this frame)
  double u_px = 0.0;  ///< filtered position
  double v_px = 0.0;
  double radius_px = 0.0;
  Eigen::Vector2d residual_velocity_px_s = Eigen::Vector2d::Zero();
  cv::Rect roi;  ///< where it was searched this frame
  int missed_frames = 0;
  bool detected = false;  ///< detected in this frame
};

/// Tracks all single spheres of one camera that move with one stage (the sample stage).
/// The engine calls step() once per tick with the newest frame of that camera.
class SphereTracker {
 public:
  SphereTracker(SphereDetectorParams detector, TrackerConfig config);

  /// One frame: predict every track over dt_s with the commanded stage velocity, detect each
  /// in its ROI, re-acquire lost ones on the full frame. The first call (and every call with no
  /// live track) detects on the full frame. Errors are the detector's (bad image): the tracks are
  /// then left predicted but unmeasured.
  Expected<std::vector<TrackedSphere>> step(const cv::Mat& image, double dt_s,
                                            const Eigen::Vector3d& stage_v_um_s);

  const std::vector<TrackedSphere>& tracks() const noexcept { return m_tracks; }
  /// A new stage-to-image motion model (a Jacobian installed or re-calibrated); the tracks stay.
  void setMotion(const ImageMotion& motion) { m_cfg.motion = motion; }
  /// New detector parameters (the expected radius after a new Jacobian); the tracks stay.
  void setDetector(const SphereDetectorParams& detector) { m_det = detector; }
  /// The track with this id, or nullptr (dropped or never existed).
  const TrackedSphere* find(int id) const noexcept;
  void reset();
  /// Full-frame detections made by the last step() (0 or 1), for diagnostics and benchmarks.
  int fullFrameScans() const noexcept { return m_full_scans; }

 private:
  struct Track {
    TrackedSphere pub;
    PointKalman kf;
    int lost_frames = 0;
  };
  Status fullFrame(const cv::Mat& image, bool only_lost);
  void publish();

  SphereDetectorParams m_det;
  TrackerConfig m_cfg;
  std::vector<Track> m_internal;
  std::vector<TrackedSphere> m_tracks;
  int m_next_id = 1;
  std::uint64_t m_frame = 0;
  int m_full_scans = 0;
  double m_background = 0.0;
};

/// A single feature (probe tip, gripper centre) found by a detector in a ROI.
/// detect(image, roi) returns the feature's position (px); an empty ROI means the whole frame.
using FeatureDetector = std::function<Expected<Eigen::Vector2d>(const cv::Mat&, const cv::Rect&)>;

struct TrackedFeature {
  std::string name;
  TrackState state = TrackState::Lost;
  double u_px = 0.0;  ///< filtered position
  double v_px = 0.0;
  Eigen::Vector2d measured_px = Eigen::Vector2d::Zero();  ///< last detection
  bool detected = false;                                  ///< detected in this frame
  cv::Rect roi;
  int missed_frames = 0;
  Status last_error;  ///< why the last detection failed (Ok when detected)
};

/// Tracks one end-effector feature moving with one stage (probe tip, gripper opening).
class FeatureTracker {
 public:
  /// roi_half_px: half-size of the search region around the prediction (the feature's extent
  /// plus motion margin; the tracker adds 3 sigma of the prediction).
  FeatureTracker(std::string name, FeatureDetector detect, TrackerConfig config, int roi_half_px);

  /// One frame (see SphereTracker::step). When lost, the detector runs on the full frame.
  /// Returns the feature state even when not detected; errors only for a bad image.
  Expected<TrackedFeature> step(const cv::Mat& image, double dt_s,
                                const Eigen::Vector3d& stage_v_um_s);
  const TrackedFeature& feature() const noexcept { return m_pub; }
  void reset();
  /// A new stage-to-image motion model (a Jacobian installed or re-calibrated); the track stays.
  void setMotion(const ImageMotion& motion) { m_cfg.motion = motion; }
  /// A new search-region half size (the feature's extent changed: a zoom, a gripper opening).
  void setRoiHalf(int roi_half_px) { m_roi_half = roi_half_px; }
  int roiHalf() const noexcept { return m_roi_half; }
  /// The image was magnified by ratio about centre_px since the last step (the zoom turned): the
  /// prediction follows (PointKalman::rescale); a lost track is not touched (it is searched on the
  /// full frame anyway). Ignores a ratio that is not finite and > 0.
  void rescale(const Eigen::Vector2d& centre_px, double ratio, double ratio_sigma = 0.0);

 private:
  FeatureDetector m_detect;
  TrackerConfig m_cfg;
  int m_roi_half;
  PointKalman m_kf;
  bool m_initialised = false;
  TrackedFeature m_pub;
};

}  // namespace umanip::vision
