// SPDX-License-Identifier: GPL-3.0-or-later
// SimWorld: configuration, the physics loop (stages, contacts, embryo, force sensors), the frame
// schedule, the ground-truth API and faults. Rendering is in SimRender.cpp.
#include <algorithm>
#include <cmath>
#include <numbers>

#include <Eigen/Geometry>

#include "devices/api/Checks.h"
#include "devices/sim/WorldState.h"

namespace umanip::sim {

using detail::AxisMode;
using detail::AxisState;
using detail::CameraState;
using detail::ConfigReader;
using detail::ForceState;
using detail::StageState;
using detail::World;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

Status unknownName(const char* what, const std::string& name) {
  return makeError(ErrorCode::InvalidArgument,
                   std::string("sim: unknown ") + what + " '" + name + "'");
}

// ---- configuration -------------------------------------------------------------------------

Status readCamera(ConfigReader r, CameraState& c, std::uint64_t seed) {
  bool side = c.name == "side";
  bool coarse = c.name == "coarse";
  c.top = !side;
  c.width = r.integer("width", coarse ? 656 : 1024, 16, 8192);
  c.height = r.integer("height", coarse ? 491 : 768, 16, 8192);
  c.pixel_um = r.num("pixel_um", coarse ? 9.9 : 4.65, 0, 100, true);
  c.max_fps = r.num("max_fps", coarse ? 100 : 30, 0, 10000, true);
  c.fps = r.num("fps", 30, 0, c.max_fps, true);
  c.mag_per_zoom = r.num("magnification_per_zoom", coarse ? 0.6 : 1.2, 0, 100, true);
  c.mag_fixed = r.num("magnification", 1.9, 0, 100, true);
  c.na_fixed = r.num("na", 0.04, 0, 1.4, true);
  c.focus_fixed_um = r.num("focus_y_um", 0, -1e5, 1e5);
  c.kappa1 = r.num("kappa1_per_um2", side ? 5e-11 : (coarse ? -2e-10 : 1e-10), -1e-6, 1e-6);
  c.alpha_deg = r.num("alpha_deg", side ? 180.4 : (coarse ? 1.1 : 2.4), -360, 360);
  c.beta_deg = r.num("beta_deg", side ? -1.2 : (coarse ? 0.6 : 0.9), -89, 89);
  c.gamma_deg = r.num("gamma_deg", side ? -90.6 : (coarse ? -0.8 : -1.3), -360, 360);
  c.tx_um = r.num("tx_um", side ? 0 : (coarse ? 40 : -12), -1e5, 1e5);
  c.ty_um = r.num("ty_um", side ? 470 : (coarse ? -25 : 8), -1e5, 1e5);
  c.exposure_nominal_us = r.num("exposure_nominal_us", 10000, 0, 1e7, true);
  c.exposure_us = r.num("exposure_us", c.exposure_nominal_us, 0, 1e7, true);
  c.gain_db = r.num("gain_db", 0, -20, 40);
  c.read_noise_dn = r.num("read_noise_dn", 1.0, 0, 50);
  c.e_per_dn = r.num("e_per_dn", 40, 0, 1e6, true);
  c.vignetting = r.num("vignetting", 0.04, 0, 0.9);
  {
    const auto tilt =
        r.vec("illumination_tilt",
              side ? std::vector<double>{0.03, 0.02} : std::vector<double>{0.05, -0.03}, 2);
    c.illumination_tilt = Eigen::Vector2d(tilt[0], tilt[1]);
    if (c.illumination_tilt.cwiseAbs().sum() + c.vignetting >= 0.9) {
      r.fail("illumination_tilt", " with the vignetting darkens a corner to nothing");
    }
  }
  c.prnu = r.num("prnu_fraction", 0.005, 0, 0.2);
  c.dsnu_dn = r.num("dsnu_dn", 0.5, 0, 20);
  c.rng.reseed(detail::mixSeed(seed, detail::hashName("camera:" + c.name)));
  return {};
}

void initAxis(AxisState& a, double pos) {
  a.pos = a.ref_pos = a.target = a.eff_target = a.slide = pos;
  a.ref_vel = a.ref_acc = a.ref_slope = a.v_cmd = 0;
  a.mode = AxisMode::Idle;
}

Status readStage(ConfigReader defaults, ConfigReader r, StageState& s, bool sample,
                 std::uint64_t seed) {
  auto num = [&](const char* key, double def, double lo, double hi, bool open = false) {
    double d = defaults.num(key, def, lo, hi, open);
    return r.num(key, d, lo, hi, open);
  };
  double tmin = num("travel_min_um", 0, -1e6, 1e6);
  double tmax = num("travel_max_um", 15000, -1e6, 1e6);
  if (tmax <= tmin) {
    r.fail("travel_max_um",
           "=" + formatNumber(tmax) + " must exceed travel_min_um=" + formatNumber(tmin));
  }
  double vmax = num("max_velocity_um_s", 1500, 0, 1e6, true);
  double inc = num("min_increment_um", 0.05, 0, 100);
  s.accel_um_s2 = num("acceleration_um_s2", 100000, 0, 1e9, true);  // identified (SOURCES.md)
  s.servo_lag_s = num("servo_lag_s", 0.005, 0, 10);
  s.repeatability_um = num("repeatability_um", 0.1, 0, 100);
  s.encoder_noise_um = num("encoder_noise_um", 0.005, 0, 100);
  s.encoder_resolution_um = num("encoder_resolution_um", 0.0069, 0, 100);
  s.settle_window_um = num("settle_window_um", 0.05, 0, 100, true);
  s.following_error_limit_um = num("following_error_limit_um", 20, 0, 1e6, true);
  bool referenced = defaults.flag("referenced", true);
  s.referenced = r.flag("referenced", referenced);
  std::vector<std::string> names = sample ? std::vector<std::string>{"x", "y", "theta"}
                                          : std::vector<std::string>{"x", "y", "z"};
  s.axes.clear();
  for (const auto& n : names) {
    AxisState a;
    a.info.name = n;
    if (n == "theta") {
      a.info.rotary = true;
      a.info.min_um = r.num("theta_min_deg", -180, -3600, 3600);
      a.info.max_um = r.num("theta_max_deg", 180, -3600, 3600);
      a.info.max_velocity_um_s = r.num("theta_max_velocity_deg_s", 20, 0, 1e4, true);
      a.info.min_increment_um = r.num("theta_min_increment_deg", 0.001, 0, 10);
      a.info.acceleration_um_s2 = 0.02 * s.accel_um_s2;  // as the physics moves it
    } else {
      a.info.acceleration_um_s2 = s.accel_um_s2;
      a.info.min_um = tmin;
      a.info.max_um = tmax;
      a.info.max_velocity_um_s = vmax;
      a.info.min_increment_um = inc;
    }
    a.info.servo_lag_s = s.servo_lag_s;
    s.axes.push_back(a);
  }
  std::vector<double> mid;
  for (const auto& a : s.axes) {
    mid.push_back(a.info.rotary ? 0.0 : 0.5 * (a.info.min_um + a.info.max_um));
  }
  s.reference_pos = mid;
  std::vector<double> init = r.vec("initial_um", mid, 3);
  for (std::size_t i = 0; i < 3; ++i) {
    const auto& a = s.axes[i].info;
    if (init[i] < a.min_um || init[i] > a.max_um) {
      r.fail("initial_um", "[" + std::to_string(i) + "]=" + formatNumber(init[i]) +
                               " is outside the travel [" + formatNumber(a.min_um) + ", " +
                               formatNumber(a.max_um) + "]");
      init[i] = mid[i];
    }
    initAxis(s.axes[i], init[i]);
  }
  std::vector<double> def_off = {0, 0, 0};
  if (s.name == "probe") {
    def_off = {-7500 - 350, -7500 - 250, -7500 + 100};
  } else if (s.name == "gripper") {
    def_off = {-7500 + 900, -7500 + 150, -7500 + 40};
  } else {
    def_off = {-7500, -7500, 0};
  }
  auto off = r.vec("tool_offset_um", def_off, 3);
  s.tool_offset_um = Eigen::Vector3d(off[0], off[1], off[2]);
  // The mechanics behind the encoders, on by default at the values of SOURCES.md (issue 11: no
  // error source off by accident; SimMechanics.TheShippedDefaultsHaveEveryStageSourceOn).
  s.backlash_um = num("backlash_um", 2.0, 0, 100);
  s.leadscrew_error_um = num("leadscrew_error_um", 0.15, 0, 100);
  s.leadscrew_pitch_um = num("leadscrew_pitch_um", 400, 0, 1e5, true);
  s.vibration_um = num("vibration_um", 0.02, 0, 100);
  s.vibration_hz = num("vibration_hz", 23, 0, 1e4, true);
  {
    auto vec3 = [&](const char* key, const std::vector<double>& def) {
      auto d = defaults.vec(key, def, 3);
      return r.vec(key, d, 3);
    };
    const auto skew = vec3("axis_skew_urad", {300, -200, 250});
    s.axis_skew_rad = 1e-6 * Eigen::Vector3d(skew[0], skew[1], skew[2]);
    // Only the tool holders drift by default: the sample stage's drift would move the glass.
    const std::vector<double> def_drift = s.name == "probe" ? std::vector<double>{0.4, -0.25, 0.15}
                                          : s.name == "gripper"
                                              ? std::vector<double>{-0.3, 0.2, 0.1}
                                              : std::vector<double>{0, 0, 0};
    const auto drift = r.vec("tool_drift_um_per_min", def_drift, 3);
    s.tool_drift_um_s = Eigen::Vector3d(drift[0], drift[1], drift[2]) / 60.0;
  }
  s.rng.reseed(detail::mixSeed(seed, detail::hashName("stage:" + s.name)));
  {
    detail::Rng phases(detail::mixSeed(seed, detail::hashName("stage-mechanics:" + s.name)));
    for (auto& a : s.axes) {
      a.leadscrew_phase_rad = phases.uniform(0, 2 * std::numbers::pi);
      a.vibration_phase_rad = phases.uniform(0, 2 * std::numbers::pi);
    }
  }
  return {};
}

Status readForce(ConfigReader r, ForceState& f, const Eigen::Vector3d& def_axis,
                 std::uint64_t seed) {
  bool probe = f.name == "probe";
  f.range_uN = r.num("range_uN", probe ? 2000 : 1000, 0, 1e9, true);
  f.resolution_uN = r.num("resolution_uN", probe ? 0.4 : 0.01, 0, 1e6);
  f.noise_uN = r.num("noise_uN", probe ? 0.3 : 0.01, 0, 1e6);
  f.drift_uN_per_s = r.num("drift_uN_per_s", probe ? 0.02 : 0.002, -1e6, 1e6);
  f.rate_hz = r.num("rate_hz", 1000, 1, 1e6);
  f.nonlinearity_fs = r.num("nonlinearity_fs", 0.003, -0.5, 0.5);
  f.hysteresis_fs = r.num("hysteresis_fs", 0.002, 0, 0.5);
  auto ax = r.vec("axis", {def_axis.x(), def_axis.y(), def_axis.z()}, 3);
  Eigen::Vector3d a(ax[0], ax[1], ax[2]);
  if (a.norm() < 1e-9) {
    r.fail("axis", " is the zero vector");
    a = def_axis;
  }
  f.axis = a.normalized();
  f.capacity = static_cast<std::size_t>(r.integer("buffer_samples", 20000, 10, 10000000));
  f.rng.reseed(detail::mixSeed(seed, detail::hashName("force:" + f.name)));
  return {};
}

std::optional<Timestamp> readTime(ConfigReader& r, const char* key) {
  if (!r.has(key)) {
    return std::nullopt;
  }
  double t = r.num(key, 0, 0, 1e9);
  return fromSeconds(t);
}

/// erf^-1 by Newton on std::erf (only used to build the noise table).
double inverseErf(double y) {
  double x = 0;
  for (int i = 0; i < 60; ++i) {
    double f = std::erf(x) - y;
    x -= f / (2.0 / std::sqrt(std::numbers::pi) * std::exp(-x * x));
    x = std::clamp(x, -6.0, 6.0);
  }
  return x;
}

Eigen::Vector3d probeBackDir(const detail::ProbeGeom& g) {
  double az = g.azimuth_deg * kDeg;
  double tl = g.tilt_deg * kDeg;
  return {std::cos(az) * std::cos(tl), std::sin(az) * std::cos(tl), std::sin(tl)};
}

}  // namespace

