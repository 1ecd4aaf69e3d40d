// SPDX-License-Identifier: GPL-3.0-or-later
// Pushing one microsphere to an image point with the probe (thesis 3.3.1 steps 5-8, 5.1.2). The
// stage<->image mapping is the calibrated image-to-stage Jacobian (camera, stage) anchored at the
// tracked probe tip once the stage stands still (a frame exposed while it moved pairs the image
// with an encoder position interpolated between ticks, off by up to a micrometre or two); spheres
// are detected in the camera's frames and planned around in stage micrometres (core/planning). The
// task then pushes leg by leg: the probe follows the planned collision-free path to the approach
// point (straight velocity segments, so the stage moves on the planned lines), pushes slowly along
// the push line while watching the force (above force_limit_uN: stop and fail), backs off so the
// sphere is seen apart from the probe, detects the sphere near where it should be and replans from
// where it really is, until its centre is within tolerance_um of the target; then lifts the probe.
// The mapping follows the engine's Jacobian every step (ImageStageMap): through a zoom change the
// probe keeps to its planned stage lines, and the image is read again once the new Jacobian is in.
// Sphere centres and the probe's points stay in the camera's view (the planner's workspace).
// Closed loop while pushing: every new frame the sphere is detected in a small ROI round where the
// push line puts it; when its centre has left the line by more than line_tolerance_um (contact
// off centre, adhesion, a rolling sphere), the push is abandoned there: the probe backs off, the
// sphere is measured and the push replanned from where it is. Engine thread only.
#pragma once

#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/engine/Task.h"
#include "core/planning/PushPlanner.h"
#include "core/tasks/ImageStageMap.h"
#include "core/tasks/StationVisit.h"
#include "core/vision/Spheres.h"

namespace umanip {

struct PushTaskConfig {
  std::string camera = "fine";
  std::string stage = "probe";
  std::string feature = "probe_tip";  ///< the tracked tip that anchors the mapping at start
  std::string force_sensor = "probe";
  PointPx sphere_px;  ///< roughly where the sphere to push is
  /// Spheres the caller knows of (image points, e.g. a pattern's map): one the push does not see
  /// at its start (under the probe's body) is an obstacle all the same, and so is the pushed one
  /// (taken at sphere_px when it is not seen and sphere_known).
  std::vector<PointPx> known_spheres_px;
  bool sphere_known = false;
  PointPx target_px;                ///< where its centre must end up
  double search_radius_px = 40;     ///< the sphere is the nearest detection within this
  double sphere_diameter_um = 70;   ///< thesis 5.1.2
  plan::PlannerConfig planner;      ///< sphere_radius_um is replaced by sphere_diameter_um / 2
  std::optional<double> push_z_um;  ///< stage z while pushing; unset: where the stage is at start
  double lift_um = 60.0;            ///< the probe is lifted by this at the end
  double travel_v_um_s = 150.0;     ///< along the probe paths
  double push_v_um_s = 20.0;        ///< while pushing, on the push that ends at the target
  /// On a push that does not end at the target (a leg round an obstacle, or a long one stopping
  /// final_leg_um short): its end is measured again, so it may go faster (never slower than
  /// push_v_um_s).
  double long_push_v_um_s = 150.0;
  /// Waypoint approach: v = min(cap, sqrt(2 brake d), gain d) at d from the waypoint. The braking
  /// part keeps the cruise speed until the stage can still stop (the stage brakes at 100 mm/s^2;
  /// the 30 Hz tick is what limits); the gain's part takes each tick a fraction of what is left.
  /// With the 5 ms servo lag and a 33 ms tick, d shrinks by 0.35 a tick at 25/s (it overshoots
  /// by about 4 %, harmless off the spheres) and by 0.3 at 18/s without a noticeable overshoot:
  /// a push uses push_gain_per_s (what it overshoots it pushes too far). The old gain of 12/s
  /// took 0.55 a tick, about 0.4 s to every stop; 4/s braked from 100 um out at 400 um/s.
  double gain_per_s = 25.0;
  double push_gain_per_s = 18.0;  ///< the same law's gain along and across a push
  double brake_um_s2 = 20000.0;
  double waypoint_tolerance_um = 0.3;
  /// After the probe stops, the sphere is measured on a frame exposed from this much later (the
  /// stage's servo lag, 5 ms, settled).
  double settle_s = 0.015;
  /// Points the probe only passes (the corners of its path round the spheres, the back-off):
  /// reached within this, so it does not brake to a stop at each (well inside the planner's
  /// clearance).
  double pass_tolerance_um = 2.0;
  double backoff_um = 40.0;  ///< after a push, so the sphere is seen apart from the probe
  /// The push ends on the image: once the sphere is seen to move with the probe, the probe's end
  /// point is where the sphere's measured progress (carried to now by the encoders' advance since
  /// the frame's exposure) puts it at its target. Backlash, lead-screw error and tool drift move
  /// the probe against its encoders by a micrometre or two, so the planned end point left the
  /// sphere short of its target (or never touched it on a small corrective push); the probe may
  /// go this far past the planned end while the image says the sphere has not arrived.
  double push_overrun_um = 4.0;
  /// Past the planned end (the overrun), slowly: the image has a few frames to see the sphere
  /// move and set the end. Aimed at the far end from the start, a corrective push of 1-2 um (at
  /// 100 um/s, a tick or two) ran past its end by the overrun before the image could stop it,
  /// and the next one from the other side did the same (grid9 at 2x, 0.39 um tolerance: 12
  /// pushes, never within it).
  double overrun_v_um_s = 10.0;
  /// In contact, the probe's lateral aim is the sphere's measured offset from the push line times
  /// (1 + steer_gain): a probe off centre (its encoders' lateral error) turns the sphere back to
  /// the line instead of off it. 0: the probe keeps to the planned line.
  double steer_gain = 0.0;
  /// A single straight push longer than twice this stops this far short of the target; the last
  /// part is pushed from where the sphere is then seen. 0: none. The last push drifts sideways
  /// with its length (an off-centre contact grows): 30 um left grid9's spheres 0.2-0.95 um off
  /// at 2x (1 of 9 within 0.25 px), 15 um about half as far.
  double final_leg_um = 15.0;
  double force_limit_uN = 400.0;  ///< |force| above this: stop and fail
  double tolerance_um = 1.0;      ///< done when the detected centre is this close to the target
  /// While pushing: the sphere's centre further than this from the push line abandons the push
  /// (back off, measure, replan). 0: no check while pushing.
  double line_tolerance_um = 4.0;
  int max_pushes = 12;
  double timeout_s = 180.0;
  vision::SphereDetectorParams detector;  ///< expected_radius_px is set from the mapping
};

class PushTask final : public Task {
 public:
  /// Refuses non-finite points, non-positive speeds, tolerances, limits or a bad planner config.
  static Expected<std::shared_ptr<PushTask>> create(PushTaskConfig config);

