// SPDX-License-Identifier: GPL-3.0-or-later
// The image <-> stage mapping of the push and pattern tasks: the engine's image-to-stage Jacobian
// (camera, stage) anchored at the tracked tool tip once the stage stands still, at the height the
// tool works at (stage z). Stage points (x-y, um, at that height) map to image points of the
// camera and back.
//
// It follows the engine's Jacobian while a task runs (issue 14: a push keeps working through a
// zoom change). A zoom scales the image about its centre o (the paracentric zoom the online
// recalibration assumes, app/session/OnlineRecalibration.h); when the engine holds a Jacobian
// whose x-y block A' differs from the map's A, every image point q of the map moves to
// o + S (q - o), S = A' A^-1 (k I for a pure zoom), so no re-anchoring on the tip is needed (the
// tip may be in contact with a sphere). While the zoom drive turns, and after it turned until a
// new Jacobian is installed, the map is stale: current() is false and the image must not be
// read through it (the stage coordinates of the plan stay valid). Engine thread only.
#pragma once

#include <optional>
#include <string>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/control/InteractionMatrix.h"
#include "core/engine/Task.h"

namespace umanip {

class ImageStageMap {
 public:
  /// The Jacobian for (camera, stage) from ctx, checked: a 2 x >=3 matrix with a regular x-y
  /// block. The error names the camera and stage.
  static Expected<ImageStageMap> fromContext(const TaskContext& ctx, const std::string& camera,
                                             const std::string& stage, const std::string& who);

  /// Anchors at the tip seen at tip_px with the stage at p0_um (x, y, z), for work at stage
  /// height z_um; the frame size gives the image centre; the zoom now is the one it is valid at.
  void anchor(const TaskContext& ctx, const Eigen::Vector2d& tip_px, const Eigen::Vector3d& p0_um,
              double z_um);

  /// Takes the engine's Jacobian now, if it differs (see the header comment). True when it did.
  bool follow(const TaskContext& ctx);
  /// False while the zoom turns, or when it stands elsewhere than where the map was last valid.
  bool current(const TaskContext& ctx) const;
  /// Why the map is not current, for a task's message.
  std::string staleReason(const TaskContext& ctx) const;

  Eigen::Vector2d toStage(const PointPx& p) const;
  PointPx toImage(const Eigen::Vector2d& xy_um) const;
  double pxPerUm() const;
  const Eigen::Matrix2d& xyBlock() const noexcept { return m_a; }
  double zUm() const noexcept { return m_z_um; }

  /// The largest stage box (centred on the image centre, the view's aspect) whose corners all lie
  /// at least margin_px inside the image: the planner's workspace for points that must be seen.
  std::optional<Eigen::AlignedBox2d> viewBox(double margin_px) const;

 private:
  ImageStageMap() = default;
  std::string m_camera, m_stage;
  ImageJacobian m_j;             ///< the engine's Jacobian this map was made from
  Eigen::Matrix2d m_a;           ///< px per um, stage x-y
  Eigen::Vector2d m_jz{0, 0};    ///< px per um of stage z
  Eigen::Vector2d m_base{0, 0};  ///< the image of m_p0 at height m_z_um
  Eigen::Vector2d m_p0{0, 0};
  double m_z_um = 0.0;
  Eigen::Vector2d m_centre{0, 0};
  int m_width = 0, m_height = 0;
  std::optional<double> m_zoom;  ///< where the map is valid (none: no zoom drive)
};

}  // namespace umanip