// ---- World helpers ---------------------------------------------------------------------------

namespace detail {

Eigen::Vector3d World::stageXyz(const std::string& stage) const {
  return stageXyz(stages.at(stage));
}

namespace {

/// Whether the slide moves with the motor now: no play, or the motor pushes against one end of it
/// in the direction it moves.
bool slideEngaged(const StageState& s, const AxisState& a, double v_motor) {
  if (s.backlash_um <= 0) {
    return true;
  }
  const double h = 0.5 * s.backlash_um;
  return (v_motor > 0 && std::abs(a.slide - (a.pos - h)) < 1e-9) ||
         (v_motor < 0 && std::abs(a.slide - (a.pos + h)) < 1e-9);
}

/// The linear axes' mechanics after the slides: the skew of the axes about the reference
/// position (x gains y and z motion, y gains z motion), then drift and vibration.
Eigen::Vector3d skewed(const StageState& s, const Eigen::Vector3d& m, bool rotary_z) {
  Eigen::Vector3d q = m;
  const Eigen::Vector3d ref(s.reference_pos.size() > 0 ? s.reference_pos[0] : 0.0,
                            s.reference_pos.size() > 1 ? s.reference_pos[1] : 0.0,
                            s.reference_pos.size() > 2 ? s.reference_pos[2] : 0.0);
  q.x() += s.axis_skew_rad(0) * (m.y() - ref.y());
  if (!rotary_z) {
    q.x() += s.axis_skew_rad(1) * (m.z() - ref.z());
    q.y() += s.axis_skew_rad(2) * (m.z() - ref.z());
  }
  return q;
}

}  // namespace

Eigen::Vector3d World::stageXyz(const StageState& s) const {
  Eigen::Vector3d m;
  const double t = toSeconds(now);
  const double te = toSeconds(now - start_time);
  const double kls = 2.0 * std::numbers::pi / s.leadscrew_pitch_um;
  const double w = 2.0 * std::numbers::pi * s.vibration_hz;
  bool rotary_z = false;
  for (int i = 0; i < 3; ++i) {
    const AxisState& a = s.axes[static_cast<std::size_t>(i)];
    if (a.info.rotary) {
      m(i) = a.pos;  // theta: no linear mechanics
      rotary_z = true;
      continue;
    }
    m(i) = a.slide + s.leadscrew_error_um * std::sin(kls * a.pos + a.leadscrew_phase_rad);
  }
  Eigen::Vector3d q = skewed(s, m, rotary_z);
  for (int i = 0; i < 3; ++i) {
    if (s.axes[static_cast<std::size_t>(i)].info.rotary) {
      continue;
    }
    q(i) += s.tool_drift_um_s(i) * te +
            std::numbers::sqrt2 * s.vibration_um *
                std::sin(w * t + s.axes[static_cast<std::size_t>(i)].vibration_phase_rad);
  }
  return q;
}

std::pair<Eigen::Vector3d, Eigen::Vector3d> World::stageXyzRates(const std::string& stage) const {
  const StageState& s = stages.at(stage);
  Eigen::Vector3d v = Eigen::Vector3d::Zero(), a = Eigen::Vector3d::Zero();
  if (s.stalled || s.faulted) {
    return {v, a};
  }
  for (int i = 0; i < 3 && i < static_cast<int>(s.axes.size()); ++i) {
    const AxisState& ax = s.axes[static_cast<std::size_t>(i)];
    if (s.servo_lag_s > 0) {
      v(i) = (ax.ref_pos - ax.pos) / s.servo_lag_s;
      a(i) = (ax.ref_slope - v(i)) / s.servo_lag_s;
    } else {
      v(i) = ax.ref_slope;
      a(i) = ax.ref_acc;
    }
  }
  // Through the mechanics of stageXyz: the slide moves only while engaged; the lead screw's error
  // is a function of the motor's position; the skew is linear; drift and vibration are of time.
  const double kls = 2.0 * std::numbers::pi / s.leadscrew_pitch_um;
  const double w = 2.0 * std::numbers::pi * s.vibration_hz;
  const double t = toSeconds(now);
  bool rotary_z = false;
  Eigen::Vector3d vm = v, am = a;
  for (int i = 0; i < 3; ++i) {
    const AxisState& ax = s.axes[static_cast<std::size_t>(i)];
    if (ax.info.rotary) {
      rotary_z = true;
      continue;
    }
    const bool engaged = slideEngaged(s, ax, v(i));
    const double th = kls * ax.pos + ax.leadscrew_phase_rad;
    const double A = s.leadscrew_error_um;
    vm(i) = (engaged ? v(i) : 0.0) + A * kls * std::cos(th) * v(i);
    am(i) =
        (engaged ? a(i) : 0.0) + A * kls * (std::cos(th) * a(i) - kls * std::sin(th) * v(i) * v(i));
  }
  // The skew is linear about a constant point: the rates go through it without the point.
  Eigen::Vector3d vq = vm, aq = am;
  vq.x() += s.axis_skew_rad(0) * vm.y();
  aq.x() += s.axis_skew_rad(0) * am.y();
  if (!rotary_z) {
    vq.x() += s.axis_skew_rad(1) * vm.z();
    vq.y() += s.axis_skew_rad(2) * vm.z();
    aq.x() += s.axis_skew_rad(1) * am.z();
    aq.y() += s.axis_skew_rad(2) * am.z();
  }
  for (int i = 0; i < 3; ++i) {
    const AxisState& ax = s.axes[static_cast<std::size_t>(i)];
    if (ax.info.rotary) {
      continue;
    }
    const double amp = std::numbers::sqrt2 * s.vibration_um;
    vq(i) += s.tool_drift_um_s(i) + amp * w * std::cos(w * t + ax.vibration_phase_rad);
    aq(i) += -amp * w * w * std::sin(w * t + ax.vibration_phase_rad);
  }
  return {vq, aq};
}

Eigen::Vector3d World::probeTipCommanded() const {
  return stageXyz("probe") + stages.at("probe").tool_offset_um;
}

Eigen::Vector3d World::gripperCentre() const {
  return stageXyz("gripper") + stages.at("gripper").tool_offset_um;
}

Eigen::Vector2d World::sampleToWorld(const Eigen::Vector2d& p) const {
  const Eigen::Vector3d s = stageXyz("sample");
  double th = s.z() * kDeg;
  Eigen::Vector2d origin = s.head<2>() + sample_offset_um;
  return origin + Eigen::Rotation2Dd(th) * p;
}

Eigen::Vector2d World::embryoCentre() const {
  const EmbryoState& e = *embryo;
  return sampleToWorld(Eigen::Vector2d(e.spec.x_um, e.spec.y_um)) + e.penetration_um * e.give_dir;
}

Eigen::Vector2d World::worldToSample(const Eigen::Vector2d& p) const {
  const Eigen::Vector3d s = stageXyz("sample");
  double th = s.z() * kDeg;
  Eigen::Vector2d origin = s.head<2>() + sample_offset_um;
  return Eigen::Rotation2Dd(-th) * (p - origin);
}

Eigen::Matrix3d World::rotation(const CameraState& c) const {
  using Eigen::AngleAxisd;
  using Eigen::Vector3d;
  return (AngleAxisd(c.alpha_deg * kDeg, Vector3d::UnitZ()) *
          AngleAxisd(c.beta_deg * kDeg, Vector3d::UnitY()) *
          AngleAxisd(c.gamma_deg * kDeg, Vector3d::UnitX()))
      .toRotationMatrix();
}

CameraTruth World::truth(const CameraState& c) const {
  CameraTruth t;
  t.name = c.name;
  t.width = c.width;
  t.height = c.height;
  t.pixel_um = c.pixel_um;
  t.M = c.top ? c.mag_per_zoom * zf.zoom : c.mag_fixed;
  t.kappa1_per_um2 = c.kappa1;
  t.alpha_deg = c.alpha_deg;
  t.beta_deg = c.beta_deg;
  t.gamma_deg = c.gamma_deg;
  t.tx_um = c.tx_um;
  t.ty_um = c.ty_um;
  t.focus_z_um = c.top ? zf.focus_um : c.focus_fixed_um;
  if (c.top) {
    double f = (zf.zoom - zf.zoom_min) / std::max(1e-9, zf.zoom_max - zf.zoom_min);
    t.na = optics.na_min + (optics.na_max - optics.na_min) * f;
  } else {
    t.na = c.na_fixed;
  }
  t.dof_um = optics.wavelength_um / (t.na * t.na) + c.pixel_um / (t.M * t.na);
  t.um_per_px = c.pixel_um / t.M;
  return t;
}

std::optional<ImagePoint> World::projectPx(const CameraState& c, const Eigen::Vector3d& w,
                                           bool bounded) const {
  Eigen::Matrix3d R = rotation(c);
  double M = c.top ? c.mag_per_zoom * zf.zoom : c.mag_fixed;
  double xo = R.row(0).dot(w) + c.tx_um;
  double yo = R.row(1).dot(w) + c.ty_um;
  double up = M * xo;  // undistorted sensor um
  double vp = M * yo;
  double rp = std::hypot(up, vp);
  double scale = 1.0;
  if (rp > 0 && c.kappa1 != 0 && c.kappa1 * rp * rp > -0.2) {  // beyond: outside the model
    // Solve rho (1 + k rho^2) = rp for the distorted radius rho (Newton from rho = rp).
    double rho = rp;
    for (int i = 0; i < 8; ++i) {
      double f = rho * (1 + c.kappa1 * rho * rho) - rp;
      double df = 1 + 3 * c.kappa1 * rho * rho;
      rho -= f / df;
    }
    scale = rho / rp;
  }
  ImagePoint p;
  p.u_px = 0.5 * (c.width - 1) + up * scale / c.pixel_um;
  p.v_px = 0.5 * (c.height - 1) + vp * scale / c.pixel_um;
  if (bounded &&
      (p.u_px < -0.5 || p.v_px < -0.5 || p.u_px > c.width - 0.5 || p.v_px > c.height - 0.5)) {
    return std::nullopt;
  }
  return p;
}

double World::depthUm(const CameraState& c, const Eigen::Vector3d& w) const {
  Eigen::Matrix3d R = rotation(c);
  Eigen::Vector3d f =
      c.top ? Eigen::Vector3d(0, 0, zf.focus_um) : Eigen::Vector3d(0, c.focus_fixed_um, 0);
  // Field curvature: the surface in focus sags towards the objective off the optical axis (the
  // objective frame's origin), so a point there is that much less deep than on the axis.
  const double xo = R.row(0).dot(w) + c.tx_um, yo = R.row(1).dot(w) + c.ty_um;
  const double r2_mm2 = 1e-6 * (xo * xo + yo * yo);
  return R.row(2).dot(w - f) - optics.field_curvature_um_per_mm2 * r2_mm2;
}

double World::lightNow() const {
  return light * (1.0 + optics.flicker_fraction * std::sin(2.0 * std::numbers::pi * toSeconds(now) /
                                                               optics.flicker_period_s +
                                                           optics.flicker_phase_rad));
}

double World::blurPx(const CameraState& c, double depth_um) const {
  CameraTruth t = truth(c);
  // Diffraction-limited spot (Gaussian approximation of the Airy disc) and geometric defocus: a
  // blur disc of radius NA |d| (sigma about half of it) outside the depth of field, joined
  // smoothly so that blur grows strictly with |d| (d_eff ~ d^2/DOF inside, |d| - DOF/2 outside).
  double sigma_diff = 0.21 * optics.wavelength_um / t.na;
  double half = 0.5 * t.dof_um;
  double d_eff = std::sqrt(depth_um * depth_um + half * half) - half;
  double sigma_geo = 0.5 * t.na * d_eff;
  double sigma_um = std::sqrt(sigma_diff * sigma_diff + sigma_geo * sigma_geo);
  double px = sigma_um / t.um_per_px;
  return std::min(px, optics.max_blur_px);
}

// ---- physics ---------------------------------------------------------------------------------

void World::stepStage(StageState& s, double dt) {
  if (s.error_at && !s.faulted && now >= *s.error_at) {
    s.fault = makeError(ErrorCode::HardwareFault,
                        "controller reported error 1024 (motion error): injected fault");
    s.faulted = true;
  }
  if (s.stall_at && now >= *s.stall_at) {
    s.stalled = true;
  }
  if (s.faulted) {
    for (auto& a : s.axes) {
      a.mode = AxisMode::Idle;
      a.ref_vel = 0;
      a.ref_acc = 0;
      a.ref_slope = 0;
      a.ref_pos = a.target = a.eff_target = a.pos;
    }
    return;
  }
  bool moving = false;
  double worst_lag = 0;
  for (auto& a : s.axes) {
    double amax = a.info.rotary ? s.accel_um_s2 * 0.02 : s.accel_um_s2;
    double v_des = 0;
    if (a.mode == AxisMode::Velocity) {
      v_des = a.v_cmd;
    } else if (a.mode == AxisMode::Position) {
      double dist = a.eff_target - a.ref_pos;
      double vb = std::sqrt(2.0 * amax * std::abs(dist));
      v_des = std::copysign(std::min(a.move_v, vb), dist);
    }
    double dv = std::clamp(v_des - a.ref_vel, -amax * dt, amax * dt);
    a.ref_vel += dv;
    a.ref_acc = dv / dt;
    double next = a.ref_pos + a.ref_vel * dt;
    // The reference's slope over the step: ref_vel exactly, unless a snap or a limit moved next
    // (a difference over a nanosecond step would carry the rounding of a position of ~1e4 um).
    double slope = a.ref_vel;
    if (a.mode == AxisMode::Position) {
      double before = a.eff_target - a.ref_pos;
      double after = a.eff_target - next;
      if (before == 0 || (before > 0) != (after > 0) || std::abs(after) < 1e-9) {
        next = a.eff_target;
        slope = (next - a.ref_pos) / dt;
        if (std::abs(a.ref_vel) <= 2 * amax * dt + 1e-9) {
          a.ref_vel = 0;
        }
      }
    }
    a.at_limit = false;
    if (next >= a.info.max_um) {
      next = a.info.max_um;
      slope = (next - a.ref_pos) / dt;
      a.ref_vel = std::min(a.ref_vel, 0.0);
      a.at_limit = true;
    } else if (next <= a.info.min_um) {
      next = a.info.min_um;
      slope = (next - a.ref_pos) / dt;
      a.ref_vel = std::max(a.ref_vel, 0.0);
      a.at_limit = true;
    }
    const double r_prev = a.ref_pos;
    a.ref_pos = next;
    a.ref_slope = slope;
    if (!s.stalled) {
      // The servo's first-order lag p' = (r - p) / lag, solved exactly over the step with r
      // linear in it: e = r - p obeys e' = r' - e / lag. The result does not depend on how the
      // step is cut (World::advance cuts steps to a nanosecond at frame and sample times), and
      // p' = e / lag holds at every step's end (stageXyzRates).
      if (s.servo_lag_s > 0) {
        const double st = a.ref_slope * s.servo_lag_s;
        const double e = st + ((r_prev - a.pos) - st) * std::exp(-dt / s.servo_lag_s);
        a.pos = a.ref_pos - e;
      } else {
        a.pos = a.ref_pos;
      }
    }
    // The slide behind the play: pushed along once the motor has taken it up.
    const double h = 0.5 * s.backlash_um;
    a.slide = std::clamp(a.slide, a.pos - h, a.pos + h);
    moving = moving || std::abs(a.ref_vel) > 0 || std::abs(a.ref_pos - a.pos) > s.settle_window_um;
    worst_lag = std::max(worst_lag, std::abs(a.ref_pos - a.pos));
  }
  if (s.stalled && moving) {
    s.stall_time_s += dt;
    if (worst_lag > s.following_error_limit_um || s.stall_time_s > 0.5) {
      s.fault =
          makeError(ErrorCode::HardwareFault, "servo following error " +
                                                  formatNumber(std::round(worst_lag * 100) / 100) +
                                                  " um: the stage stalled (injected fault)");
      s.faulted = true;
    }
  }
  if (s.referencing) {
    bool done = true;
    for (auto& a : s.axes) {
      done =
          done && a.ref_pos == a.eff_target && std::abs(a.pos - a.eff_target) < s.settle_window_um;
    }
    if (done) {
      s.referencing = false;
      s.referenced = true;
    }
  }
}

void World::stepContacts(double dt) {
  ContactTruth ct;
  Eigen::Vector3d tip = probeTipCommanded();
  Eigen::Vector3d f_obj = Eigen::Vector3d::Zero();  // force the probe exerts on the world
  if (tip.z() < 0) {
    ct.probe_on_glass = true;
    f_obj += Eigen::Vector3d(0, 0, contact.glass_stiffness_uN_per_um * tip.z());  // pushes down
    tip.z() = 0;  // the cantilever deflects: the tip stays on the glass
  }
  probe_tip_true = tip;
  const StageState& smp = stages.at("sample");
  Eigen::Rotation2Dd rot_ws(smp.axes[2].pos * kDeg);
  Eigen::Vector2d pt = worldToSample(tip.head<2>());
  static_cast<void>(dt);

  // Spheres: quasi-static pushing with Coulomb friction and adhesion (see header of WorldState).
  std::vector<char> moved(spheres.size(), 0);
  const double rc = probe.contact_radius_um;
  const double k = contact.stiffness_uN_per_um;
  for (std::size_t i = 0; i < spheres.size(); ++i) {
    auto& sp = spheres[i];
    double R = 0.5 * sp.d_um;
    if (tip.z() >= sp.d_um) {
      continue;  // above the sphere: lifted off
    }
    double a = tip.z() <= R ? R : std::sqrt(std::max(0.0, R * R - (tip.z() - R) * (tip.z() - R)));
    double reff = a + rc;
    Eigen::Vector2d delta = sp.p - pt;
    double dist = delta.norm();
    if (dist >= reff || dist < 1e-12) {
      continue;
    }
    Eigen::Vector2d n = delta / dist;
    Eigen::Vector2d t(-n.y(), n.x());
    Eigen::Vector2d dp = pt - prev_probe_sample;
    double vt = dp.dot(t);
    double sgn = vt / std::sqrt(vt * vt + std::pow(0.05 * dp.norm() + 1e-9, 2));
    Eigen::Vector2d dir = n + contact.probe_friction * sgn * t;
    double pen = reff - dist;
    double fs = contact.static_force_uN_per_um * sp.d_um;
    double fk = contact.kinetic_force_uN_per_um * sp.d_um;
    bool sliding = i < sliding_prev.size() && sliding_prev[i];
    double fmag = k * pen * dir.norm();
    if (fmag > (sliding ? fk : fs)) {
      double pen_k = fk / (k * dir.norm());
      Eigen::Vector2d dhat = dir.normalized();
      double move = (pen - pen_k) / std::max(0.2, dhat.dot(n));
      sp.p += dhat * move;
      moved[i] = 1;
      pen = std::max(0.0, reff - (sp.p - pt).norm());
    }
    Eigen::Vector2d f2 = k * pen * dir;
    Eigen::Vector2d fw = rot_ws * f2;
    f_obj += Eigen::Vector3d(fw.x(), fw.y(), 0);
    ct.sphere_id = sp.id;
  }
  // Sphere-sphere collisions: position-based resolution; a sphere pushed this step shoves the
  // other one out of overlap, otherwise both share the correction.
  for (int iter = 0; iter < 4; ++iter) {
    bool any = false;
    for (std::size_t i = 0; i < spheres.size(); ++i) {
      for (std::size_t j = i + 1; j < spheres.size(); ++j) {
        Eigen::Vector2d d = spheres[j].p - spheres[i].p;
        double dist = d.norm();
        double minD = 0.5 * (spheres[i].d_um + spheres[j].d_um);
        if (dist >= minD - 1e-9 || dist < 1e-12) {
          continue;
        }
        Eigen::Vector2d n = d / dist;
        double ov = minD - dist;
        if (moved[i] && !moved[j]) {
          spheres[j].p += n * ov;
          moved[j] = 1;
        } else if (moved[j] && !moved[i]) {
          spheres[i].p -= n * ov;
          moved[i] = 1;
        } else {
          spheres[i].p -= n * (0.5 * ov);
          spheres[j].p += n * (0.5 * ov);
        }
        any = true;
      }
    }
    if (!any) {
      break;
    }
  }
  // Spheres shoved by the pushed one slide too: their friction reaches the probe through the
  // chain (along the probe's push direction, quasi-statically).
  if (ct.sphere_id >= 0) {
    Eigen::Vector2d push = (pt - prev_probe_sample);
    if (push.norm() > 1e-12) {
      push.normalize();
      for (std::size_t i = 0; i < spheres.size(); ++i) {
        if (moved[i] && spheres[i].id != ct.sphere_id) {
          Eigen::Vector2d fw = rot_ws * (push * contact.kinetic_force_uN_per_um * spheres[i].d_um);
          f_obj += Eigen::Vector3d(fw.x(), fw.y(), 0);
        }
      }
    }
  }
  sliding_prev.assign(moved.begin(), moved.end());
  prev_probe_sample = pt;

  // Embryo membrane (4.4): F = m x'' + b x' + k1 x + k2 x^3 along the surface normal. x is the
  // geometric overlap a(z) + rc - |d| (a the chorion's radius at the tip's height, d the tip from
  // the centre in x-y), minus the gripper's penetration when enabled; x' and x'' are its exact
  // time derivatives from the stages' velocities and accelerations (EmbryoState).
  if (embryo) {
    auto& e = *embryo;
    const double R = 0.5 * e.spec.diameter_um;
    Eigen::Vector2d c = sampleToWorld(Eigen::Vector2d(e.spec.x_um, e.spec.y_um));
    auto [vt, at] = stageXyzRates("probe");
    if (ct.probe_on_glass) {
      vt.z() = 0;
      at.z() = 0;
    }
    // The centre moves with the sample stage (x, y and the rotation about z, in degrees).
    const auto [vs, as] = stageXyzRates("sample");
    const Eigen::Vector2d rp =
        Eigen::Rotation2Dd(smp.axes[2].pos * kDeg) * Eigen::Vector2d(e.spec.x_um, e.spec.y_um);
    const Eigen::Vector2d jrp(-rp.y(), rp.x());
    const double w = vs.z() * kDeg, wdot = as.z() * kDeg;
    const Eigen::Vector2d vc = vs.head<2>() + w * jrp;
    const Eigen::Vector2d ac = as.head<2>() + wdot * jrp - w * w * rp;
    double x = 0, xd = 0, xdd = 0;
    Eigen::Vector2d n(1, 0);
    if (tip.z() < e.spec.diameter_um) {
      const double zr = tip.z() - R;
      const double a = std::sqrt(std::max(0.0, R * R - zr * zr));
      Eigen::Vector2d d = tip.head<2>() - c;
      const double dist = d.norm();
      if (dist > 1e-9) {
        n = d / dist;
      }
      x = std::max(0.0, a + rc - dist);
      if (x > 0) {
        e.give_dir = -n;
        const Eigen::Vector2d dd = vt.head<2>() - vc;
        const Eigen::Vector2d ddd = at.head<2>() - ac;
        const double dist_d = n.dot(dd);
        const double dist_dd =
            n.dot(ddd) + (dist > 1e-9 ? (dd.squaredNorm() - dist_d * dist_d) / dist : 0.0);
        double a_d = 0, a_dd = 0;
        if (a > 1e-6) {
          a_d = -zr / a * vt.z();
          a_dd = -zr / a * at.z() - R * R / (a * a * a) * vt.z() * vt.z();
        }
        xd = a_d - dist_d;
        xdd = a_dd - dist_dd;
      }
    }
    if (x > 0) {
      e.held_time_s += dt;
    }
    if (e.spec.gripper_penetration) {
      const double r = e.spec.penetration_rate_per_s;
      const double decay = std::exp(-r * e.held_time_s);
      e.penetration_um = e.spec.penetration_max_um * (1.0 - decay);
      if (x > 0) {  // P' and P'' while held (the penetration grows with the time in contact)
        const double pd = r * e.spec.penetration_max_um * decay;
        xd -= pd;
        xdd += r * pd;
      }
      x = std::max(0.0, x - e.penetration_um);
    }
    // Where the membrane is not (4.40) (EmbryoSpec): the permanent set moves the rest surface
    // inward with the largest indentation; the elastic indentation xe is measured from it.
    e.peak_x_um = std::max(e.peak_x_um, x);
    const double set_um = e.spec.set_fraction * e.peak_x_um;
    const double xe = std::max(0.0, x - set_um);
    if (xe <= 0) {
      xd = 0;
      xdd = 0;
    }
    // The Maxwell branch dq/dt = kr x_e' - q / tau, integrated exactly for x_e linear in the step.
    if (e.spec.relax_k_uN_per_um > 0 && e.spec.relax_tau_s > 0) {
      const double u = dt / e.spec.relax_tau_s;
      const double decay = std::exp(-u);
      const double phi = u > 1e-12 ? (1.0 - decay) / u : 1.0 - 0.5 * u;
      e.relax_force_uN =
          e.relax_force_uN * decay + e.spec.relax_k_uN_per_um * (xe - e.prev_elastic_um) * phi;
    } else {
      e.relax_force_uN = 0;
    }
    e.prev_elastic_um = xe;
    // The Hertz-like onset of the rounded tip (radius rc) on the shell (radius R): Hertz's
    // (4/3) E* sqrt(R_eff) x^1.5 (E* = E / (1 - nu^2), nu = 0.5) meets k1 x at x0.
    double x0 = 0;
    if (e.spec.chorion_modulus_MPa > 0 && rc > 0) {
      const double estar = e.spec.chorion_modulus_MPa / 0.75;  // 1 MPa = 1 uN/um^2
      const double reff = rc * R / (rc + R);
      const double h = 3.0 * e.spec.k1_uN_per_um / (4.0 * estar * std::sqrt(reff));
      x0 = h * h;
    }
    const double lin = x0 > 0 ? xe * std::sqrt(xe / (xe + x0)) : xe;
    // The membrane pushes, never pulls: a branch that relaxed below zero leaves the probe.
    const double F = xe > 0
                         ? std::max(0.0, e.spec.m_uN_s2_per_um * xdd + e.spec.b_uN_s_per_um * xd +
                                             e.spec.k1_uN_per_um * lin +
                                             e.spec.k2_uN_per_um3 * xe * xe * xe + e.relax_force_uN)
                         : 0.0;
    ct.embryo_set_um = set_um;
    ct.embryo_relaxation_force_uN = e.relax_force_uN;
    ct.embryo_onset_um = x0;
    ct.embryo_indentation_um = x;
    ct.embryo_velocity_um_s = xd;
    ct.embryo_acceleration_um_s2 = xdd;
    ct.embryo_force_uN = F;
    e.peak_force_uN = std::max(e.peak_force_uN, F);
    ct.embryo_peak_force_uN = e.peak_force_uN;
    f_obj += Eigen::Vector3d(-n.x() * F, -n.y() * F, 0);  // the probe pushes the membrane inward
    ct.gripper_force_uN = F;
  }
  ct.probe_force_uN = f_obj.dot(forces.at("probe").axis);
  forces.at("probe").true_force_uN = ct.probe_force_uN;
  forces.at("gripper").true_force_uN = ct.gripper_force_uN;
  contact_now = ct;
}

void World::step(double dt) {
  if (dt <= 0) {
    return;
  }
  // Zoom and focus drives: finite speed, the magnification changes continuously.
  double dz = zf.zoom_target - zf.zoom;
  double maxz = zf.zoom_rate_per_s * dt;
  zf.zoom += std::clamp(dz, -maxz, maxz);
  double df = zf.focus_target_um - zf.focus_um;
  double maxf = zf.focus_speed_um_s * dt;
  zf.focus_um += std::clamp(df, -maxf, maxf);
  for (auto& [_, s] : stages) {
    stepStage(s, dt);
  }
  for (auto& d : dust) {  // specks in the medium drift slowly over the glass
    d.p += d.v_um_s * dt;
  }
  stepContacts(dt);
}

void World::sampleForce(ForceState& f, Timestamp t) {
  double dt = 1.0 / f.rate_hz;
  f.drift_uN +=
      f.drift_uN_per_s * dt + (noise ? 0.02 * f.noise_uN * std::sqrt(dt) * f.rng.normal() : 0.0);
  if (f.freeze_at && t >= *f.freeze_at) {
    return;  // the sensor stopped updating: no new samples
  }
  // The sensor's own error: a quadratic nonlinearity (nonlinearity_fs of the range at full
  // range) and a hysteresis loop hysteresis_fs of the range wide that the reading lags around.
  const double ft = f.true_force_uN;
  double sensed = ft + f.nonlinearity_fs * ft * std::abs(ft) / f.range_uN;
  const double hw = 0.5 * f.hysteresis_fs * f.range_uN;
  if (hw > 0) {
    const double dF = ft - f.hysteresis_last_uN;
    if (dF != 0) {
      const double target = std::copysign(hw, dF);
      f.hysteresis_uN = target + (f.hysteresis_uN - target) * std::exp(-std::abs(dF) / hw);
    }
    sensed -= f.hysteresis_uN;
  }
  f.hysteresis_last_uN = ft;
  double raw = sensed + f.drift_uN + (noise ? f.noise_uN * f.rng.normal() : 0.0);
  if (f.resolution_uN > 0) {
    raw = std::round(raw / f.resolution_uN) * f.resolution_uN;
  }
  ForceSample s;
  s.t = t;
  if (f.saturate_at && t >= *f.saturate_at) {
    raw = f.range_uN;
  }
  if (raw >= f.range_uN || raw <= -f.range_uN) {
    raw = std::copysign(f.range_uN, raw);
    s.saturated = true;
  }
  f.last_raw_uN = raw;
  s.force_uN = raw - f.tare_uN;
  f.latest = s;
  if (!f.active) {
    return;
  }
  if (f.buffer.size() >= f.capacity) {
    f.buffer.pop_front();
    ++f.overflow;
  }
  f.buffer.push_back(s);
}

Timestamp World::frameTime(const CameraState& c, std::int64_t k) const {
  double period_ns = 1e9 / c.fps;
  return c.stream_start + Duration{static_cast<std::int64_t>(std::llround((k + 0.5) * period_ns))};
}

Timestamp World::forceTime(const ForceState& f, std::int64_t k) const {
  return Duration{static_cast<std::int64_t>(std::llround(k * 1e9 / f.rate_hz))};
}

void World::exposeFrame(CameraState& c) {
  Timestamp t = frameTime(c, c.frame_index);
  ++c.frame_index;
  ++c.sequence;
  if (c.drop_rate > 0 && c.rng.uniform() < c.drop_rate) {
    std::lock_guard lock(c.mailbox_mutex);
    ++c.stats.dropped;  // lost on the wire
    return;
  }
  const Duration period{static_cast<std::int64_t>(std::llround(1e9 / c.fps))};
  if (c.drop_rate == 0 && frameTime(c, c.frame_index) + period <= advance_target) {
    // The next frame is published before this advanceTo returns, so nobody can take this one:
    // it counts as dropped without being rendered (large GUI steps, 100 fps at a 30 Hz tick).
    std::lock_guard lock(c.mailbox_mutex);
    ++c.stats.dropped;
    return;
  }
  auto frame = std::make_shared<Frame>();
  frame->image = render(c, noise, detail::mixSeed(seed, detail::hashName(c.name) ^ c.sequence));
  frame->sequence = c.sequence;
  frame->timestamp = t;
  frame->format = PixelFormat::Mono8;
  frame->exposure_us = c.exposure_us;
  frame->gain_db = c.gain_db;
  frame->camera = c.name;
  c.frame_truth.emplace_back(c.sequence, truthJson(c));
  c.frame_truth.back().second["sequence"] = c.sequence;
  while (c.frame_truth.size() > 16) {
    c.frame_truth.pop_front();
  }
  c.pending.push_back(
      {std::move(frame), t + Duration{static_cast<std::int64_t>(std::llround(1e9 / c.fps))}});
}

void World::publishFrames(CameraState& c, Timestamp t) {
  while (!c.pending.empty() && c.pending.front().available <= t) {
    std::lock_guard lock(c.mailbox_mutex);
    if (c.mailbox) {
      ++c.stats.dropped;  // replaced before anyone took it
    }
    c.mailbox = std::move(c.pending.front().frame);
    c.pending.pop_front();
  }
}

Status World::advance(Timestamp t) {
  if (t < now) {
    return makeError(ErrorCode::InvalidArgument,
                     "SimWorld::advanceTo: t=" + std::to_string(t.count()) +
                         " ns is before now=" + std::to_string(now.count()) + " ns");
  }
  const std::int64_t dt_ns = std::max<std::int64_t>(1000, std::llround(dt_s * 1e9));
  advance_target = t;
  while (now < t) {
    Timestamp next{((now.count() / dt_ns) + 1) * dt_ns};
    next = std::min(next, t);
    for (auto& [_, c] : cameras) {
      if (c.disconnect_at && !c.disconnected && *c.disconnect_at > now) {
        next = std::min(next, *c.disconnect_at);
      }
      if (c.streaming) {
        next = std::min(next, frameTime(c, c.frame_index));
      }
      if (!c.pending.empty()) {
        next = std::min(next, c.pending.front().available);
      }
    }
    for (auto& [_, f] : forces) {
      next = std::min(next, forceTime(f, f.sample_index));
    }
    if (next <= now) {
      next = now + Duration{1};
    }
    // The step ends at next: what depends on time (the tools' drift and vibration) is taken there.
    const Timestamp from = now;
    now = next;
    step(toSeconds(next - from));
    for (auto& [_, c] : cameras) {
      if (c.disconnect_at && !c.disconnected && now >= *c.disconnect_at) {
        c.disconnected = true;
        c.disconnected_flag.store(true);
        c.streaming = false;
        c.pending.clear();
      }
      while (c.streaming && frameTime(c, c.frame_index) <= now) {
        exposeFrame(c);
      }
      publishFrames(c, now);
    }
    for (auto& [_, f] : forces) {
      while (forceTime(f, f.sample_index) <= now) {
        sampleForce(f, forceTime(f, f.sample_index));
        ++f.sample_index;
      }
    }
  }
  return {};
}

}  // namespace detail

