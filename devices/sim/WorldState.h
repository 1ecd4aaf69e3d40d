// SPDX-License-Identifier: GPL-3.0-or-later
// Internal state of the simulated world, shared by SimWorld.cpp (physics, API), SimRender.cpp
// (optics) and SimDevices.cpp (the device adapters). Not part of the public API; everything here
// is guarded by World::mutex unless said otherwise.
#pragma once

#include <array>
#include <atomic>
#include <cmath>
#include <deque>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <tuple>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "devices/api/Camera.h"
#include "devices/api/ForceSensor.h"
#include "devices/api/Stage.h"
#include "devices/sim/SimWorld.h"

namespace umanip::sim::detail {

/// xoshiro256** seeded by splitmix64: fast, small, identical on every platform.
class Rng {
 public:
  explicit Rng(std::uint64_t seed = 1) { reseed(seed); }
  void reseed(std::uint64_t seed) {
    for (auto& s : m_s) {
      seed += 0x9E3779B97F4A7C15ULL;
      std::uint64_t z = seed;
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
      z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
      s = z ^ (z >> 31);
    }
  }
  std::uint64_t next() {
    const std::uint64_t result = rotl(m_s[1] * 5, 7) * 9;
    const std::uint64_t t = m_s[1] << 17;
    m_s[2] ^= m_s[0];
    m_s[3] ^= m_s[1];
    m_s[1] ^= m_s[2];
    m_s[0] ^= m_s[3];
    m_s[2] ^= t;
    m_s[3] = rotl(m_s[3], 45);
    return result;
  }
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }  ///< [0, 1)
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  double normal() {  ///< Box-Muller, one value per call (deterministic, no cached state)
    double u1 = uniform();
    double u2 = uniform();
    if (u1 < 1e-300) {
      u1 = 1e-300;
    }
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }

 private:
  static std::uint64_t rotl(std::uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  std::array<std::uint64_t, 4> m_s{};
};

/// Mixes a seed with a tag so that each subsystem gets its own stream.
std::uint64_t mixSeed(std::uint64_t seed, std::uint64_t tag);
std::uint64_t hashName(const std::string& s);

struct CameraState {
  // configuration
  std::string name;
  bool top = true;  ///< on the zoom microscope (coarse, fine) or the side microscope
  int width = 0, height = 0;
  double pixel_um = 0;
  double max_fps = 30;
  double mag_per_zoom = 1.2;  ///< top cameras: M = mag_per_zoom * zoom
  double mag_fixed = 1.9;     ///< side camera
  double na_fixed = 0.04;     ///< side camera
  double focus_fixed_um = 0;  ///< side camera: world y in focus
  double kappa1 = 0, alpha_deg = 0, beta_deg = 0, gamma_deg = 0, tx_um = 0, ty_um = 0;
  double exposure_nominal_us = 10000;
  double read_noise_dn = 1.0;
  double e_per_dn = 40.0;  ///< conversion gain: electrons per grey level at 0 dB
  double vignetting = 0.04;
  /// Uneven illumination: the backlight's linear fall-off across the field, as a fraction of the
  /// level from the centre to the right (u) and bottom (v) edge.
  Eigen::Vector2d illumination_tilt = Eigen::Vector2d::Zero();
  double prnu = 0;       ///< fixed-pattern noise: per-pixel gain, relative sd
  double dsnu_dn = 0;    ///< fixed-pattern noise: per-pixel offset, sd in grey levels
  cv::Mat fixed_gain;    ///< per pixel, CV_32F (1 + prnu N(0,1)); made with the background
  cv::Mat fixed_offset;  ///< per pixel, CV_32F (dsnu N(0,1))

  // settings and stream
  double fps = 30;
  double exposure_us = 10000;
  double gain_db = 0;
  bool streaming = false;
  std::int64_t frame_index = 0;  ///< index of the next frame to expose
  Timestamp stream_start{0};
  std::uint64_t sequence = 0;
  struct Pending {
    FramePtr frame;
    Timestamp available;
  };
  std::deque<Pending> pending;  ///< rendered, waiting for their latency to pass
  std::deque<std::pair<std::uint64_t, nlohmann::json>> frame_truth;  ///< last frames' truth

  // faults
  double drop_rate = 0;
  std::optional<Timestamp> disconnect_at;
  bool disconnected = false;
  std::atomic<bool> disconnected_flag{false};  ///< same, readable without the world mutex
  Rng rng;                                     ///< frame drops and per-frame noise seeds

  // mailbox (guarded by mailbox_mutex, not the world mutex: latestFrame from any thread)
  mutable std::mutex mailbox_mutex;
  FramePtr mailbox;
  StreamStats stats;

