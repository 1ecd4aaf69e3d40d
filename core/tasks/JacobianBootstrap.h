// SPDX-License-Identifier: GPL-3.0-or-later
// The image-to-stage Jacobian from a few small moves, when nothing calibrated it yet (no entry in
// the calibration store for this camera and zoom): the stage steps along each of its two image-
// plane axes both ways and along the four diagonals, from where it is; the feature is located at
// each station (StationVisit: in frames exposed after the stage stood still, by the locator of the
// perception pipeline, never a fused position that would already depend on a Jacobian); J and an
// offset are fitted to the nine stations, the disturbed ones (a speck at the tip, a detection off
// along the probe's axis) rejected by one stated rule: of the exact fits to every three stations
// that span the plane, the one with the most stations within max(0.15 px, 2.5 robust scales), then
// least squares on those (at least five must remain; robustAffineFit below), and the stage goes
// back. A station where the feature is hidden (the locator's NotSupported: the probe's end merged
// with a sphere or a gripper jaw beside it) is passed over, at most max_hidden of the seven after
// the first step: home is the fit's origin and the first step sizes the rest. Two hidden leave
// seven, of which five must agree. A first step that moves the feature less than min_px is made
// larger until it does (the scale is not known: any zoom): to about 1.3 min_px from what it moved,
// or x4 when it moved too little to tell. The column of the third axis is not observed (set to 0: a
// servo leaves that axis alone), as with a one-layer virtual pattern. Every target is checked
// against the supervisor's soft limits first (the task fails with its reason, never clamps). A
// value type stepped once per tick by a task (JacobianBootstrapTask, or a servo task that finds no
// Jacobian); engine thread.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "core/engine/Task.h"
#include "core/tasks/StationVisit.h"

namespace umanip {

struct JacobianBootstrapConfig {
  std::string camera = "fine";
  std::string stage = "probe";
  FeatureLocator locate;       ///< required: finds the feature in an image (the probe tip's)
  int plane_axes[2] = {0, 1};  ///< the stage axes that move the feature across the image
  double step_um = 10.0;       ///< first step; larger until the feature moves min_px
  double min_px = 15.0;
  double max_step_um = 2000.0;
  int frames_per_point = 2;
  /// The window (half size, px) each station searches first, centred on the home station's
  /// detection. Wide, so that the probe's edges run through it the same way at every station:
  /// the top-view tip detector's apex moves with how much of the body the window holds (at 4x, a
  /// 60 px window put it 1.1-2.6 px off along the axis at four of nine stations; 150 px: 0.03 px).
  int search_half_px = 150;
  double settle_tolerance_um = 0.3;  ///< encoders within this of the target, and still
  /// Every station approached from the same side, this far short of it on each plane axis (beyond
  /// the stage's backlash, 2 um on an M-111), so the play is the same at every station and does
  /// not bias J (it would by play / step: 7 % with 2 um of play and a 15 um step). 0: straight.
  double approach_um = 8.0;
  /// Stations after the first step passed over when the feature is hidden there (0 to 2; 0: a
  /// hidden station fails the bootstrap).
  int max_hidden = 2;
  double timeout_s = 30.0;
};
Status checkJacobianBootstrapConfig(const JacobianBootstrapConfig& c);

class JacobianBootstrap {
 public:
  explicit JacobianBootstrap(JacobianBootstrapConfig config);

  /// Starts from where the stage is; InvalidState without a position of the stage.
  Status start(const TaskContext& ctx);
  /// One tick: the stage commands to send now; done() once result() is set.
  std::vector<StageCommand> step(const TaskContext& ctx);
  bool done() const noexcept { return m_result.has_value(); }
  /// The Jacobian (px per um, one column per stage axis, the third axis's 0), or why not.
  const std::optional<Expected<ImageJacobian>>& result() const noexcept { return m_result; }
  const std::string& message() const noexcept { return m_message; }
  double progress() const noexcept;
  double stepUm() const noexcept { return m_step_um; }
  /// The largest residual of the stations kept (px) and how many were dropped.
  double residualPx() const noexcept { return m_residual_px; }
  int dropped() const noexcept { return m_dropped; }
  /// The stations passed over because the feature was hidden there.
  int hidden() const noexcept { return m_hidden; }
  const JacobianBootstrapConfig& config() const noexcept { return m_config; }

 private:
  struct Station {
    std::vector<double> target_um;
    bool measure = true;
  };
  void fail(const std::string& why);
  void planStations();
  void solve();

  JacobianBootstrapConfig m_config;
  std::vector<double> m_home_um;
  std::vector<Station> m_stations;
  std::size_t m_next = 0;
  std::optional<StationVisit> m_visit;  ///< at m_stations[m_next]
  Timestamp m_start{0};
  double m_step_um = 0.0;
  std::vector<std::pair<std::vector<double>, Eigen::Vector2d>> m_points;  ///< encoders, image
  std::optional<Expected<ImageJacobian>> m_result;
  std::optional<ImageJacobian> m_solved;
  double m_residual_px = 0.0;
  int m_dropped = 0;
  int m_hidden = 0;
  std::string m_message;
};

/// The bootstrap as a task of its own ("jacobian-bootstrap"): on success the engine installs the
/// Jacobian for (camera, stage). Result: {"jacobian_px_per_um", "step_um", "camera", "stage",
/// "stations_hidden"}.
class JacobianBootstrapTask final : public Task {
 public:
  explicit JacobianBootstrapTask(JacobianBootstrapConfig config) : m_boot(std::move(config)) {}
  std::string name() const override { return "jacobian-bootstrap"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) override;
  TaskStep step(const TaskContext& ctx) override;
  std::vector<std::string> stages() const override { return {m_boot.config().stage}; }
  nlohmann::json result() const override;

 private:
  JacobianBootstrap m_boot;
};

/// The bootstrap's fit: image = offset + J dp of n stations (dp: the plane axes' moves, um), with
/// the stated outlier rule: (1) every three stations that span the plane fit the map exactly, and
/// the least median of the 2-D residuals over them gives the robust scale s = 1.4826 (1 + 5 /
/// (n - 3)) median (Rousseeuw's LMedS scale); (2) the bound is max(floor_px, 2.5 s); (3) of those
/// fits the one with the least truncated cost sum min(r^2, bound^2) is kept (MSAC: the most
/// stations within the bound, the closest); (4) least squares on the stations within the bound of
/// it, cut again against the new fit until the set stops changing. Fewer than min_inliers within
/// the bound: an InvalidState error naming the stations off it. InvalidArgument for bad shapes or
/// values.
struct RobustAffineFit {
  Eigen::Matrix2d jacobian = Eigen::Matrix2d::Zero();  ///< px per um
  Eigen::Vector2d offset_px = Eigen::Vector2d::Zero();
  std::vector<bool> inlier;    ///< per station
  int dropped = 0;             ///< stations off the bound
  double scale_px = 0.0;       ///< the robust scale s
  double bound_px = 0.0;       ///< max(floor_px, 2.5 s)
  double residual_max_px = 0;  ///< the largest residual of the stations kept
};
Expected<RobustAffineFit> robustAffineFit(const Eigen::MatrixXd& dp_um, const Eigen::MatrixXd& px,
                                          double floor_px, int min_inliers);

/// A Jacobian (or any matrix, e.g. a side view's 2x3) as JSON rows ([[...], [...]], px per um).
nlohmann::json jacobianToJson(const Eigen::Ref<const Eigen::MatrixXd>& j);

}  // namespace umanip
