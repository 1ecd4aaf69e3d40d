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
};

Status checkContactHeightConfig(const ContactHeightConfig& c);

struct ContactHeightResult {
  double target_um = 0.0;     ///< the height above the glass wanted
  double height_um = 0.0;     ///< the last measured (or, unverified, predicted) height
  double z_um = 0.0;          ///< stage z there
  double px_per_um = 0.0;     ///< the side view's scale along z
  double equator_v_px = 0.0;  ///< the spheres' equator in the side view at the tip's column
  int spheres = 0;            ///< spheres that stood alone in the side view
  int moves = 0;              ///< moves down to the height (1)
  bool verified = false;      ///< the last height was measured (not predicted from the encoders)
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
    double z_sum = 0.0;
    int n = 0;
    double last_frame_t = -1.0;
  };
  Step fail(Step s, const std::string& why);
  void moveZ(double z_um, Step& s, const TaskContext& ctx);
  /// The spheres' equator in the side view (v at column u = a + b u) from the newest side frame.
  Status findEquator(const TaskContext& ctx, Step& s);
  double heightOf(const Eigen::Vector2d& tip) const;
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
  int m_station = 0;  ///< 0 where it started, 1 after the step up, 2 at the height
  Eigen::Vector2d m_tip0 = Eigen::Vector2d::Zero();
  double m_z0 = 0.0;
  Eigen::Vector2d m_dir = Eigen::Vector2d::Zero();  ///< image px per um of stage z
  double m_scale = 0.0;                             ///< |m_dir|
  double m_eq_a = 0.0, m_eq_b = 0.0;                ///< the equator: v = a + b u
  int m_spheres = 0;
  int m_moves = 0;
  bool m_relifted = false;
  double m_tip_u = 0.0;
  double m_predicted_um = 0.0;
  std::optional<ContactHeightResult> m_result;
};

}  // namespace umanip