  std::string name() const override { return "push"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) override;
  TaskStep step(const TaskContext& ctx) override;
  std::vector<std::string> stages() const override { return {m_config.stage}; }
  nlohmann::json result() const override;

  /// Where the time went (s): approaching (probe paths), pushing (in contact, and the back-off),
  /// measuring (standing still for the mapping and the re-detections), lifting.
  struct TimeSplit {
    double approach_s = 0.0;
    double push_s = 0.0;
    double measure_s = 0.0;
    double lift_s = 0.0;
  };
  const TimeSplit& timeSplit() const noexcept { return m_time; }
  int pushes() const noexcept { return m_pushes; }
  int lineCorrections() const noexcept { return m_line_corrections; }
  double maxForceUN() const noexcept { return m_max_force_uN; }
  double probeTravelUm() const noexcept { return m_probe_travel_um; }
  double errorUm() const noexcept { return m_error_um; }
  /// The pushed sphere where it was last measured (image point of the camera), once anchored.
  PointPx spherePx() const { return toImage(m_sphere_um); }
  /// The pushed sphere where it was last measured, in stage um (at the pushing height).
  const Eigen::Vector2d& sphereUm() const noexcept { return m_sphere_um; }

 private:
  struct Waypoint {
    Eigen::Vector3d p_um;
    double v_um_s = 0.0;
    bool pushing = false;
    bool pass = false;       ///< reached within pass_tolerance_um
    bool image_set = false;  ///< a push whose end the image has set
  };
  enum class Phase { Anchor, Move, Measure, Lift, Done };