// ---- SimWorld --------------------------------------------------------------------------------

SimWorld::SimWorld(std::unique_ptr<World> w) : m_w(std::move(w)) {}
SimWorld::~SimWorld() = default;

namespace {

SceneEmbryo readSceneEmbryo(ConfigReader er) {
  SceneEmbryo se;
  se.enabled = er.flag("enabled", false);
  EmbryoSpec& e = se.spec;
  e.x_um = er.num("x_um", 0, -1e5, 1e5);
  e.y_um = er.num("y_um", 0, -1e5, 1e5);
  e.diameter_um = er.num("diameter_um", 1400, 100, 5000);
  e.m_uN_s2_per_um = er.num("m_uN_s2_per_um", 0, 0, 1e6);
  e.b_uN_s_per_um = er.num("b_uN_s_per_um", 1.2, 0, 1e6);
  e.k1_uN_per_um = er.num("k1_uN_per_um", 5.9, 0, 1e6);
  e.k2_uN_per_um3 = er.num("k2_uN_per_um3", 4e-5, 0, 1e6);
  e.gripper_penetration = er.flag("gripper_penetration", false);
  e.penetration_max_um = er.num("penetration_max_um", 25, 0, 1e4);
  e.penetration_rate_per_s = er.num("penetration_rate_per_s", 0.05, 0, 1e3);
  e.relax_k_uN_per_um = er.num("relax_k_uN_per_um", 0.3, 0, 1e6);
  e.relax_tau_s = er.num("relax_tau_s", 4.0, 1e-3, 1e6);
  e.set_fraction = er.num("set_fraction", 0.1, 0, 0.9);
  e.chorion_modulus_MPa = er.num("chorion_modulus_MPa", 1.5, 0, 1e5);
  return se;
}

}  // namespace

