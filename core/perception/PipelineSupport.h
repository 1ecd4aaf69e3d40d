// SPDX-License-Identifier: GPL-3.0-or-later
// Small helpers the pipelines of core/perception share: reading their part of PerceptionInput (a
// camera's new frame, a stage's commanded velocity, the Jacobian the engine holds) and drawing a
// search window. Engine thread (they only read their arguments).
#pragma once

#include <optional>
#include <string>

#include <Eigen/Core>

#include "core/control/InteractionMatrix.h"
#include "core/perception/Perception.h"
#include "core/vision/Tracking.h"

namespace umanip {

namespace perception_detail {

/// The Jacobian of (camera, stage) the engine holds now, or nullptr.
const ImageJacobian* jacobianFor(const PerceptionInput& in, const std::string& camera,
                                 const std::string& stage);
/// Whether the Jacobian held is the one the engine holds now (both absent counts as the same).
bool sameJacobian(const std::optional<ImageJacobian>& held, const ImageJacobian* now);
/// The velocity the stage was commanded at the previous tick, its first three axes (um/s; zero
/// when none was).
Eigen::Vector3d commandedVelocity(const PerceptionInput& in, const std::string& stage);
/// The stage's mean velocity between two frames' exposures (first three axes, um/s), from its
/// encoders at those times: what moved the feature from one frame to the next. A frame is one
/// period old when it is processed, so the command of the tick says what the next frames will
/// show, not this one. The commanded velocity when the encoders are not known at both times.
Eigen::Vector3d frameToFrameVelocity(const PerceptionInput& in, const std::string& stage,
                                     const std::optional<Timestamp>& previous_frame,
                                     Timestamp frame);
/// The frame of this camera that arrived at this tick, or nullptr.
FramePtr newFrame(const PerceptionInput& in, const std::string& camera);
/// The first three columns of a Jacobian (zero-padded): the stage's x, y, z for ImageMotion.
Eigen::Matrix<double, 2, 3> threeColumns(const ImageJacobian& j);
/// How the image moves when the stage moves, through this Jacobian (its x, y, z columns); no
/// prediction without one.
vision::ImageMotion motionFor(const ImageJacobian* j);
/// The outline of a search window.
Overlay roiOverlay(const std::string& camera, int x, int y, int width, int height, Rgba colour);

}  // namespace perception_detail

}  // namespace umanip
