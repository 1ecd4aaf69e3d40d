// SPDX-License-Identifier: GPL-3.0-or-later
// Calibration from a virtual pattern (thesis 4.2.2): the end effector is moved to the corners of a
// grid, its image position is measured at each, and the weak-perspective model (RAC, 4.2) is
// solved from (stage encoder position, image position) pairs. The result maps the STAGE frame to
// the image, which is what servoing needs (the image-to-stage Jacobian, installed in the engine
// when the task succeeds) and what a static glass pattern cannot give.
//
// Nothing about the scale needs to be known first. The task starts with a bootstrap: two small
// moves along the stage's image-plane axes (growing until the image moves by min_bootstrap_px)
// give a rough Jacobian, from which the grid is laid out to cover span_fraction of the image
// around its centre, at any zoom. Each grid point: check the target against the soft limits
// (refused with the supervisor's reason, never clamped), move, wait until the encoders are still
// at the target, wait for frames exposed after that, locate the feature in a window around where
// the rough Jacobian predicts it (the whole frame if it is not there), and average
// frames_per_point measurements. Then calibrateWeakPerspective; points whose reprojection error
// is far above the rest (a speck on the tip, a sphere in the way) are dropped and the model is
// solved again until none is left (more than a fifth of them off fails the task). A grid point
// whose feature the locator does not find (NotSupported: hidden, e.g. the probe's end on a gripper
// jaw, issue 17) is skipped and counted with the outliers: the points lost, missed and dropped
// together, may be at most the outlier rule's fraction of the grid (a fifth), or the task fails
// naming each. A bootstrap or held-out point that is not found still fails it. Layers (offsets
// along the stage's third axis) make the pattern non-coplanar, which observes the tilt's sign and
// the Jacobian's column of that axis; with one layer that column is not observed and is set to zero
// (the servo then leaves that axis alone). Engine thread only (a Task).
#pragma once

#include <functional>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core/mat.hpp>
#include <opencv2/core/types.hpp>

#include "core/calibration/WeakPerspective.h"
#include "core/engine/Task.h"
#include "core/tasks/StationVisit.h"