  explicit PushTask(PushTaskConfig config)
      : m_config(std::move(config)), m_still(m_config.stage, m_config.camera, m_config.feature) {}
  Eigen::Vector2d toStage(const PointPx& p) const;
  PointPx toImage(const Eigen::Vector2d& xy_um) const;
  /// The sphere nearest `near_px` in the camera's newest frame (ROI around it), if any.
  std::optional<PointPx> detectNear(const TaskContext& ctx, const PointPx& near_px) const;
  /// The sphere nearest the leg's push line (from its start to expected_um) in the whole frame,
  /// not one of the others, within 1.5 diameters: where a sphere that slipped off the probe lies.
  std::optional<PointPx> findAlongLeg(const TaskContext& ctx,
                                      const Eigen::Vector2d& expected_um) const;
  /// The circle of the sphere's size fitted to the edges near `near` (no contour test: a sphere
  /// touching the probe), if the fit is good.
  std::optional<PointPx> fitNear(const TaskContext& ctx, const PointPx& near) const;
  /// The back-off point behind `from` along -dir, clear of the other spheres (free_um: how far
  /// back the line is known free).
  Eigen::Vector2d backoffPoint(const Eigen::Vector2d& from, const Eigen::Vector2d& dir,
                               double free_um) const;
  /// While pushing, with a new frame: the sphere measured near the push line; true when it has
  /// left the line (the waypoints then back the probe off and the sphere is measured again).
  /// In contact, it also moves the push's end point and lateral aim to where the image says the
  /// sphere needs them (push_overrun_um, steer_gain).
  bool checkPushLine(const TaskContext& ctx, const Eigen::Vector3d& p, TaskStep& out);
  /// The speed toward a point d um away, capped (gain_per_s, brake_um_s2).
  double approachSpeed(double d_um, double cap_um_s, double gain_per_s) const;
  /// Plans from the sphere's and the probe's positions now and queues the first leg.
  Status queueNextLeg(const Eigen::Vector2d& probe_xy_um);
  /// With the stage still and a frame exposed since: the mapping, the sphere map and the first
  /// leg (each waypoint checked against the soft limits).
  Status anchor(const TaskContext& ctx, const FeatureState& tip, const std::vector<double>& at_um);
  /// Backlash (issue 11): the encoders sit on the motors, the probe on the slides. The tip's play
  /// model (FeatureState::slide_offset_um, learnt by the encoder fusion) says how far each slide
  /// now sits from where it sat in its play at the anchor: the probe's x-y in the anchor's mapping
  /// is the encoders plus this. Zero without a play model.
  Eigen::Vector2d playShift(const TaskContext& ctx) const;
  /// With a play model: what each motor must travel beyond the probe's error e (x-y) to take up
  /// the play toward it (0 on an axis within the waypoint tolerance, or without a model).
  Eigen::Vector2d playTakeUp(const TaskContext& ctx, const Eigen::Vector2d& e) const;

  PushTaskConfig m_config;
  std::optional<ImageStageMap> m_map;  ///< set at start, anchored once the stage stands still
  std::optional<Eigen::Vector2d> m_slide_offset0_um;  ///< the slides in their play at the anchor
  double m_z_push_um = 0.0;
  bool m_workspace_from_view = false;  ///< the planner's workspace is the view's box
  Eigen::Vector2d m_target_um;
  Eigen::Vector2d m_sphere_um;  ///< the pushed sphere (last measured)
  std::vector<Eigen::Vector2d> m_others_um;
  std::deque<Waypoint> m_waypoints;
  Phase m_phase = Phase::Anchor;
  StillFeatureWait m_still;  ///< Anchor: the stage still, then the tip measured after that
  Timestamp m_start{0};
  Timestamp m_measure_after{0};
  std::optional<Eigen::Vector2d> m_expected_um;  ///< where the sphere should be after this leg
  Eigen::Vector2d m_leg_from_um{0.0, 0.0};       ///< the current leg's push line
  Eigen::Vector2d m_leg_dir{1.0, 0.0};
  Eigen::Vector2d m_leg_to_um{0.0, 0.0};  ///< where the leg takes the sphere
  /// The push's overrun (push_overrun_um): reached at its planned end with the image not yet
  /// having set it, the push goes on toward this at overrun_v_um_s.
  std::optional<Eigen::Vector3d> m_push_beyond_um;
  double m_leg_end_max = 0.0;       ///< the farthest probe end along the line (planned + overrun)
  bool m_leg_contact = false;       ///< the sphere was seen moving with the probe on this leg
  double m_extra_overrun_um = 0.0;  ///< after a push that did not touch the sphere
  bool m_leg_off_line = false;      ///< this leg was broken off: the sphere left its line
  /// How far ahead of where it lies the sphere reads in contact with the probe, along the push
  /// (their outlines blend): learnt from the free measurements after image-set ends; subtracted
  /// from the in-contact progress.
  double m_contact_bias_um = 0.0;
  Eigen::Vector2d m_play_now{0.0, 0.0};  ///< playShift this tick (held while pushing)
  bool m_play_held = false;
  int m_image_stops = 0;           ///< legs whose end the image set
  std::uint64_t m_line_frame = 0;  ///< the last frame the push line was checked on
  int m_line_corrections = 0;
  int m_jacobian_follows = 0;  ///< engine Jacobians taken while running
  bool m_in_push = false;      ///< since the last push began, until its measurement
  TimeSplit m_time;
  int m_pushes = 0;
  int m_legs_planned = 0;
  double m_max_force_uN = 0.0;
  double m_error_um = 0.0;
  double m_initial_error_um = 0.0;
  double m_probe_travel_um = 0.0;
  std::string m_last_plan;
};

}  // namespace umanip