  // cached background (depends on level and size only)
  cv::Mat background;
  double background_level = -1;
};

enum class AxisMode { Idle, Position, Velocity };

struct AxisState {
  AxisInfo info;
  double pos = 0;      ///< true position (servo output)
  double ref_pos = 0;  ///< trajectory generator
  double ref_vel = 0;
  double ref_acc = 0;     ///< the trajectory generator's acceleration over the last step
  double ref_slope = 0;   ///< dr/dt over the last step (r linear within a step)
  double target = 0;      ///< commanded target (Position) / last target
  double eff_target = 0;  ///< where the servo really settles: target + repeatability error
  double v_cmd = 0;       ///< Velocity mode command
  double move_v = 0;      ///< Position mode cruise speed
  AxisMode mode = AxisMode::Idle;
  bool at_limit = false;
  /// The slide (what carries the tool) behind the motor's play: it follows pos only once pos has
  /// taken up the backlash, so slide stays within pos -+ backlash / 2 (StageState::backlash_um).
  double slide = 0;
  double leadscrew_phase_rad = 0;  ///< of the lead screw's periodic error (seeded per axis)
  double vibration_phase_rad = 0;  ///< of the vibration (seeded per axis)
};

struct StageState {
  std::string name;
  std::vector<AxisState> axes;
  double accel_um_s2 = 10000;
  double servo_lag_s = 0.005;
  double repeatability_um = 0.1;
  double encoder_noise_um = 0.005;
  double encoder_resolution_um = 0.0069;
  double settle_window_um = 0.05;
  double following_error_limit_um = 20;
  Eigen::Vector3d tool_offset_um = Eigen::Vector3d::Zero();  ///< tool = stage xyz + offset
  // The mechanics between the motor's encoder and the tool (SOURCES.md): the encoders read the
  // motor side (AxisState::pos); the tool sits on the slides, seen through these errors.
  double backlash_um = 0;           ///< play between motor and slide (reversal error)
  double leadscrew_error_um = 0;    ///< amplitude of the slide's periodic error
  double leadscrew_pitch_um = 400;  ///< its period: one turn of the lead screw
  Eigen::Vector3d axis_skew_rad = Eigen::Vector3d::Zero();    ///< (y to x, z to x, z to y) angles
  Eigen::Vector3d tool_drift_um_s = Eigen::Vector3d::Zero();  ///< thermal drift of the tool
  double vibration_um = 0;  ///< rms of the tool's vibration per linear axis
  double vibration_hz = 23;
  bool referenced = true;
  bool referencing = false;
  std::vector<double> reference_pos;
  // faults
  std::optional<Timestamp> stall_at, error_at;
  bool stalled = false;
  double stall_time_s = 0;
  std::optional<Status> fault;  ///< raised, waiting for the device to report it
  bool faulted = false;
  Rng rng;
};

struct ForceState {
  std::string name;
  double range_uN = 2000, resolution_uN = 0.4, noise_uN = 0.3, drift_uN_per_s = 0.02;
  double rate_hz = 1000;
  /// The sensor's own error (resources/configs/SOURCES.md): a quadratic nonlinearity, its
  /// deviation at full range as a fraction of the range; and hysteresis, the loop's full width
  /// as a fraction of the range (the reading lags the force, saturating over about the width).
  double nonlinearity_fs = 0.003;
  double hysteresis_fs = 0.002;
  double hysteresis_uN = 0;       ///< the hysteresis state (reading = linear part - state)
  double hysteresis_last_uN = 0;  ///< the true force at the last sample
  Eigen::Vector3d axis = Eigen::Vector3d::UnitX();
  double drift_uN = 0;
  double tare_uN = 0;
  double last_raw_uN = 0;
  double true_force_uN = 0;  ///< along the axis, updated by the physics
  std::int64_t sample_index = 0;
  std::deque<ForceSample> buffer;
  std::size_t capacity = 20000;
  std::uint64_t overflow = 0;
  std::optional<ForceSample> latest;
  bool active = false;  ///< the device is active: samples are produced
  std::optional<Timestamp> saturate_at, freeze_at;
  Rng rng;
};

struct SphereState {
  int id = 0;
  Eigen::Vector2d p = Eigen::Vector2d::Zero();  ///< centre in the sample frame
  double d_um = 70;
};

struct DustState {
  Eigen::Vector2d p = Eigen::Vector2d::Zero();       ///< sample frame
  Eigen::Vector2d v_um_s = Eigen::Vector2d::Zero();  ///< its slow drift on the glass
  double a_um = 5, b_um = 3, angle_rad = 0, transmission = 0.5;
  /// Optional second lobe (irregular specks): offset from p, semi-axes; a2_um = 0 for none.
  Eigen::Vector2d lobe_offset = Eigen::Vector2d::Zero();
  double a2_um = 0, b2_um = 0;
};

struct ProbeGeom {
  double width_um = 40, taper_um = 60, length_um = 12000, thickness_um = 6;
  double azimuth_deg = 200;  ///< direction from the tip back to the holder, in the x-y plane
  double tilt_deg = 20;      ///< holder tilt above the glass
  double contact_radius_um = 3;
  double transmission = 0.06;
};

struct GripperGeom {
  double jaw_width_um = 60, jaw_length_um = 8000, jaw_height_um = 60;
  double azimuth_deg = -10;  ///< direction from the jaw tips back to the holder
  double opening_um = 200;
  double transmission = 0.05;
};

struct ContactParams {
  double stiffness_uN_per_um = 5.0;         ///< probe-sphere contact (with probe compliance)
  double static_force_uN_per_um = 0.03;     ///< static friction+adhesion per um of diameter
  double kinetic_force_uN_per_um = 0.018;   ///< sliding friction per um of diameter
  double probe_friction = 0.3;              ///< probe-sphere Coulomb coefficient
  double glass_stiffness_uN_per_um = 50.0;  ///< probe pressed on the glass
};

struct OpticsParams {
  double wavelength_um = 0.55;
  double na_min = 0.02, na_max = 0.25;  ///< top microscope NA at min and max zoom (linear)
  double background_gray = 235;
  double light_nominal = 0.8;
  double max_blur_px = 60;
  /// Slow flicker of the backlight: light x (1 + flicker sin(2 pi t / period + phase)).
  double flicker_fraction = 0;
  double flicker_period_s = 7;
  double flicker_phase_rad = 0;
  /// Field curvature: the surface in focus sags by this much (um, towards the objective) per mm^2
  /// of object-side distance from the optical axis squared, so focus varies over the field.
  double field_curvature_um_per_mm2 = 0;
};

struct ZoomFocusState {
  double zoom_min = 0.75, zoom_max = 11.25;
  double zoom = 3, zoom_target = 3, zoom_rate_per_s = 1.5;
  double focus_min_um = -2000, focus_max_um = 8000;
  double focus_um = 35, focus_target_um = 35, focus_speed_um_s = 1000;
};

// The membrane's x' and x'' are the time derivatives of its indentation, computed from the state of
// the stages (the servo's first-order lag p' = (r - p) / lag, p'' = (r' - p') / lag, r the
// trajectory generator's position, linear within a step; the lag is integrated exactly) through the
// contact geometry: never finite differences of x over a physics step, which World::advance cuts to
// a nanosecond at frame and sample times.
struct EmbryoState {
  EmbryoSpec spec;
  double held_time_s = 0;
  double penetration_um = 0;
  /// The direction (world x-y, unit) the body gave way in the gripper: from the probe toward the
  /// centre. The body is drawn displaced by penetration_um along it, and stays there (5.2).
  Eigen::Vector2d give_dir = Eigen::Vector2d(1, 0);
  double peak_force_uN = 0;
  double relax_force_uN = 0;   ///< the Maxwell branch's force
  double prev_elastic_um = 0;  ///< its indentation at the last step (the branch integrates dx)
  double peak_x_um = 0;        ///< the largest indentation (the permanent set follows it)
};

struct World {
  mutable std::mutex mutex;
  std::uint64_t seed = 1;
  std::uint64_t render_now_calls = 0;  ///< renderNow's noise differs from call to call
  Timestamp now{0};
  Timestamp advance_target{0};  ///< t of the advanceTo in progress
  double dt_s = 0.001;
  bool noise = true;
  bool tools_visible = true;