namespace umanip {

struct VirtualPatternConfig {
  std::string camera = "fine";
  std::string stage = "probe";
  FeatureLocator locate;       ///< required
  double pixel_um = 0.0;       ///< the camera's sensor cell (Camera::pixelSizeUm), required
  int grid_u = 5, grid_v = 5;  ///< grid points along the image's u and v (>= 4 each)
  double span_fraction = 0.6;  ///< of the image's width and height the grid spans, (0, 0.9]
  /// > 0: the grid's pitch along the stage's plane axes (um), centred on the image centre, in
  /// place of span_fraction; a grid that would leave the field of view is refused (naming the
  /// largest pitch that fits) before the first grid point is visited.
  double pitch_um = 0.0;
  /// Centre the grid on where the feature starts instead of the image centre (the side view: the
  /// operator puts the tip above the glass, and the grid must stay there).
  bool centre_on_start = false;
  /// Points measured between the grid's points (at cell centres, spread over the grid) and never
  /// used in the fit: the held-out error (result "heldout_rms_px"). 0: none.
  int heldout_points = 4;
  /// A grid point predicted closer than this to the image border is outside the usable view (px).
  int view_margin_px = 10;
  calib::OutlierRule outliers;  ///< core/calibration/WeakPerspective.h
  /// Offsets of the grid's layers along stage axis `normal_axis` (um); one layer: coplanar.
  std::vector<double> layer_offsets_um = {0.0};
  int plane_axes[2] = {0, 1};  ///< the stage axes that move the feature across the image
  int normal_axis = 2;         ///< the third axis (layers); -1 for a two-axis stage
  int frames_per_point = 2;
  double bootstrap_step_um = 10.0;  ///< first bootstrap move; x4 until the image moves enough
  double min_bootstrap_px = 20.0;
  double max_bootstrap_step_um = 2000.0;
  int search_half_px = 60;           ///< search window half size around the predicted position
  double settle_tolerance_um = 0.3;  ///< encoders within this of the target and still
  /// Backlash (issue 11): every grid and held-out point is reached from the same side, from
  /// approach_um short of it along each plane axis and the normal axis when the grid has layers
  /// (along x and y from below, along z from above, away from the glass), so each slide is pressed
  /// the same way at every measurement and the play becomes a constant offset the fit absorbs.
  /// Beyond the stage's play (M-111.1DG: 2 um). 0: straight there (the play then splits the points
  /// by the direction they were reached from).
  double approach_um = 8.0;
  bool estimate_distortion = true;
  std::optional<Eigen::Matrix3d> prior_R;  ///< nominal mounting (coplanar tilt ambiguity)
  double timeout_s = 180.0;
  /// Install the Jacobian in the engine on success (false: the result waits for the operator's
  /// review; the session's "accept-calibration" task installs and saves it).
  bool install = true;
  /// Called on the engine thread when the calibration succeeded, with the zoom it was made at
  /// (nullopt without a zoom drive): the Session saves it to the calibration store. Its answer
  /// (where it was saved, or why it could not be) becomes an event of the task.
  std::function<Expected<std::string>(const calib::CalibrationResult&, const ImageJacobian&,
                                      std::optional<double> zoom, const nlohmann::json& result)>
      accept;
};

/// The side a virtual pattern reaches its points from along a stage axis (approach_um): +1 from
/// below (x, y), -1 from above (z, away from the glass). Its scoring presses the slides the same
/// way.
constexpr int approachSide(int axis) noexcept {
  return axis == 2 ? -1 : 1;
}

/// Checks the config on its own (grid size, fractions, axes, pixel size, locator present).
Status checkVirtualPatternConfig(const VirtualPatternConfig& c);

class VirtualPatternTask final : public Task {
 public:
  explicit VirtualPatternTask(VirtualPatternConfig config);
  std::string name() const override { return "virtual-pattern"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) override;
  TaskStep step(const TaskContext& ctx) override;
  std::vector<std::string> stages() const override { return {m_config.stage}; }
  /// {"calibration": CalibrationResult::toJson(), "jacobian_px_per_um": [[...], [...]],
  ///  "points", "dropped", "heldout_points", "heldout_rms_px" (null without), "outlier_rule",
  ///  "bootstrap_step_um", "zoom" (null without a drive), "camera", "stage", "time_s",
  ///  "correspondences": [{"world_um": [x, y, z], "image_px": [u, v], "predicted_px": [u, v],
  ///  "role": "used" | "heldout" | "outlier"}, ...], "missed": [{"world_um": [x, y, z],
  ///  "why": ...}, ...] (grid points not found, left out of the fit)}, or {"error": ...}.
  nlohmann::json result() const override;
  /// The calibration once the task succeeded.
  const std::optional<calib::CalibrationResult>& calibration() const { return m_calibration; }
  /// The Jacobian installed on success (px per um, one column per stage axis; empty before).
  const ImageJacobian& jacobian() const { return m_jacobian; }
  /// The grid points measured (encoders, image), dropped outliers included.
  const std::vector<calib::Correspondence>& points() const { return m_points; }
  /// The held-out points measured (never used in the fit).
  const std::vector<calib::Correspondence>& heldout() const { return m_heldout; }

 private:
  struct Station {
    std::vector<double> target_um;
    std::optional<Eigen::Vector2d> predicted_px;  ///< where the feature should be
    bool measure = true;                          ///< false: only go there (the return home)
    bool heldout = false;                         ///< measured, never used in the fit
  };
  TaskStep fail(TaskStep s, const std::string& why);
  /// After the bootstrap stations: the rough Jacobian, a bigger bootstrap, or the grid.
  Status planAfterBootstrap();
  TaskStep finish(TaskStep s, double t_s);

  VirtualPatternConfig m_config;
  std::vector<double> m_home_um;
  cv::Size m_image_size;
  std::vector<Station> m_stations;
  std::optional<double> m_zoom;  ///< the zoom at start
  std::size_t m_next = 0;        ///< index of the station being worked on
  bool m_bootstrap = true;
  double m_bootstrap_step_um = 0.0;
  std::optional<StationVisit> m_visit;  ///< at m_stations[m_next]
  Timestamp m_start{0};
  std::vector<calib::Correspondence> m_points;  ///< grid points measured
  std::vector<calib::Correspondence> m_heldout;
  std::vector<calib::Correspondence> m_boot_points;
  /// Grid points where the feature was not found: the encoders there and the locator's reason.
  std::vector<std::pair<Eigen::Vector3d, std::string>> m_missed;
  /// The grid points lost (missed + dropped) the outlier rule allows.
  std::size_t maxLost() const;
  nlohmann::json missedJson() const;
  int m_dropped = 0;
  int m_planned_points = 0;
  std::optional<calib::CalibrationResult> m_calibration;
  ImageJacobian m_jacobian;
  nlohmann::json m_result = nlohmann::json::object();
};

}  // namespace umanip