Expected<SceneEmbryo> sceneEmbryoFromConfig(const nlohmann::json& simConfig) {
  if (!simConfig.is_null() && !simConfig.is_object()) {
    return makeError(ErrorCode::InvalidArgument, "sim=" + simConfig.dump() + " is not an object");
  }
  Status err;
  ConfigReader root(&simConfig, "sim", &err);
  SceneEmbryo se = readSceneEmbryo(root.child("scene").child("embryo"));
  if (!err) {
    return err;
  }
  return se;
}

Expected<std::shared_ptr<SimWorld>> SimWorld::create(const nlohmann::json& simConfig,
                                                     std::uint64_t seed) {
  if (!simConfig.is_null() && !simConfig.is_object()) {
    return makeError(ErrorCode::InvalidArgument, "sim=" + simConfig.dump() + " is not an object");
  }
  auto w = std::make_unique<World>();
  w->seed = seed;
  Status err;
  std::set<std::string> seen;
  ConfigReader root(&simConfig, "sim", &err, &seen);
  w->dt_s = root.num("physics_dt_s", 0.001, 1e-5, 0.01);
  w->noise = root.flag("noise", true);

  ConfigReader cams = root.child("cameras");
  for (const char* name : {"coarse", "fine", "side"}) {
    CameraState& c = w->cameras[name];
    c.name = name;
    (void)readCamera(cams.child(name), c, seed);
  }
  ConfigReader opt = root.child("optics");
  w->optics.wavelength_um = opt.num("wavelength_um", 0.55, 0.2, 2, false);
  w->optics.na_min = opt.num("na_at_min_zoom", 0.02, 0, 1.4, true);
  w->optics.na_max = opt.num("na_at_max_zoom", 0.25, 0, 1.4, true);
  w->optics.background_gray = opt.num("background_gray", 235, 1, 255);
  w->optics.light_nominal = opt.num("light_nominal", 0.8, 0, 1, true);
  w->optics.max_blur_px = opt.num("max_blur_px", 60, 1, 500);
  w->optics.flicker_fraction = opt.num("flicker_fraction", 0.01, 0, 0.5);
  w->optics.flicker_period_s = opt.num("flicker_period_s", 7, 0, 1e6, true);
  w->optics.flicker_phase_rad = detail::Rng(detail::mixSeed(seed, detail::hashName("flicker")))
                                    .uniform(0, 2 * std::numbers::pi);
  w->optics.field_curvature_um_per_mm2 = opt.num("field_curvature_um_per_mm2", 20, -1e4, 1e4);

  ConfigReader zr = root.child("zoom_focus");
  auto& zf = w->zf;
  zf.zoom_min = zr.num("zoom_min", 0.75, 0, 100, true);
  zf.zoom_max = zr.num("zoom_max", 11.25, 0, 100, true);
  zf.zoom = zf.zoom_target = zr.num("zoom", 3.0, zf.zoom_min, zf.zoom_max);
  zf.zoom_rate_per_s = zr.num("zoom_rate_per_s", 1.5, 0, 1000, true);
  zf.focus_min_um = zr.num("focus_min_um", -2000, -1e6, 1e6);
  zf.focus_max_um = zr.num("focus_max_um", 8000, -1e6, 1e6);
  zf.focus_um = zf.focus_target_um = zr.num("focus_um", 35, zf.focus_min_um, zf.focus_max_um);
  zf.focus_speed_um_s = zr.num("focus_speed_um_s", 1000, 0, 1e6, true);
  w->light = root.child("light").num("intensity", 0.8, 0, 1);

  ConfigReader sd = root.child("stage_defaults");
  ConfigReader st = root.child("stages");
  for (const char* name : {"probe", "gripper", "sample"}) {
    StageState& s = w->stages[name];
    s.name = name;
    (void)readStage(sd, st.child(name), s, std::string(name) == "sample", seed);
  }
  w->sample_offset_um = Eigen::Vector2d(w->stages["sample"].tool_offset_um.x(),
                                        w->stages["sample"].tool_offset_um.y());

  ConfigReader pr = root.child("probe");
  auto& pg = w->probe;
  pg.width_um = pr.num("width_um", 40, 0, 1e4, true);
  pg.taper_um = pr.num("taper_um", 60, 0, 1e4);
  pg.length_um = pr.num("length_um", 12000, 1, 1e5);
  pg.thickness_um = pr.num("thickness_um", 6, 0, 1e4, true);
  pg.azimuth_deg = pr.num("azimuth_deg", 200, -360, 360);
  pg.tilt_deg = pr.num("tilt_deg", 20, 0, 89);
  pg.contact_radius_um = pr.num("contact_radius_um", 3, 0, 1000);
  ConfigReader gr = root.child("gripper");
  auto& gg = w->gripper;
  gg.jaw_width_um = gr.num("jaw_width_um", 60, 0, 1e4, true);
  gg.jaw_length_um = gr.num("jaw_length_um", 8000, 0, 1e5, true);
  gg.jaw_height_um = gr.num("jaw_height_um", 60, 0, 1e4, true);
  gg.azimuth_deg = gr.num("azimuth_deg", -10, -360, 360);
  gg.opening_um = gr.num("opening_um", 200, 0, 1e4);

  ConfigReader cr = root.child("contact");
  auto& cp = w->contact;
  cp.stiffness_uN_per_um = cr.num("stiffness_uN_per_um", 5, 0, 1e6, true);
  cp.static_force_uN_per_um = cr.num("static_force_uN_per_um", 0.03, 0, 1e3);
  cp.kinetic_force_uN_per_um = cr.num("kinetic_force_uN_per_um", 0.018, 0, 1e3);
  if (cp.kinetic_force_uN_per_um > cp.static_force_uN_per_um) {
    cr.fail("kinetic_force_uN_per_um",
            "=" + formatNumber(cp.kinetic_force_uN_per_um) +
                " exceeds static_force_uN_per_um=" + formatNumber(cp.static_force_uN_per_um));
  }
  cp.probe_friction = cr.num("probe_friction", 0.3, 0, 5);
  cp.glass_stiffness_uN_per_um = cr.num("glass_stiffness_uN_per_um", 50, 0, 1e6, true);

  ConfigReader fr = root.child("force");
  Eigen::Vector3d back = probeBackDir(pg);
  double gaz = gg.azimuth_deg * kDeg;
  for (const char* name : {"probe", "gripper"}) {
    ForceState& f = w->forces[name];
    f.name = name;
    Eigen::Vector3d def = std::string(name) == "probe"
                              ? Eigen::Vector3d(-back)
                              : Eigen::Vector3d(-std::sin(gaz), std::cos(gaz), 0);
    (void)readForce(fr.child(name), f, def, seed);
  }

  // Scene (seeded): spheres, touching clusters, dust; optional embryo and calibration glass.
  ConfigReader sc = root.child("scene");
  double dia = sc.num("sphere_diameter_um", 70, 8, 70);
  double dia_sd = sc.num("sphere_diameter_sd_um", 0.03 * dia, 0, 10);
  int nsph = sc.integer("sphere_count", 12, 0, 500);
  int nclu = sc.integer("cluster_count", 2, 0, 50);
  int ndust = sc.integer("dust_count", 14, 0, 2000);
  const double dust_drift = sc.num("dust_drift_um_s", 0.3, 0, 1e3);
  auto area = sc.vec("area_um", {1100, 800}, 2);
  std::string glass = sc.text("calibration_glass", "none", {"none", "squares", "circles"});
  w->glass_pitch_um = sc.num("glass_pitch_um", 100, 1, 1e5);
  w->glass_feature_um = sc.num("glass_feature_um", 50, 0.5, 1e5);
  w->glass_kind = glass;
  {
    const SceneEmbryo se = readSceneEmbryo(sc.child("embryo"));
    if (se.enabled) {
      w->embryo = detail::EmbryoState{se.spec};
    }
  }

  ConfigReader flt = root.child("faults");
  ConfigReader fc = flt.child("cameras");
  for (auto& [name, c] : w->cameras) {
    ConfigReader one = fc.child(name.c_str());
    c.drop_rate = one.num("drop_rate", 0, 0, 1);
    c.disconnect_at = readTime(one, "disconnect_at_s");
  }
  ConfigReader fs = flt.child("stages");
  for (auto& [name, s] : w->stages) {
    ConfigReader one = fs.child(name.c_str());
    s.stall_at = readTime(one, "stall_at_s");
    s.error_at = readTime(one, "error_at_s");
  }
  ConfigReader ff = flt.child("force");
  for (auto& [name, f] : w->forces) {
    ConfigReader one = ff.child(name.c_str());
    f.saturate_at = readTime(one, "saturate_at_s");
    f.freeze_at = readTime(one, "freeze_at_s");
  }
  if (!err) {
    return err;
  }
  if (Status s = detail::checkUnknownKeys(simConfig, "sim", seen); !s) {
    return s;
  }

  detail::Rng rng(detail::mixSeed(seed, detail::hashName("scene")));
  auto overlaps = [&](const Eigen::Vector2d& p, double d, double gap) {
    if (w->embryo && (p - Eigen::Vector2d(w->embryo->spec.x_um, w->embryo->spec.y_um)).norm() <
                         0.5 * (w->embryo->spec.diameter_um + d) + gap) {
      return true;  // nothing under the embryo
    }
    for (const auto& s : w->spheres) {
      if ((s.p - p).norm() < 0.5 * (s.d_um + d) + gap) {
        return true;
      }
    }
    return false;
  };
  // Keep the probe's start clear so that the default scene starts without contact.
  Eigen::Vector2d tip0 = w->worldToSample(w->probeTipCommanded().head<2>());
  int id = 0;
  for (int c = 0; c < nclu; ++c) {
    for (int tries = 0; tries < 200; ++tries) {
      Eigen::Vector2d p(rng.uniform(-0.45, 0.45) * area[0], rng.uniform(-0.45, 0.45) * area[1]);
      double d0 = dia + dia_sd * rng.normal();
      double d1 = dia + dia_sd * rng.normal();
      double ang = rng.uniform(0, 2 * std::numbers::pi);
      Eigen::Vector2d q = p + 0.5 * (d0 + d1) * Eigen::Vector2d(std::cos(ang), std::sin(ang));
      if (overlaps(p, d0, 15) || overlaps(q, d1, 15) || (p - tip0).norm() < 150) {
        continue;
      }
      w->spheres.push_back({id++, p, d0});
      w->spheres.push_back({id++, q, d1});
      if (c % 2 == 1) {  // every other cluster has a third sphere
        double d2 = dia + dia_sd * rng.normal();
        double ang2 = ang + std::numbers::pi / 3;
        Eigen::Vector2d r2 = p + 0.5 * (d0 + d2) * Eigen::Vector2d(std::cos(ang2), std::sin(ang2));
        // Make it touch both: solve on the circle around p for contact with q approximately.
        if (!overlaps(r2, d2, 0.5)) {
          w->spheres.push_back({id++, r2, d2});
        }
      }
      break;
    }
  }
  for (int i = 0; i < nsph; ++i) {
    for (int tries = 0; tries < 200; ++tries) {
      Eigen::Vector2d p(rng.uniform(-0.5, 0.5) * area[0], rng.uniform(-0.5, 0.5) * area[1]);
      double d = dia + dia_sd * rng.normal();
      if (overlaps(p, d, 25) || (p - tip0).norm() < 150) {
        continue;
      }
      w->spheres.push_back({id++, p, d});
      break;
    }
  }
  for (int i = 0; i < ndust; ++i) {
    detail::DustState ds;
    ds.p = Eigen::Vector2d(rng.uniform(-1.5, 1.5) * area[0], rng.uniform(-1.5, 1.5) * area[1]);
    double size = std::exp(rng.uniform(std::log(2.0), std::log(18.0)));
    ds.a_um = size;
    ds.b_um = size * rng.uniform(0.3, 1.0);
    ds.angle_rad = rng.uniform(0, std::numbers::pi);
    ds.transmission = rng.uniform(0.25, 0.8);
    {
      const double ang = rng.uniform(0, 2 * std::numbers::pi);
      const double speed = dust_drift * rng.uniform(0.5, 1.5);
      ds.v_um_s = speed * Eigen::Vector2d(std::cos(ang), std::sin(ang));
    }
    if (rng.uniform() < 0.4) {  // an irregular speck: a second, overlapping lobe
      double ang = rng.uniform(0, 2 * std::numbers::pi);
      ds.lobe_offset = 0.8 * size * Eigen::Vector2d(std::cos(ang), std::sin(ang));
      ds.a2_um = size * rng.uniform(0.3, 0.8);
      ds.b2_um = ds.a2_um * rng.uniform(0.4, 1.0);
    }
    w->dust.push_back(ds);
  }
  // Normal table for camera noise: 4096 quantiles of N(0, 1), read at a random index per pixel
  // (i.i.d. draws from a fine discrete normal; the table stays in L1, so a frame costs ~1 ns/px).
  w->normal_table.resize(1u << 12);
  for (std::size_t i = 0; i < w->normal_table.size(); ++i) {
    double p = (static_cast<double>(i) + 0.5) / static_cast<double>(w->normal_table.size());
    w->normal_table[i] = static_cast<float>(std::sqrt(2.0) * inverseErf(2.0 * p - 1.0));
  }
  w->stepContacts(0.0);
  return std::shared_ptr<SimWorld>(new SimWorld(std::move(w)));
}

