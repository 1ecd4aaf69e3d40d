// SPDX-License-Identifier: GPL-3.0-or-later
// What the engine hands a pipeline each tick, built by hand for the perception tests: a frame of
// one camera stamped at its mid-exposure time, the stages' encoder history, the commanded
// velocities and the Jacobians the "engine" holds. The engine's tick comes one frame period after
// the exposure (the frame's latency), as in the engine.
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include <opencv2/core/mat.hpp>

#include "core/perception/Perception.h"

namespace umanip::testing {

struct PerceptionRig {
  double frame_period_s = 1.0 / 30.0;
  StageHistory stages;
  JacobianStore jacobians;
  std::map<std::string, std::vector<double>> commanded_v_um_s;
  std::uint64_t sequence = 0;

  /// One tick with a new frame of `camera` exposed at t_s.
  PerceptionOutput tick(Perception& p, const std::string& camera, const cv::Mat& image,
                        double t_s) {
    auto f = std::make_shared<Frame>();
    f->image = image;
    f->timestamp = fromSeconds(t_s);
    f->sequence = ++sequence;
    f->camera = camera;
    PerceptionInput in;
    in.now = fromSeconds(t_s + frame_period_s);
    in.new_frames[camera] = f;
    in.latest_frames[camera] = f;
    return run(p, in);
  }
  /// One tick without a new frame.
  PerceptionOutput idle(Perception& p, double now_s) {
    PerceptionInput in;
    in.now = fromSeconds(now_s);
    return run(p, in);
  }

 private:
  PerceptionOutput run(Perception& p, PerceptionInput& in) {
    in.stages = &stages;
    in.commanded_v_um_s = &commanded_v_um_s;
    in.jacobians = &jacobians;
    PerceptionOutput out;
    p.perceive(in, out);
    return out;
  }
};

inline bool hasEvent(const PerceptionOutput& out, const std::string& type) {
  for (const auto& [t, m] : out.events) {
    if (t == type) {
      return true;
    }
  }
  return false;
}

}  // namespace umanip::testing