  std::map<std::string, CameraState> cameras;
  std::map<std::string, StageState> stages;
  std::map<std::string, ForceState> forces;
  ZoomFocusState zf;
  double light = 0.8;
  OpticsParams optics;
  ContactParams contact;
  ProbeGeom probe;
  GripperGeom gripper;
  std::vector<SphereState> spheres;
  std::vector<DustState> dust;
  std::optional<EmbryoState> embryo;
  std::string glass_kind = "none";
  double glass_pitch_um = 100, glass_feature_um = 50;
  /// The backlight's level now, with the flicker (light x (1 + flicker(t))).
  double lightNow() const;
  Eigen::Vector2d sample_offset_um = Eigen::Vector2d::Zero();  ///< sample origin = stage + this
  ContactTruth contact_now;
  Eigen::Vector2d prev_probe_sample = Eigen::Vector2d::Zero();  ///< tip in the sample frame
  std::vector<char> sliding_prev;                               ///< per sphere: slid last step
  Eigen::Vector3d probe_tip_true = Eigen::Vector3d::Zero();     ///< after glass deflection
  std::vector<float> normal_table;                              ///< N(0,1), size power of two
  /// Blurred radial profiles by (profile id, radius px, sigma px): render cache.
  mutable std::map<std::tuple<int, double, double>, std::vector<float>> profile_cache;