Status SimWorld::advanceTo(Timestamp t) {
  std::lock_guard lock(m_w->mutex);
  return m_w->advance(t);
}

Timestamp SimWorld::now() const {
  std::lock_guard lock(m_w->mutex);
  return m_w->now;
}

std::optional<Timestamp> SimWorld::nextFrameArrival(const std::string& camera) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end() || !it->second.streaming) {
    return std::nullopt;
  }
  const CameraState& c = it->second;
  for (const auto& p : c.pending) {
    if (p.available > m_w->now) {
      return p.available;
    }
  }
  const Duration period{static_cast<std::int64_t>(std::llround(1e9 / c.fps))};
  for (std::int64_t k = c.frame_index;; ++k) {
    const Timestamp t = m_w->frameTime(c, k) + period;
    if (t > m_w->now) {
      return t;
    }
  }
}

CameraTruth SimWorld::cameraTruth(const std::string& camera) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return {};
  }
  return m_w->truth(it->second);
}

std::optional<ImagePoint> SimWorld::project(const std::string& camera,
                                            const Eigen::Vector3d& world_um) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return std::nullopt;
  }
  return m_w->projectPx(it->second, world_um, true);
}

std::optional<ImagePoint> SimWorld::projectUnbounded(const std::string& camera,
                                                     const Eigen::Vector3d& world_um) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return std::nullopt;
  }
  return m_w->projectPx(it->second, world_um, false);
}

