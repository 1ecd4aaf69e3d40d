// SPDX-License-Identifier: GPL-3.0-or-later
// Pattern formation (thesis 3.3.1, 5.1.2): the operator's targets (image points of one top camera)
// filled with the spheres in view, one push at a time, as one engine task.
//  0. Height (the thesis's z movement): the side view brings the probe tip to the spheres' contact
//     height, their equator (ContactHeight.h), unless height_from_side is off. Refused at the
//     start when a sphere the top view sees lies under the tip (it would come down on it).
//  0b. Explore (3.3.1): the probe is lifted over the spheres' tops and drawn back along its axis
//     until its tip is out of the camera's view, the whole view is measured with nothing hiding
//     it (the spheres under the probe's body included), and the probe comes back the same way.
//     Skipped, with an event saying why, without the probe's axis or when the soft limits refuse
//     the way.
//  1. Anchor: once the probe stands still, the image<->stage mapping (the engine's image-to-stage
//     Jacobian anchored at the tracked tip, as PushTask does) and the pushing height (the stage's
//     z now: the operator brought the tip to the spheres' contact height).
//  2. Map: every sphere in the camera's frame, in stage micrometres. Fewer spheres than targets
//     ends the task at once, saying how many there are and how many are needed.
//  3. Plan: the targets that no sphere holds (within hold_tolerance_um) get spheres: the Hungarian
//     assignment of minimum travel (planner "ours") or the thesis's closest sphere first
//     ("thesis"), the spheres already holding a target left out of it, then the push order of
//     core/planning (placed spheres are obstacles, never pushed through); the first push runs.
//  4. Push: a PushTask (closed-loop along its line, force-watched) moves that sphere to its target.
//  5. Verify: the whole frame is measured again once the probe is still; the map follows each
//     sphere (a sphere hidden by the probe keeps its last position), so a placed sphere that was
//     moved (by a neighbour's push, adhesion) loses its target and is pushed back (at most
//     max_repushes times per target). Back to 3 until every target is held.
//  6. Home: the probe goes back round the spheres to where it started and is lifted.
// A failure (no sphere for a target, no feasible order, a push that failed, the force limit)
// stops the probe where it is and leaves the placed spheres in place, with the reason. Cancel
// stops it at once. Engine thread only.
#pragma once

#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/engine/Task.h"
#include "core/planning/Pattern.h"
#include "core/planning/PushPlanner.h"
#include "core/tasks/ContactHeight.h"
#include "core/tasks/ImageStageMap.h"
#include "core/tasks/PushTask.h"
#include "core/tasks/StationVisit.h"
#include "core/vision/Spheres.h"

namespace umanip {

enum class PatternMethod : std::uint8_t {
  Ours,    ///< minimum-travel assignment (Hungarian)
  Thesis,  ///< the thesis's closest sphere first, greedily
};
Expected<PatternMethod> parsePatternMethod(const std::string& name);

struct PatternTaskConfig {
  std::string camera = "fine";
  std::string stage = "probe";
  std::string feature = "probe_tip";
  std::string force_sensor = "probe";
  std::vector<PointPx> targets_px;  ///< where the spheres' centres must end up (>= 1)
  double sphere_diameter_um = 70.0;
  PatternMethod method = PatternMethod::Ours;
  /// Each push (camera, stage, sphere, target, diameter, tolerance and lift are set per push).
  PushTaskConfig push;
  double tolerance_um = 1.0;  ///< a push ends when its sphere is this close to the target
  /// And within this in the camera's image (through the anchored mapping; 0: tolerance_um
  /// alone): the tighter of the two, so the same setting is as tight at every zoom.
  double tolerance_px = 0.0;
  /// A target counts as held while a sphere is this close; a placed sphere moved farther is
  /// pushed back (>= tolerance_um).
  double hold_tolerance_um = 2.0;
  int max_repushes = 3;           ///< per target, after its first push
  double match_radius_um = 25.0;  ///< a new detection is the mapped sphere within this
  double lift_um = 60.0;          ///< the probe is lifted by this at home
  double travel_v_um_s = 150.0;   ///< on the way home
  bool go_home = true;
  double timeout_s = 900.0;
  vision::SphereDetectorParams detector;  ///< expected_radius_px is set from the mapping
  /// The z movement from the side view first (off: the pushing height is the stage's z at the
  /// start). Its stage and sphere diameter are this task's.
  bool height_from_side = true;
  ContactHeightConfig height;
  bool explore = true;
  /// The wide view measured too while exploring (empty: none): its spheres, registered on the
  /// camera's, make the map global; those outside the camera's view are reported (they cannot
  /// be pushed under its feedback) and the too-few failure counts them. Needs the engine's
  /// Jacobian for (coarse_camera, stage); without it the exploration says so and goes on.
  std::string coarse_camera;
  double explore_v_um_s = 1000.0;  ///< lifted, off the spheres
  double explore_clear_um = 20.0;  ///< the tip lifted this far above the spheres' tops
};

class PatternTask final : public Task {
 public:
  /// Refuses no targets, non-finite targets, non-positive tolerances, hold below tolerance, a
  /// bad push config.
  static Expected<std::shared_ptr<PatternTask>> create(PatternTaskConfig config);

