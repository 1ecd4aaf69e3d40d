// SPDX-License-Identifier: GPL-3.0-or-later
// Visual servoing as an engine task (thesis 3.1.3, 5.1.1): drive one tracked feature along a
// Trajectory (a constant target for micropositioning) with one of the servo laws. The measured
// feature is a frame old; for laws that want it (ours), the task predicts it to the present by
// adding the stage's encoder motion since the frame's exposure, mapped through the Jacobian.
// The Jacobian is the engine's (calibration store, calibration task); when the engine has none for
// this camera and stage, the task first measures one by a bootstrap of small moves
// (JacobianBootstrap), installs it, and then servoes. A Jacobian the engine installs while the task
// runs (the online recalibration through a zoom change) is used from the next step. Telemetry:
// target_u_px/v_px, measured_*, predicted_*, error_px, settled (0/1), v<i>_um_s, v_max_um_s. Engine
// thread only.
#pragma once

#include <deque>
#include <memory>
#include <optional>
#include <string>

#include "core/control/ServoLaw.h"
#include "core/control/Trajectory.h"
#include "core/engine/Task.h"
#include "core/tasks/JacobianBootstrap.h"

namespace umanip {

struct ServoTaskConfig {
  std::string camera = "fine";
  std::string feature = "probe_tip";
  std::string stage = "probe";
  ServoLawKind law = ServoLawKind::Predictive;
  ServoGains gains;
  /// Target: a fixed point (micropositioning) or a path started at the feature (tracking).
  std::optional<PointPx> target;
  std::optional<TrajectorySpec> path;  ///< origin_px replaced by the feature at start
  double tolerance_px = 1.0;
  double hold_s = 0.1;
  double timeout_s = 10.0;          ///< point: fail if not settled; path: its duration
  bool finish_when_settled = true;  ///< point only
  int max_lost_frames = 10;         ///< feature invalid this many ticks in a row: fail
  /// No Jacobian in the engine: measure one first (camera and stage are this task's; the config's
  /// locator finds the feature); false, or no locator: refuse the task instead.
  bool bootstrap_if_missing = true;
  JacobianBootstrapConfig bootstrap;
  /// Backlash (issue 11): the feature's play model (FeatureState::play_um, learnt by the encoder
  /// fusion) takes the play up at once when an axis reverses, instead of leaving the tool standing
  /// while the motor crosses it. An axis reverses when the path's own motion along it changes
  /// sign, or when the motion the tool needs over the next period opposes the side pressed by more
  /// than reverse_px (so the noise at a fixed target does not make it rock across the play).
  bool compensate_backlash = true;
  double backlash_reverse_px = 0.25;
};

class ServoTask final : public Task {
 public:
  /// Refuses a config without a target or path, or with bad gains (InvalidArgument).
  static Expected<std::shared_ptr<ServoTask>> create(ServoTaskConfig config);

  std::string name() const override { return m_config.path ? "trajectory" : "servo"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) override;
  TaskStep step(const TaskContext& ctx) override;
  std::vector<std::string> stages() const override { return {m_config.stage}; }
  nlohmann::json result() const override;

 private:
  explicit ServoTask(ServoTaskConfig config, std::unique_ptr<ServoLaw> law)
      : m_config(std::move(config)), m_law(std::move(law)) {}
  /// The feature predicted to ctx.now (or as measured, for laws that do not want prediction).
  std::optional<Eigen::Vector2d> estimate(const TaskContext& ctx, const FeatureState& f,
                                          const ImageJacobian& j) const;
  /// The encoder motion (um per axis) that takes up the play of the axes that reverse now (0 for
  /// the others): the law adds it to the next period's motion. s: the tool predicted to now.
  Eigen::VectorXd playToTakeUp(const TaskContext& ctx, const FeatureState& f,
                               const Eigen::Vector2d& s, const Eigen::Vector2d& target,
                               const Eigen::Vector2d& target_next);
  /// With the Jacobian known: the law's limits, the trajectory from the feature, the targets the
  /// path will reach.
  Expected<std::vector<PlannedTarget>> begin(const TaskContext& ctx, const ImageJacobian& j);
  TaskStep servo(const TaskContext& ctx);

  ServoTaskConfig m_config;
  std::unique_ptr<ServoLaw> m_law;
  std::optional<JacobianBootstrap> m_boot;  ///< measuring the Jacobian first
  std::optional<Trajectory> m_trajectory;
  bool m_anchor_path = false;  ///< a path's origin is set again at the first servo step
  ImageJacobian m_jacobian;
  Timestamp m_start{0};
  double m_initial_error_px = 0.0;
  int m_lost = 0;
  std::optional<double> m_within_since_s;  ///< task time the error entered the tolerance
  std::optional<double> m_settle_time_s;
  double m_last_error_px = 0.0;
  double m_max_v_um_s = 0.0;
  Eigen::VectorXd m_last_v_um_s;   ///< the last velocity commanded
  Eigen::VectorXd m_model_v_um_s;  ///< the stage's modelled velocity now (the law's v_now)
  Eigen::VectorXi m_press;         ///< per axis: the side the motor presses the play to (+1, -1, 0)
  std::deque<PointPx> m_travelled;
};

}  // namespace umanip