namespace detail {
std::vector<SphereTruth> sphereTruths(const World& w) {
  std::vector<SphereTruth> out;
  for (std::size_t i = 0; i < w.spheres.size(); ++i) {
    const auto& s = w.spheres[i];
    Eigen::Vector2d p = w.sampleToWorld(s.p);
    SphereTruth t{s.id, p.x(), p.y(), 0.5 * s.d_um, s.d_um, false};
    for (std::size_t j = 0; j < w.spheres.size(); ++j) {
      if (j != i && (w.spheres[j].p - s.p).norm() < 0.5 * (s.d_um + w.spheres[j].d_um) + 0.5) {
        t.in_cluster = true;
      }
    }
    out.push_back(t);
  }
  return out;
}
}  // namespace detail

std::optional<double> SimWorld::focusForUm(const std::string& camera,
                                           const Eigen::Vector3d& world_um) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end() || !it->second.top) {
    return std::nullopt;
  }
  // depthUm(p) = r3 . (p - (0, 0, f)) - curvature(p) = 0, the curvature independent of f.
  const Eigen::Vector3d r3 = m_w->rotation(it->second).row(2).transpose();
  const double at_zero = m_w->depthUm(it->second, world_um) + r3.z() * m_w->zf.focus_um;
  return at_zero / r3.z();
}

