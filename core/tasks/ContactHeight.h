// SPDX-License-Identifier: GPL-3.0-or-later
// The z movement of the thesis's pattern algorithm (3.3.1: "the side camera determines the optimal
// z position by processing the sample stage scene and the probe is moved to the determined contact
// point"): the probe tip brought to a height above the glass at which it pushes a sphere through
// its centre, from the side view alone (the truth firewall), with no stored side calibration.
//  1. The tip in the side view (the perception's raw detections, averaged over fresh frames once
//     the stage is still, after a move up that takes up the z axis's play), then again after a
//     step up of step_um: the image displacement per um of
//     stage z (the side view's scale and the image direction of z; the step is up, away from the
//     spheres, whatever the height).
//  2. The spheres on the glass in the side view (vision::detectSpheres at the radius that scale
//     gives): their centres lie at the spheres' equator, a radius above the glass. Spheres that
//     overlap in the side view are refused by the detector; the ones that stand alone are enough
//     (their median image height; with two spread apart, the line through them follows the
//     camera's roll).
//     A tip found lower than clear_um above the spheres' tops is lifted and measured again (the
//     side view's tip is not trusted among the rings).
//  2b. With the spheres' places from the top view (spheres_xy_um: each sphere's centre less the
//     tip's, in stage x-y), the probe, clear of the tops, steps along stage x and then y
//     (lateral_step_um each) and back: the side view's response to x and y. A sphere nearer to
//     or farther from the side camera than the tip shows its equator higher or lower by the
//     camera's tilt (on the shipped plant about 0.01 um per um of depth: 7 um for a sphere 700 um
//     deeper at 1x); each side-view sphere matched to a top-view one (by its predicted column) is
//     read with its own offset taken out, and the height is the median over them (a side-view
//     sphere at a column several top-view spheres share is read with their mean offset, only
//     when no other matches). Without a match, or without the top view's spheres, the equator
//     line of 2 (the roll alone).
//  3. One move to height_um above the glass along z, then the tip measured again, for the record:
//     within tolerance_um of the prediction it is the height found (verified), else (the tip lost
//     or locked onto a ring) the height rests on the measured scale and the encoders, and the
//     result says so. Nothing moves on a reading taken among the spheres.
// Engine thread only (stepped by PatternTask).
#pragma once

#include <map>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/engine/Task.h"
#include "core/vision/Spheres.h"

namespace umanip {

struct ContactHeightConfig {
  std::string stage = "probe";
  std::string camera = "side";
  std::string feature = "probe_tip_side";
  double sphere_diameter_um = 70.0;
  /// The tip's height above the glass wanted (um; <= 0: half the diameter, the sphere's equator,
  /// where a push goes through its centre).
  double height_um = 0.0;
  /// The check at the height agrees within this (<= 0: a tenth of the diameter).
  double tolerance_um = 0.0;
  double clear_um = 10.0;  ///< the scale is measured with the tip this far above the spheres' tops
  double step_um = 40.0;   ///< the scale's step up
  /// A move up by this first, beyond the z axis's play, so the scale's step starts with the
  /// slide already pressed upward (a reversal inside the step shortened it by the play: the
  /// scale came out 4 % low and the tip 6 um low on the shipped plant's 2 um backlash).
  double take_up_um = 5.0;
  int frames = 3;          ///< fresh detections averaged per measurement
  double settle_um = 0.3;  ///< a move is done when the stage is this close to its target
  /// After the stage stood still, the tip must be found within this, else (after the first
  /// move) the height rests on the encoders.
  double find_timeout_s = 1.5;
  double timeout_s = 30.0;
  vision::SphereDetectorParams detector;  ///< expected_radius_px is set from the scale
  /// The spheres the top view sees, each centre less the tip's in stage x-y (um); empty: the
  /// side view's tilt is not measured (step 2b).
  std::vector<Eigen::Vector2d> spheres_xy_um;
  double lateral_step_um = 200.0;  ///< the steps along x and y of 2b
  /// The tip this far above the spheres' tops for the lateral steps (lifted there first).
  double lateral_clear_um = 20.0;
};

Status checkContactHeightConfig(const ContactHeightConfig& c);

struct ContactHeightResult {
  double target_um = 0.0;     ///< the height above the glass wanted
  double height_um = 0.0;     ///< the last measured (or, unverified, predicted) height
  double z_um = 0.0;          ///< stage z there
  double px_per_um = 0.0;     ///< the side view's scale along z
  double equator_v_px = 0.0;  ///< the spheres' equator in the side view at the tip's column
  int spheres = 0;            ///< spheres that stood alone in the side view
  int matched = 0;  ///< of those, matched to the top view's and read with their depth (2b)
  /// Of those, at a column shared by several top-view spheres (read with their mean depth).
  int matched_shared = 0;
  /// The z step's image disagreed with the x step's (a misread tip): the scale and z's image
  /// direction are the x step's, turned a right angle.
  bool z_from_x = false;
  /// The side view's image px per um of stage x and y (2b; zero when not measured).
  Eigen::Vector2d side_px_per_um_x = Eigen::Vector2d::Zero();
  Eigen::Vector2d side_px_per_um_y = Eigen::Vector2d::Zero();
  int moves = 0;          ///< moves down to the height (1)
  bool verified = false;  ///< the last height was measured (not predicted from the encoders)
  std::string note;
  nlohmann::json json() const;
};

class ContactHeightSeek {
 public:
  explicit ContactHeightSeek(ContactHeightConfig config) : m_config(std::move(config)) {}

