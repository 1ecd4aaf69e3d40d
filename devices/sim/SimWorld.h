// SPDX-License-Identifier: GPL-3.0-or-later
// The simulated workstation (issue 3): one SimWorld holds the physics (stages, contacts, embryo,
// force sensors), the optics (three cameras, zoom/focus, backlight) and the faults, and is the
// ground truth every algorithm of core/ is measured against. It is an independent implementation:
// it never calls core/ (DESIGN.md).
//
// World frame: micrometres, x-y in the sample plane, z up, the glass surface at z = 0.
//
// Camera model (thesis 4.7, 4.10, 4.11), ONE convention for the whole project:
//   objective frame   p_o = R p_w + (tx, ty, *)       R = Rz(alpha) * Ry(beta) * Rx(gamma)
//                     (exactly the matrix printed under (4.7): alpha turns about the optical axis,
//                     beta and gamma tilt it; angles in degrees in configs and truth)
//   weak perspective  (u', v') = M (x_o, y_o)          undistorted sensor coordinates in um,
//                                                       relative to the image centre
//   radial distortion u' = u (1 + kappa1 r^2), v' = v (1 + kappa1 r^2), r^2 = u^2 + v^2, where
//                     (u, v) are the distorted (observed) sensor coordinates in um (DESIGN errata)
//   pixels            u_px = cx + u / pixel_um, v_px = cy + v / pixel_um, cx = (width - 1) / 2,
//                     cy = (height - 1) / 2: pixel centres sit at integer coordinates, so the
//                     intensity centroid of a blob is directly comparable with project().
//   depth             d = r3 . (p_w - f_w) along the optical axis from the focal plane; f_w is
//                     (0, 0, focus_z_um) for the top cameras and (0, focus_z_um, 0) for the side
//                     camera (CameraTruth::focus_z_um then holds the world y in focus).
// Defaults: top cameras near R = I (image u along world +x, v along world +y); the side camera
// looks along world y at the x-z plane with gamma = -90.6, alpha = 180.4 (an upright image: world
// +z is up in the image, world +x to the left), cf. table 5.5's gamma near -90.
//
// Time: the world only moves when advanceTo(t) is called (lockstep with a ManualClock, or paced by
// a SteadyClock in the GUI). A frame's timestamp is its mid-exposure time; it is published to the
// camera's mailbox one frame period later.
//
// Thread safety: every SimWorld method locks the world's mutex and may be called from any thread;
// advanceTo renders frames under that lock, so callers other than the engine should expect to wait
// a few milliseconds. The devices of SimWorkstation follow the threading rules of devices/api.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <opencv2/core/mat.hpp>

#include "devices/api/Clock.h"
#include "devices/api/Status.h"
#include "devices/api/Workstation.h"