std::optional<Eigen::Vector3d> SimWorld::worldAtPixel(const std::string& camera, double u_px,
                                                      double v_px, double plane_um) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return std::nullopt;
  }
  const bool top = it->second.top;
  // The two free world axes: x and y on a top camera's plane z, x and z on the side camera's y.
  const int a = 0, b = top ? 1 : 2, fixed = top ? 2 : 1;
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  p(fixed) = plane_um;
  for (int iter = 0; iter < 20; ++iter) {
    auto q = m_w->projectPx(it->second, p, false);
    Eigen::Vector3d pa = p, pb = p;
    pa(a) += 1.0;
    pb(b) += 1.0;
    auto qa = m_w->projectPx(it->second, pa, false);
    auto qb = m_w->projectPx(it->second, pb, false);
    if (!q || !qa || !qb) {
      return std::nullopt;
    }
    Eigen::Matrix2d J;
    J << qa->u_px - q->u_px, qb->u_px - q->u_px, qa->v_px - q->v_px, qb->v_px - q->v_px;
    const Eigen::Vector2d r(u_px - q->u_px, v_px - q->v_px);
    if (r.norm() < 1e-6) {
      return p;
    }
    const Eigen::Vector2d d = J.inverse() * r;
    p(a) += d.x();
    p(b) += d.y();
  }
  return std::nullopt;
}

std::optional<double> SimWorld::probeAxisImageAngle(const std::string& camera) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return std::nullopt;
  }
  const double az = m_w->probe.azimuth_deg * M_PI / 180.0;
  const double tl = m_w->probe.tilt_deg * M_PI / 180.0;
  const Eigen::Vector3d back(std::cos(az) * std::cos(tl), std::sin(az) * std::cos(tl),
                             std::sin(tl));
  auto tip = m_w->projectPx(it->second, m_w->probe_tip_true, false);
  auto holder = m_w->projectPx(it->second, m_w->probe_tip_true + 200.0 * back, false);
  if (!tip || !holder) {
    return std::nullopt;
  }
  return std::atan2(tip->v_px - holder->v_px, tip->u_px - holder->u_px);
}

std::vector<SphereTruth> SimWorld::spheres() const {
  std::lock_guard lock(m_w->mutex);
  return detail::sphereTruths(*m_w);
}

Eigen::Vector3d SimWorld::probeTipUm() const {
  std::lock_guard lock(m_w->mutex);
  return m_w->probe_tip_true;
}

std::optional<ImagePoint> SimWorld::probeTipApex(const std::string& camera) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return std::nullopt;
  }
  return m_w->probeApexPx(it->second);
}

Eigen::Vector3d SimWorld::gripperCentreUm() const {
  std::lock_guard lock(m_w->mutex);
  return m_w->gripperCentre();
}

std::optional<ImagePoint> SimWorld::gripperSilhouetteCorner(const std::string& camera,
                                                            int side) const {
  Eigen::Vector3d c;
  detail::GripperGeom g;
  {
    std::lock_guard lock(m_w->mutex);
    if (!m_w->cameras.count(camera)) {
      return std::nullopt;
    }
    c = m_w->gripperCentre();
    g = m_w->gripper;
  }
  bool bad = false;
  auto px = [&](const Eigen::Vector3d& p) {
    const auto q = projectUnbounded(camera, p);
    if (!q) {
      bad = true;
      return Eigen::Vector2d(0.0, 0.0);
    }
    return Eigen::Vector2d(q->u_px, q->v_px);
  };
  const double az = g.azimuth_deg * kDeg;
  const Eigen::Vector3d back(std::cos(az), std::sin(az), 0.0);
  const Eigen::Vector3d open(-back.y(), back.x(), 0.0);
  const Eigen::Vector2d centre_px = px(c);
  const double sgn = side < 0 ? -1.0 : 1.0;
  // The jaw's bottom face (as renderGripper draws it: the outer edge of the end face starts 30 %
  // of a jaw width behind the inner corner); its silhouette is that outline swept by d, the image
  // of the jaw's height, so each edge moves out along its outward normal n by max(0, n . d). The
  // detector intersects its line fits of the inner edge and of the end face: the visible corner is
  // the intersection of those two moved lines.
  const Eigen::Vector3d inner =
      c + sgn * 0.5 * g.opening_um * open - Eigen::Vector3d(0, 0, 0.5 * g.jaw_height_um);
  const Eigen::Vector3d outer_end =
      inner + sgn * g.jaw_width_um * open + 0.3 * g.jaw_width_um * back;
  const Eigen::Vector2d p = px(inner);
  const Eigen::Vector2d d = px(inner + Eigen::Vector3d(0, 0, g.jaw_height_um)) - p;
  const Eigen::Vector2d along = (px(inner + 1000.0 * back) - p).normalized();
  const Eigen::Vector2d across = (px(outer_end) - p).normalized();
  Eigen::Vector2d n_inner(-along.y(), along.x());
  Eigen::Vector2d n_end(-across.y(), across.x());
  if (n_inner.dot(centre_px - p) < 0.0) {
    n_inner = -n_inner;  // outward: into the opening
  }
  if (n_end.dot(-along) < 0.0) {
    n_end = -n_end;  // outward: towards the tips
  }
  Eigen::Matrix2d a;
  a << n_inner.transpose(), n_end.transpose();
  const Eigen::Vector2d corner =
      a.inverse() * Eigen::Vector2d(n_inner.dot(p) + std::max(0.0, n_inner.dot(d)),
                                    n_end.dot(p) + std::max(0.0, n_end.dot(d)));
  if (bad) {
    return std::nullopt;
  }
  return ImagePoint{corner.x(), corner.y()};
}