  enum class State { Running, Done, Failed };
  struct Step {
    State state = State::Running;
    std::string message;
    std::vector<StageCommand> commands;
    std::vector<Overlay> overlays;
    std::map<std::string, double> telemetry;  ///< each measurement's height (um above the glass)
  };
  /// The first call reads where the stage is and begins.
  Step step(const TaskContext& ctx);
  const std::optional<ContactHeightResult>& result() const noexcept { return m_result; }

 private:
  enum class Phase { Start, Moving, Measuring, Done };
  struct Acc {
    Eigen::Vector2d tip_sum = Eigen::Vector2d::Zero();
    Eigen::Vector3d xyz_sum = Eigen::Vector3d::Zero();  ///< the stage at each frame
    int n = 0;
    double last_frame_t = -1.0;
  };
  Step fail(Step s, const std::string& why);
  void moveZ(double z_um, Step& s, const TaskContext& ctx);
  /// To (x, y, z) in stage um, the axes beyond z left where they are.
  void moveTo(const Eigen::Vector3d& xyz, Step& s, const TaskContext& ctx);
  /// Whether the stage may go to xyz (the soft limits).
  bool allowed(const Eigen::Vector3d& xyz, const TaskContext& ctx) const;
  /// Step 2b's height of the tip measured at station 1 (m_tip1), or nullopt without a match.
  std::optional<double> heightFromDepths(Step& s);
  /// After station 1 (and 2b): the one move down, from m_h_ref measured with the stage at z_ref.
  Step descend(const TaskContext& ctx, Step s, double z_ref);
  /// The spheres' equator in the side view (v at column u = a + b u) from the newest side frame.
  Status findEquator(const TaskContext& ctx, Step& s);
  /// The height above the glass of a tip at image point tip, the stage at m_xyz1's x-y: from the
  /// equator line of step 2.
  double heightOf(const Eigen::Vector2d& tip) const;
  /// The same from the reference measurement (m_tip_ref, m_h_ref) and the scale along z.
  double heightFromRef(const Eigen::Vector2d& tip) const;
  Step measured(const TaskContext& ctx, Step s);
  ContactHeightResult resultAt(double z_um, double u_px) const;
  double targetUm() const;
  double toleranceUm() const;

  ContactHeightConfig m_config;
  Phase m_phase = Phase::Start;
  Timestamp m_t0{0};
  Timestamp m_still_since{0};
  std::vector<double> m_target;
  std::optional<std::vector<double>> m_last_pos;
  double m_settled_t_s = 0.0;
  Acc m_acc;
  /// 0 where it started, 1 after the step up, 2 at the height; 3 and 4 after the lateral steps
  /// along x and y, 5 on the way back over the start (not measured).
  int m_station = 0;
  Eigen::Vector2d m_tip0 = Eigen::Vector2d::Zero();
  double m_z0 = 0.0;
  Eigen::Vector2d m_dir = Eigen::Vector2d::Zero();  ///< image px per um of stage z
  double m_scale = 0.0;                             ///< |m_dir|
  double m_eq_a = 0.0, m_eq_b = 0.0;                ///< the equator: v = a + b u
  int m_spheres = 0;
  int m_moves = 0;
  bool m_relifted = false;
  double m_tip_u = 0.0;
  // Step 2b.
  Eigen::Vector3d m_xyz1 = Eigen::Vector3d::Zero();  ///< the stage at station 1
  Eigen::Vector2d m_tip1 = Eigen::Vector2d::Zero();  ///< the side view's tip there
  double m_h1 = 0.0;                                 ///< its height from the equator line
  Eigen::Vector3d m_xyz3 = Eigen::Vector3d::Zero();  ///< the stage after the x step
  Eigen::Vector2d m_tip3 = Eigen::Vector2d::Zero();  ///< the side view's tip there
  std::vector<Eigen::Vector2d> m_side_spheres;       ///< side-view centres (findEquator's)
  /// The last measurement before the move down, and the tip's height there (above the glass).
  Eigen::Vector2d m_tip_ref = Eigen::Vector2d::Zero();
  double m_h_ref = 0.0;
  Eigen::Vector2d m_dir_x = Eigen::Vector2d::Zero(), m_dir_y = Eigen::Vector2d::Zero();
  int m_matched = 0;
  int m_matched_shared = 0;
  bool m_z_from_x = false;
  double m_predicted_um = 0.0;
  std::optional<ContactHeightResult> m_result;
};

}  // namespace umanip