  // ---- helpers (mutex held) ----
  /// Where the stage carries its tool (xyz; the sample stage's x, y and theta): the motor
  /// positions through the mechanics (backlash, lead-screw error, axis skew, thermal drift,
  /// vibration; StageState), which the encoders do not see.
  Eigen::Vector3d stageXyz(const std::string& stage) const;
  Eigen::Vector3d stageXyz(const StageState& s) const;
  Timestamp start_time{0};  ///< when the world was created (the thermal drift starts there)
  /// The time derivatives of stageXyz (true positions): velocity and acceleration, from the servo
  /// lag's state (see EmbryoState).
  std::pair<Eigen::Vector3d, Eigen::Vector3d> stageXyzRates(const std::string& stage) const;
  Eigen::Vector3d probeTipCommanded() const;
  Eigen::Vector3d gripperCentre() const;
  /// Sample frame -> world, and back (x-y; z unchanged).
  Eigen::Vector2d sampleToWorld(const Eigen::Vector2d& p) const;
  Eigen::Vector2d worldToSample(const Eigen::Vector2d& p) const;
  /// The embryo's centre in the world (x-y) now: its place on the sample, moved by the gripper's
  /// penetration. Requires an embryo.
  Eigen::Vector2d embryoCentre() const;

  CameraTruth truth(const CameraState& c) const;
  Eigen::Matrix3d rotation(const CameraState& c) const;
  std::optional<ImagePoint> projectPx(const CameraState& c, const Eigen::Vector3d& w,
                                      bool bounded) const;
  double depthUm(const CameraState& c, const Eigen::Vector3d& w) const;
  /// The image of the probe's end as a camera sees it: the end of the silhouette along the
  /// probe's image axis (see SimWorld::probeTipApex).
  std::optional<ImagePoint> probeApexPx(const CameraState& c) const;
  /// Gaussian PSF sigma in pixels for a depth from the focal plane.
  double blurPx(const CameraState& c, double depth_um) const;

  void step(double dt_s);  ///< physics, one step
  void stepStage(StageState& s, double dt_s);
  void stepContacts(double dt_s);
  void sampleForce(ForceState& f, Timestamp t);
  Timestamp frameTime(const CameraState& c, std::int64_t k) const;  ///< mid-exposure of frame k
  Timestamp forceTime(const ForceState& f, std::int64_t k) const;
  void exposeFrame(CameraState& c);
  void publishFrames(CameraState& c, Timestamp t);
  Status advance(Timestamp t);
  cv::Mat render(CameraState& c, bool noise, std::uint64_t noise_seed);
  nlohmann::json truthJson(const CameraState& c) const;
};

/// Reads numbers and flags from a config object, remembering the first error (with the key path).
class ConfigReader {
 public:
  ConfigReader(const nlohmann::json* j, std::string path, Status* err,
               std::set<std::string>* seen = nullptr)
      : m_j(j), m_path(std::move(path)), m_err(err), m_seen(seen) {}
  double num(const char* key, double def, double lo, double hi, bool open_lo = false);
  int integer(const char* key, int def, int lo, int hi);
  bool flag(const char* key, bool def);
  std::string text(const char* key, const std::string& def,
                   const std::vector<std::string>& choices);
  std::vector<double> vec(const char* key, const std::vector<double>& def, std::size_t n);
  ConfigReader child(const char* key) const;
  bool has(const char* key) const;
  const nlohmann::json* json() const { return m_j; }
  const std::string& path() const { return m_path; }
  void fail(const std::string& key, const std::string& why);

 private:
  const nlohmann::json* find(const char* key) const;
  const nlohmann::json* m_j;
  std::string m_path;
  Status* m_err;
  std::set<std::string>* m_seen;  ///< every key path looked up (unknown-key check)
};

/// InvalidArgument naming the first key of j (recursively) that no reader looked up: a typo in a
/// config must not be silently ignored.
Status checkUnknownKeys(const nlohmann::json& j, const std::string& path,
                        const std::set<std::string>& seen);

}  // namespace umanip::sim::detail