namespace umanip::sim {

/// True parameters of one simulated camera, now.
struct CameraTruth {
  std::string name;
  int width = 0, height = 0;
  double pixel_um = 0;  ///< sensor cell
  double M = 0;         ///< total magnification now (fine: 1.2*zoom; changes while zooming)
  double kappa1_per_um2 = 0, alpha_deg = 0, beta_deg = 0, gamma_deg = 0, tx_um = 0, ty_um = 0;
  double focus_z_um = 0;  ///< world z in focus (side camera: world y in focus)
  double na = 0;          ///< numerical aperture now
  double dof_um = 0;      ///< depth of field lambda/NA^2 + e/(M NA)
  double um_per_px = 0;   ///< pixel_um / M: object-space size of one pixel
};

struct SphereTruth {
  int id = 0;
  double x_um = 0, y_um = 0, z_um = 0;  ///< centre (z = radius: resting on the glass)
  double diameter_um = 0;
  bool in_cluster = false;  ///< touches another sphere
};

struct ImagePoint {
  double u_px = 0, v_px = 0;
};

/// A sphere to place (sample-stage frame = world frame while the sample stage is at its start).
struct SphereSpec {
  double x_um = 0, y_um = 0;
  double diameter_um = 70;
};

/// Contact state of the probe, for tests and the truth JSON.
struct ContactTruth {
  int sphere_id = -1;           ///< sphere touched by the probe, or -1
  double probe_force_uN = 0;    ///< true force along the probe sensor axis (before noise)
  double gripper_force_uN = 0;  ///< true force along the gripper sensor axis
  bool probe_on_glass = false;  ///< the tip is pressed on the glass
  double embryo_indentation_um = 0;
  double embryo_force_uN = 0;            ///< F = m x'' + b x' + k1 x + k2 x^3 now
  double embryo_velocity_um_s = 0;       ///< x' (from the stages' state, not differences)
  double embryo_acceleration_um_s2 = 0;  ///< x''
  double embryo_peak_force_uN = 0;       ///< the largest F since setEmbryo (every physics step)
  /// The membrane's permanent set: the rest surface has moved this far inward (5.2's offset).
  double embryo_set_um = 0;
  /// The relaxing (Maxwell) branch's force now (part of embryo_force_uN).
  double embryo_relaxation_force_uN = 0;
  /// The Hertz onset length of the indenter on the chorion (0: the ideal linear onset).
  double embryo_onset_um = 0;
};

/// Zebrafish embryo (thesis 4.4, 5.2.3): chorion sphere; membrane force model parameters.
struct EmbryoSpec {
  double x_um = 0, y_um = 0;  ///< centre in the sample frame; z = radius
  double diameter_um = 1400;
  double m_uN_s2_per_um = 0.0;  ///< m of F = m x'' + b x' + k1 x + k2 x^3
  double b_uN_s_per_um = 1.2;
  double k1_uN_per_um = 5.9;
  double k2_uN_per_um3 = 4e-5;
  bool gripper_penetration = false;  ///< held-embryo drift x*(t) = x(t) - max (1 - e^-rate t)
  double penetration_max_um = 25;
  double penetration_rate_per_s = 0.05;
  // Where the membrane is not model (4.40) (issue 11 item 4; resources/configs/SOURCES.md). On by
  // default: modelOnly() is the pure (4.40) embryo, for tests that recover known parameters.
  /// A relaxing branch in parallel (standard linear solid): a spring of this stiffness in series
  /// with a dashpot of time constant relax_tau_s. 0: none.
  double relax_k_uN_per_um = 0.3;
  double relax_tau_s = 4.0;
  /// Permanent set: the rest surface moves inward by this fraction of the largest indentation
  /// so far, so the unloading reaches zero force before the probe is back at contact. 0: none.
  double set_fraction = 0.1;
  /// Chorion's Young's modulus for the Hertz-like contact onset of the probe's rounded tip
  /// (probe.contact_radius_um) on the shell: F = k1 x sqrt(x / (x + x0)), x0 from Hertz's
  /// (4/3) E* sqrt(R_eff) x^1.5 meeting k1 x. 0: the ideal onset (k1 x from the first um).
  double chorion_modulus_MPa = 1.5;

  /// The embryo that is model (4.40) exactly: no relaxation, set or geometric onset.
  static EmbryoSpec modelOnly() {
    EmbryoSpec e;
    e.relax_k_uN_per_um = 0;
    e.set_fraction = 0;
    e.chorion_modulus_MPa = 0;
    return e;
  }
};

/// The embryo of a sim config (its "sim" object): scene.embryo with the defaults of
/// resources/configs/workstation.sim.json for missing keys, and whether it is enabled. The same
/// reader SimWorld::create uses, so an experiment that sets up its own embryo builds the one the
/// config describes. Bad values are refused with the key and the value.
struct SceneEmbryo {
  EmbryoSpec spec;
  bool enabled = false;
};
Expected<SceneEmbryo> sceneEmbryoFromConfig(const nlohmann::json& simConfig);

namespace detail {
struct World;
}

/// The single source of truth; all sim devices share one.
class SimWorld {
 public:
  /// simConfig: the "sim" object of the workstation config (missing keys take the defaults of
  /// resources/configs/workstation.sim.json). Bad values are refused with the key and the value.
  static Expected<std::shared_ptr<SimWorld>> create(const nlohmann::json& simConfig,
                                                    std::uint64_t seed);
  ~SimWorld();
  SimWorld(const SimWorld&) = delete;
  SimWorld& operator=(const SimWorld&) = delete;