std::optional<ImagePoint> SimWorld::gripperVisibleCentre(const std::string& camera) const {
  const auto a = gripperSilhouetteCorner(camera, -1);
  const auto b = gripperSilhouetteCorner(camera, 1);
  if (!a || !b) {
    return std::nullopt;
  }
  return ImagePoint{0.5 * (a->u_px + b->u_px), 0.5 * (a->v_px + b->v_px)};
}

double SimWorld::gripperOpeningUm() const {
  std::lock_guard lock(m_w->mutex);
  return m_w->gripper.opening_um;
}

ContactTruth SimWorld::contact() const {
  std::lock_guard lock(m_w->mutex);
  return m_w->contact_now;
}

std::vector<double> SimWorld::stageTruthUm(const std::string& stage) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->stages.find(stage);
  std::vector<double> out;
  if (it != m_w->stages.end()) {
    for (const auto& a : it->second.axes) {
      out.push_back(a.pos);
    }
  }
  return out;
}

double SimWorld::zoomNow() const {
  std::lock_guard lock(m_w->mutex);
  return m_w->zf.zoom;
}

double SimWorld::focusNowUm() const {
  std::lock_guard lock(m_w->mutex);
  return m_w->zf.focus_um;
}

nlohmann::json SimWorld::truthJson(const std::string& camera) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return nlohmann::json::object();
  }
  return m_w->truthJson(it->second);
}

nlohmann::json SimWorld::frameTruthJson(const std::string& camera, std::uint64_t sequence) const {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it != m_w->cameras.end()) {
    for (const auto& [seq, j] : it->second.frame_truth) {
      if (seq == sequence) {
        return j;
      }
    }
  }
  return nullptr;
}

cv::Mat SimWorld::renderNow(const std::string& camera, bool noise) {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return {};
  }
  return m_w->render(it->second, noise,
                     detail::mixSeed(detail::mixSeed(m_w->seed, m_w->render_now_calls++),
                                     detail::hashName("renderNow:" + camera) ^
                                         static_cast<std::uint64_t>(m_w->now.count())));
}

void SimWorld::setSpheres(const std::vector<SphereSpec>& spheres) {
  std::lock_guard lock(m_w->mutex);
  m_w->spheres.clear();
  int id = 0;
  for (const auto& s : spheres) {
    m_w->spheres.push_back({id++, Eigen::Vector2d(s.x_um, s.y_um), s.diameter_um});
  }
  m_w->sliding_prev.clear();
}

void SimWorld::clearDust() {
  std::lock_guard lock(m_w->mutex);
  m_w->dust.clear();
}

void SimWorld::setEmbryo(std::optional<EmbryoSpec> embryo) {
  std::lock_guard lock(m_w->mutex);
  if (embryo) {
    m_w->embryo = detail::EmbryoState{*embryo};
  } else {
    m_w->embryo.reset();
  }
}

Status SimWorld::setCalibrationGlass(const std::string& kind, double pitch_um, double feature_um) {
  if (kind != "none" && kind != "squares" && kind != "circles") {
    return makeError(ErrorCode::InvalidArgument, "setCalibrationGlass: kind=\"" + kind +
                                                     "\" is not one of none, squares, circles");
  }
  if (Status s = checkPositive("setCalibrationGlass", "pitch_um", pitch_um); !s) {
    return s;
  }
  if (Status s = checkInRange("setCalibrationGlass", "feature_um", feature_um, 1e-3, pitch_um);
      !s) {
    return s;
  }
  std::lock_guard lock(m_w->mutex);
  m_w->glass_kind = kind;
  m_w->glass_pitch_um = pitch_um;
  m_w->glass_feature_um = feature_um;
  return {};
}

Status SimWorld::placeStageUm(const std::string& stage, const std::vector<double>& position_um) {
  return placeStageUm(stage, position_um, {});
}

Eigen::Vector2d SimWorld::sampleToWorldUm(const Eigen::Vector2d& sample_um) const {
  std::lock_guard lock(m_w->mutex);
  return m_w->sampleToWorld(sample_um);
}

Status SimWorld::placeStageUm(const std::string& stage, const std::vector<double>& position_um,
                              const std::vector<int>& pressed) {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->stages.find(stage);
  if (it == m_w->stages.end()) {
    return unknownName("stage", stage);
  }
  auto& s = it->second;
  if (position_um.size() != s.axes.size()) {
    return makeError(ErrorCode::InvalidArgument,
                     "placeStageUm: " + std::to_string(position_um.size()) + " values for " +
                         std::to_string(s.axes.size()) + " axes");
  }
  for (std::size_t i = 0; i < s.axes.size(); ++i) {
    const auto& a = s.axes[i].info;
    if (Status st =
            checkInRange("placeStageUm " + stage, a.name, position_um[i], a.min_um, a.max_um);
        !st) {
      return st;
    }
  }
  if (!pressed.empty() && pressed.size() != s.axes.size()) {
    return makeError(ErrorCode::InvalidArgument, "placeStageUm: " + std::to_string(pressed.size()) +
                                                     " pressed sides for " +
                                                     std::to_string(s.axes.size()) + " axes");
  }
  for (std::size_t i = 0; i < s.axes.size(); ++i) {
    initAxis(s.axes[i], position_um[i]);
    if (!pressed.empty() && !s.axes[i].info.rotary) {
      s.axes[i].slide -= 0.5 * s.backlash_um * std::clamp(pressed[i], -1, 1);
    }
  }
  m_w->prev_probe_sample = m_w->worldToSample(m_w->probeTipCommanded().head<2>());
  m_w->stepContacts(0.0);
  return {};
}

Status SimWorld::placeProbeTipUm(const Eigen::Vector3d& world_um) {
  Eigen::Vector3d off;
  {
    std::lock_guard lock(m_w->mutex);
    off = m_w->stages.at("probe").tool_offset_um;
  }
  // The mechanics (lead-screw error, skew, drift, vibration) put the tip a little off the motor
  // positions: correct for them, a few fixed-point steps (each a fraction of a micrometre).
  Eigen::Vector3d p = world_um - off;
  for (int i = 0; i < 4; ++i) {
    if (Status s = placeStageUm("probe", {p.x(), p.y(), p.z()}); !s) {
      return s;
    }
    Eigen::Vector3d tip;
    {
      std::lock_guard lock(m_w->mutex);
      tip = m_w->probeTipCommanded();
    }
    p += world_um - tip;
  }
  return placeStageUm("probe", {p.x(), p.y(), p.z()});
}

Status SimWorld::setGripperOpeningUm(double opening_um) {
  if (Status s = checkInRange("setGripperOpeningUm", "opening_um", opening_um, 0, 5000); !s) {
    return s;
  }
  std::lock_guard lock(m_w->mutex);
  m_w->gripper.opening_um = opening_um;
  return {};
}

void SimWorld::setNoise(bool enabled) {
  std::lock_guard lock(m_w->mutex);
  m_w->noise = enabled;
}

void SimWorld::setToolsVisible(bool visible) {
  std::lock_guard lock(m_w->mutex);
  m_w->tools_visible = visible;
}

Status SimWorld::setFrameDropRate(const std::string& camera, double rate) {
  if (Status s = checkInRange("setFrameDropRate", "rate", rate, 0, 1); !s) {
    return s;
  }
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return unknownName("camera", camera);
  }
  it->second.drop_rate = rate;
  return {};
}

Status SimWorld::disconnectCameraAt(const std::string& camera, Timestamp t) {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return unknownName("camera", camera);
  }
  it->second.disconnect_at = t;
  return {};
}

Status SimWorld::reconnectCamera(const std::string& camera) {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->cameras.find(camera);
  if (it == m_w->cameras.end()) {
    return unknownName("camera", camera);
  }
  detail::CameraState& c = it->second;
  c.disconnect_at.reset();
  c.disconnected = false;
  c.streaming = false;
  c.disconnected_flag.store(false);
  return {};
}

Status SimWorld::stallStageAt(const std::string& stage, Timestamp t) {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->stages.find(stage);
  if (it == m_w->stages.end()) {
    return unknownName("stage", stage);
  }
  it->second.stall_at = t;
  return {};
}

Status SimWorld::failStageAt(const std::string& stage, Timestamp t) {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->stages.find(stage);
  if (it == m_w->stages.end()) {
    return unknownName("stage", stage);
  }
  it->second.error_at = t;
  return {};
}

Status SimWorld::saturateForceAt(const std::string& sensor, Timestamp t) {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->forces.find(sensor);
  if (it == m_w->forces.end()) {
    return unknownName("force sensor", sensor);
  }
  it->second.saturate_at = t;
  return {};
}

Status SimWorld::freezeForceAt(const std::string& sensor, Timestamp t) {
  std::lock_guard lock(m_w->mutex);
  auto it = m_w->forces.find(sensor);
  if (it == m_w->forces.end()) {
    return unknownName("force sensor", sensor);
  }
  it->second.freeze_at = t;
  return {};
}

}  // namespace umanip::sim