  std::string name() const override { return "pattern"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) override;
  TaskStep step(const TaskContext& ctx) override;
  std::vector<std::string> stages() const override { return {m_config.stage}; }
  nlohmann::json result() const override;

 private:
  enum class Phase { Height, Explore, Anchor, Map, Plan, Push, Verify, Home, Done };
  struct MapSphere {
    Eigen::Vector2d xy_um;
    bool seen = true;  ///< in the last full-frame measurement
    int unseen = 0;    ///< full-frame measurements in a row without it
  };

  explicit PatternTask(PatternTaskConfig config)
      : m_config(std::move(config)), m_still(m_config.stage, m_config.camera, m_config.feature) {}
  Eigen::Vector2d toStage(const PointPx& p) const;
  PointPx toImage(const Eigen::Vector2d& xy_um) const;
  /// A sphere's radius in the image through the mapping now.
  double radiusPx() const;
  /// The spheres in image, the detector told the radius the mapping gives them now (or, for
  /// another camera, its px_per_um).
  Expected<vision::SphereDetections> detectSpheresIn(
      const cv::Mat& image, std::optional<double> px_per_um = std::nullopt) const;
  /// Every sphere in the newest frame, matched to the map (new ones added). A mapped sphere not
  /// seen is kept while it lies where the probe (its tip at probe_xy_um, its body behind) may
  /// hide it; elsewhere, twice unseen, it is gone.
  Status measure(const TaskContext& ctx, const Eigen::Vector2d& probe_xy_um);
  /// Whether the probe at probe_xy_um may hide a sphere centred at xy_um from the top view.
  bool underProbe(const Eigen::Vector2d& xy_um, const Eigen::Vector2d& probe_xy_um) const;
  /// The sphere holding each target (-1: none).
  std::vector<int> holders() const;
  /// Decides the next push (or home, or a failure message).
  Status planNext(const TaskContext& ctx, const Eigen::Vector3d& p, TaskStep& out);
  void drawOverlays(TaskStep& out) const;
  void accumulateTime(const TaskContext& ctx);

  PatternTaskConfig m_config;
  std::optional<ContactHeightSeek> m_height;
  std::optional<ContactHeightResult> m_height_result;
  double m_height_s = 0.0;
  /// Explore: the way out (lifted, back along the axis), the measurement there, the way back.
  enum class ExploreStep { Out, Measure, Back };
  /// Begins the exploration from where the probe is (or skips it, with an event).
  void beginExplore(const TaskContext& ctx, const Eigen::Vector3d& p, TaskStep& out);
  /// Velocity toward the next waypoint of m_way (the exploration's, the way home; popped when
  /// reached); true when none is left.
  bool followWay(const TaskContext& ctx, const Eigen::Vector3d& p, double v_max, TaskStep& out);
  ExploreStep m_explore_step = ExploreStep::Out;
  std::deque<Eigen::Vector3d> m_way;
  std::vector<Eigen::Vector3d> m_way_back;
  std::vector<PointPx> m_explored_px;  ///< the spheres seen with the probe out of the view
  /// The coarse view while exploring: its spheres (px), and its stage um per px (x-y block).
  std::vector<PointPx> m_coarse_px;
  Eigen::Matrix2d m_coarse_um_per_px = Eigen::Matrix2d::Zero();
  /// Measures the coarse view (events say why not); at the Explore's Measure step.
  void measureCoarse(const TaskContext& ctx, TaskStep& out);
  /// Registers the coarse spheres on the map (a translation, by votes of sphere pairs) and keeps
  /// those outside the camera's view in m_outside_um; at the anchor, after the first measure.
  void registerCoarse(const TaskContext& ctx, TaskStep& out);
  std::vector<Eigen::Vector2d> m_outside_um;  ///< spheres the coarse view sees outside the view
  std::vector<PointPx> m_outside_coarse_px;   ///< the same in the coarse view
  int m_coarse_matched = -1;                  ///< map spheres the registration matched (-1: none)
  bool m_explored = false;
  std::optional<double> m_anchor_t0_s;  ///< task time when the anchor began
  double m_explore_s = 0.0;
  std::optional<ImageStageMap> m_view;  ///< image <-> stage, following the engine's Jacobian
  Eigen::Vector2d m_home_xy_um{0.0, 0.0};
  bool m_workspace_from_view = false;  ///< the planner's workspace is the view's box
  double m_z_push_um = 0.0;
  std::vector<Eigen::Vector2d> m_targets_um;
  std::vector<MapSphere> m_map;
  std::vector<int> m_pushes_per_target;
  Phase m_phase = Phase::Anchor;
  StillFeatureWait m_still;  ///< Anchor: the stage still, then the tip measured after that
  Timestamp m_start{0};
  Timestamp m_measure_after{0};
  std::shared_ptr<PushTask> m_push;
  int m_push_sphere = -1;
  int m_push_target = -1;
  bool m_push_started = false;
  std::vector<Eigen::Vector2d> m_planned_path_um;  ///< the current push's sphere path
  // Record.
  int m_pushes = 0;
  int m_line_corrections = 0;
  double m_max_force_uN = 0.0;
  double m_probe_travel_um = 0.0;
  PushTask::TimeSplit m_time;  ///< lift_s: the way home
  double m_own_measure_s = 0.0;
  std::string m_status;
};

}  // namespace umanip