  /// Runs physics (stages, contacts, sensors) up to t and renders the frames whose exposure
  /// times fall in (now, t]. A t before now() is refused (InvalidArgument).
  Status advanceTo(Timestamp t);
  Timestamp now() const;
  /// When the camera's next frame is published to its mailbox (strictly after now): the frame in
  /// flight, else the next one to expose (mid-exposure plus one period). nullopt for an unknown
  /// camera or one that does not stream. A frame lost on the wire (drop_rate) is not foreseen.
  std::optional<Timestamp> nextFrameArrival(const std::string& camera) const;

  // ---- ground truth ----
  CameraTruth cameraTruth(const std::string& camera) const;  ///< "coarse" | "fine" | "side"
  /// Image point of a world point, or nullopt when it falls outside the image (or unknown camera).
  std::optional<ImagePoint> project(const std::string& camera,
                                    const Eigen::Vector3d& world_um) const;
  /// Same, without the image-bounds test.
  std::optional<ImagePoint> projectUnbounded(const std::string& camera,
                                             const Eigen::Vector3d& world_um) const;
  /// The world point a camera sees at pixel (u_px, v_px) on a plane: z = plane_um for the top
  /// cameras, y = plane_um for the side camera (Gauss-Newton on the projection, distortion
  /// included). nullopt for an unknown camera or when it does not converge. Experiments use it
  /// to set up a scene where the view shows it (a probe tip at the image centre).
  std::optional<Eigen::Vector3d> worldAtPixel(const std::string& camera, double u_px, double v_px,
                                              double plane_um) const;
  /// The probe's direction in a camera's image, from its holder towards its tip (rad; u right,
  /// v down): the truth of where a tip detector's "ahead" is.
  std::optional<double> probeAxisImageAngle(const std::string& camera) const;
  std::vector<SphereTruth> spheres() const;
  /// The focus drive position at which a top camera sees world_um at zero depth (in focus):
  /// r3 . (p - (0, 0, f)) = 0, r3 the optical axis. nullopt for the side camera (fixed focus) or
  /// an unknown camera.
  std::optional<double> focusForUm(const std::string& camera,
                                   const Eigen::Vector3d& world_um) const;
  Eigen::Vector3d probeTipUm() const;  ///< world position of the probe tip (as deflected)
  /// Where a camera sees the probe's tip: the end of the probe's silhouette along its image axis.
  /// probeTipUm() is the tip of the probe's lower face (the point that touches the glass); the
  /// probe is thickness_um thick, and in a slightly tilted camera the tip of its upper face can
  /// project a fraction of a pixel farther out. The visible one is what an image-based detector
  /// measures, so it is the truth for tip detection and image-based servoing. Truth JSON:
  /// probe_tip.apex_u_px / apex_v_px. nullopt for an unknown camera.
  std::optional<ImagePoint> probeTipApex(const std::string& camera) const;
  Eigen::Vector3d gripperCentreUm() const;  ///< centre of the gripper opening
  /// Where a camera sees the centre of the gripper's opening: the midpoint of the jaws' inner tip
  /// corners on their SILHOUETTES (the rendered jaws are prisms jaw_height_um tall with a slanted
  /// end face; under the tilted camera each outline edge moves out by the image of the height
  /// where it faces that way), as probeTipApex is for the probe. gripperCentreUm() is the opening's
  /// centre at mid-height; at 4x the two are about 0.6 px apart. The truth for image-based
  /// servoing of the gripper. nullopt for an unknown camera.
  std::optional<ImagePoint> gripperVisibleCentre(const std::string& camera) const;
  /// The inner tip corner of one jaw's silhouette (side -1 / +1: the jaw on the -open / +open side
  /// of the centre) in a camera, of which gripperVisibleCentre is the midpoint.
  std::optional<ImagePoint> gripperSilhouetteCorner(const std::string& camera, int side) const;
  double gripperOpeningUm() const;
  ContactTruth contact() const;
  /// The true (noise-free) stage position per axis, in the stage's own coordinates.
  std::vector<double> stageTruthUm(const std::string& stage) const;
  double zoomNow() const;
  double focusNowUm() const;
  /// The snapshot --truth JSON of the current state (issue 3's schema, plus contact and tools).
  nlohmann::json truthJson(const std::string& camera) const;
  /// The truth JSON of a streamed frame at its mid-exposure time (what the frame shows, not
  /// what the world is now), for the last 16 frames of a camera; null when unknown or too old.
  nlohmann::json frameTruthJson(const std::string& camera, std::uint64_t sequence) const;
  /// Renders the current state (tests, snapshot). Empty Mat for an unknown camera. Every call draws
  /// fresh noise (like a camera), deterministic for the seed and the sequence of calls.
  cv::Mat renderNow(const std::string& camera, bool noise);

