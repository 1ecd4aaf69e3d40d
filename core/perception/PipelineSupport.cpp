// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/perception/PipelineSupport.h"

#include <algorithm>

namespace umanip {

namespace perception_detail {

const ImageJacobian* jacobianFor(const PerceptionInput& in, const std::string& camera,
                                 const std::string& stage) {
  if (!in.jacobians) {
    return nullptr;
  }
  auto it = in.jacobians->find({camera, stage});
  return it == in.jacobians->end() ? nullptr : &it->second;
}

bool sameJacobian(const std::optional<ImageJacobian>& held, const ImageJacobian* now) {
  if (!held || !now) {
    return !held && !now;
  }
  return held->cols() == now->cols() && (*held - *now).norm() <= 1e-12 * (1.0 + now->norm());
}

Eigen::Vector3d frameToFrameVelocity(const PerceptionInput& in, const std::string& stage,
                                     const std::optional<Timestamp>& previous_frame,
                                     Timestamp frame) {
  if (in.stages && previous_frame && frame > *previous_frame) {
    auto p0 = in.stages->positionAt(stage, *previous_frame);
    auto p1 = in.stages->positionAt(stage, frame);
    if (p0 && p1 && p0->size() >= 3 && p1->size() >= 3) {
      const double dt = toSeconds(frame - *previous_frame);
      Eigen::Vector3d v;
      for (Eigen::Index i = 0; i < 3; ++i) {
        v(i) = ((*p1)[static_cast<std::size_t>(i)] - (*p0)[static_cast<std::size_t>(i)]) / dt;
      }
      return v;
    }
  }
  return commandedVelocity(in, stage);
}

Eigen::Vector3d commandedVelocity(const PerceptionInput& in, const std::string& stage) {
  Eigen::Vector3d v = Eigen::Vector3d::Zero();
  if (in.commanded_v_um_s) {
    auto it = in.commanded_v_um_s->find(stage);
    if (it != in.commanded_v_um_s->end()) {
      for (std::size_t i = 0; i < 3 && i < it->second.size(); ++i) {
        v(static_cast<Eigen::Index>(i)) = it->second[i];
      }
    }
  }
  return v;
}

FramePtr newFrame(const PerceptionInput& in, const std::string& camera) {
  auto it = in.new_frames.find(camera);
  return it == in.new_frames.end() ? nullptr : it->second;
}

Eigen::Matrix<double, 2, 3> threeColumns(const ImageJacobian& j) {
  Eigen::Matrix<double, 2, 3> j3 = Eigen::Matrix<double, 2, 3>::Zero();
  for (Eigen::Index c = 0; c < std::min<Eigen::Index>(3, j.cols()); ++c) {
    j3.col(c) = j.col(c);
  }
  return j3;
}

vision::ImageMotion motionFor(const ImageJacobian* j) {
  return j ? vision::ImageMotion::fromJacobian(threeColumns(*j)) : vision::ImageMotion{};
}

Overlay roiOverlay(const std::string& camera, int x, int y, int width, int height, Rgba colour) {
  return {Overlay::Shape::Rectangle,
          camera,
          {{double(x), double(y)}, {double(x + width), double(y + height)}},
          0.0,
          1.0,
          colour,
          "roi"};
}

}  // namespace perception_detail

}  // namespace umanip
