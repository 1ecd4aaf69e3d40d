// SPDX-License-Identifier: GPL-3.0-or-later
// The probe aligned with the embryo's centre before a compression (issue 13: "Start aligns the
// probe with the embryo's centre (side and top views)"; thesis 5.2.3 presses along the line
// through the centre). From the images only (the truth firewall): the chorion's ring in the top
// and the side view (vision::detectDisc), the probe tip in each (the perception's features: their
// raw detections), and each view's image Jacobian of the probe stage measured here by small steps
// (back along the push over a long baseline, sideways, up: away from the membrane), so no stored
// calibration of the side camera is needed and the numbers are those of the zoom in use.
//
// The tip is on the line through the centre along the push d when, in both views, the tip's image
// lies on the image of that line: q . (tip + J (a n + b z) - centre) = 0 with q normal to J d in
// the image, n the horizontal normal to d and z up. The top view fixes mostly a, the side view b:
// two equations, two unknowns. Each move is followed by a new measurement and a new solve until
// the correction is below tolerance_um (the Jacobians' errors then only slow it), except for the
// push's image direction, which is extrapolated from the tip to the centre (hence its long
// baseline). Along d the tip ends clearance_um from the chorion (the top view's gap).
// The result: where the probe is, the embryo's centre in the stage frame (toward_um of the
// compression), the top view's Jacobian (the vision deformation's scale) and the estimate's
// standard error in um, from the scatter of the frames' detections.
// Engine thread only (stepped by CompressTask).
#pragma once

#include <optional>
#include <string>
#include <vector>

#include <Eigen/Dense>

#include "core/engine/Task.h"
#include "core/vision/Disc.h"

namespace umanip {

struct EmbryoAlignConfig {
  std::string stage = "probe";
  std::string top_camera = "fine";
  std::string side_camera = "side";
  std::string top_feature = "probe_tip";
  std::string side_feature = "probe_tip_side";
  std::vector<double> direction;    ///< the push, horizontal (the probe's axis), stage frame
  double min_diameter_um = 1000.0;  ///< the chorion's expected size (zebrafish: about 1.2-1.6 mm)
  double max_diameter_um = 2000.0;
  double step_um = 20.0;       ///< the Jacobian's steps sideways and up
  double back_um = 40.0;       ///< its first station: this far back along the push
  double baseline_um = 140.0;  ///< and the next this much further back
  /// The tip detectors' accuracy beside the chorion (px), for the stated uncertainty: the side
  /// view's template match was measured 1 px off where the ring runs near the tip (sim, shipped
  /// embryo workstation); the frames' scatter does not show it.
  double tip_accuracy_px = 0.5;
  double tolerance_um = 1.0;   ///< done when the correction is below this (or, after max_moves,
                               ///< below the stated uncertainty)
  int max_moves = 5;           ///< corrections before giving up
  double clearance_um = 25.0;  ///< the tip left this far from the chorion, aligned
  int frames = 4;              ///< fresh frames of each camera averaged per measurement
  double settle_um = 0.2;      ///< a move is done when the stage is this close to its target
  double timeout_s = 60.0;
};

Status checkEmbryoAlignConfig(const EmbryoAlignConfig& c);

struct EmbryoAlignResult {
  std::vector<double> position_um;  ///< where the probe stage is, aligned
  std::vector<double> centre_um;    ///< the embryo's centre in the stage frame (x, y, z)
  double radius_um = 0.0;           ///< the chorion's radius (top view)
  double gap_um = 0.0;              ///< tip to chorion along the push
  double residual_um = 0.0;         ///< the last measured distance of the tip from the line
  double sigma_um = 0.0;            ///< its standard error (the detections' scatter)
  int moves = 0;
  Eigen::MatrixXd top_jacobian;   ///< px per um of the stage axes, top view
  Eigen::MatrixXd side_jacobian;  ///< side view
  nlohmann::json json() const;
};

struct AlignStep {
  enum class State { Running, Done, Failed } state = State::Running;
  std::string message;
  std::vector<StageCommand> commands;
  std::vector<Overlay> overlays;
};

class EmbryoAlignment {
 public:
  explicit EmbryoAlignment(EmbryoAlignConfig config) : m_config(std::move(config)) {}
  /// The first call reads where the stage is and begins.
  AlignStep step(const TaskContext& ctx);
  const std::optional<EmbryoAlignResult>& result() const noexcept { return m_result; }
  const EmbryoAlignConfig& config() const noexcept { return m_config; }

 private:
  /// One view's measurement: the tip's and the disc's centre, means over the frames.
  struct View {
    Eigen::Vector2d tip = Eigen::Vector2d::Zero();
    Eigen::Vector2d centre = Eigen::Vector2d::Zero();
    double radius_px = 0.0;
    double var_px2 = 0.0;  ///< variance of (tip - centre) of one frame, each coordinate
    int n = 0;
  };
  struct Acc {
    Eigen::Vector2d tip_sum = Eigen::Vector2d::Zero(), d_sum = Eigen::Vector2d::Zero();
    Eigen::Vector2d c_sum = Eigen::Vector2d::Zero();
    double d_sq = 0.0, r_sum = 0.0;
    int n = 0;
    double last_frame_t = -1.0;
  };
  enum class Phase { Start, Moving, Measuring, Done };
  AlignStep fail(AlignStep s, const std::string& why);
  void moveTo(const std::vector<double>& target, AlignStep& s, const TaskContext& ctx);
  /// Adds this tick's fresh frames; a failed detection is an error.
  Status accumulate(const TaskContext& ctx, const std::string& camera, const std::string& feature,
                    Acc& acc, AlignStep& s);
  static View viewOf(const Acc& a);
  AlignStep measured(const TaskContext& ctx, AlignStep s);
  Eigen::Vector3d axisVector(const std::vector<double>& v) const;

  EmbryoAlignConfig m_config;
  Phase m_phase = Phase::Start;
  Timestamp m_t0{0};
  std::vector<double> m_target;
  double m_settled_t_s = 0.0;
  Acc m_top, m_side;
  /// 0 the start, 1 back along d, 2 further back, 3 sideways, 4 up (the Jacobian), 5 on: the
  /// disc too.
  int m_station = 0;
  std::vector<double> m_base;  ///< station 1 (back along d)
  std::vector<double> m_far;   ///< station 2 (further back)
  std::vector<View> m_top_views, m_side_views;
  Eigen::Vector3d m_d, m_n, m_z;
  Eigen::MatrixXd m_Jt, m_Js;
  int m_moves = 0;
  std::optional<EmbryoAlignResult> m_result;
};

}  // namespace umanip