  // ---- scene control (tests and experiments) ----
  /// Replaces every sphere (ids 0..n-1 in order); no dust or cluster is added.
  void setSpheres(const std::vector<SphereSpec>& spheres);
  void clearDust();
  void setEmbryo(std::optional<EmbryoSpec> embryo);
  /// "none" | "squares" | "circles": lithographic calibration glass on the sample (4.2.1).
  Status setCalibrationGlass(const std::string& kind, double pitch_um, double feature_um);
  /// Teleports a stage (no dynamics; the stage is at rest on that target). Limits are checked.
  Status placeStageUm(const std::string& stage, const std::vector<double>& position_um);
  /// The same with each axis's slide pressed as after a move (issue 11's backlash): pressed[i] +1
  /// as after a move up (the slide half the play below the motor), -1 after a move down, 0 centred
  /// in the play (what the plain overload does). Empty: all 0.
  Status placeStageUm(const std::string& stage, const std::vector<double>& position_um,
                      const std::vector<int>& pressed);
  /// Where a point of the sample (the glass, um in the sample frame) is in the world now, through
  /// the sample stage's true slide (its mechanics included): the truth a glass grid is scored on.
  Eigen::Vector2d sampleToWorldUm(const Eigen::Vector2d& sample_um) const;
  /// Teleports the probe so that its tip is at world_um (placeStageUm on "probe").
  Status placeProbeTipUm(const Eigen::Vector3d& world_um);
  Status setGripperOpeningUm(double opening_um);
  /// Noise in camera frames and force samples (on by default).
  void setNoise(bool enabled);
  /// Probe/gripper tools drawn in the frames (tests of an isolated sphere hide them).
  void setToolsVisible(bool visible);

  // ---- faults on demand (same meaning as the "faults" config object) ----
  Status setFrameDropRate(const std::string& camera, double rate);
  Status disconnectCameraAt(const std::string& camera, Timestamp t);
  /// The camera's cable plugged in again: a disconnected camera can be configured again (its
  /// device reopened); the stream stays off until the device starts it.
  Status reconnectCamera(const std::string& camera);
  Status stallStageAt(const std::string& stage, Timestamp t);
  Status failStageAt(const std::string& stage, Timestamp t);
  Status saturateForceAt(const std::string& sensor, Timestamp t);
  Status freezeForceAt(const std::string& sensor, Timestamp t);

  /// Internal state shared with the sim devices (devices/sim only).
  detail::World& impl() { return *m_w; }

 private:
  explicit SimWorld(std::unique_ptr<detail::World> w);
  std::unique_ptr<detail::World> m_w;
};

struct SimWorkstation {
  Workstation devices;  ///< cameras "coarse","fine","side", stages "probe","gripper","sample",
                        ///< force "probe","gripper", zoomFocus, light; clock; advanceTo
  std::shared_ptr<SimWorld> world;
};

/// Builds, configures and activates every simulated device. `clock` drives time: a ManualClock for
/// lockstep headless runs, a SteadyClock for the GUI; in both cases the owner calls
/// devices.advanceTo(clock->now()) once per tick, and camera frames, stage motion and force
/// samples appear as simulated time passes. Cameras are streaming when this returns.
/// workstationConfig: the whole config; its "sim" object configures the world.
Expected<SimWorkstation> makeSimWorkstation(const nlohmann::json& workstationConfig,
                                            std::uint64_t seed, std::shared_ptr<Clock> clock);

}  // namespace umanip::sim
