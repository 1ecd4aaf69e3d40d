// SPDX-License-Identifier: GPL-3.0-or-later
// One station of a measuring move (the virtual pattern's grid points, the Jacobian bootstrap's
// small moves): check the target against the supervisor's soft limits (refused with its reason,
// never clamped), move there, wait until the encoders are at the target and still, then locate
// the feature in `frames` frames whose exposure began after that (a frame exposed while the stage
// moved shows it elsewhere), searching a window around the predicted position first and the whole
// frame if it is not there, and average the image positions and the encoders at each frame's
// exposure. With approach_um, every station is reached from the same side (a move to a point
// short of it first), so the stage's backlash is the same at every measurement. A value type
// stepped once per tick by its task; engine thread.
#pragma once

#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core/mat.hpp>
#include <opencv2/core/types.hpp>

#include "core/engine/Task.h"

namespace umanip {

/// Finds the feature in an image, searching roi (empty: the whole image); px.
using FeatureLocator = std::function<Expected<Eigen::Vector2d>(const cv::Mat&, const cv::Rect&)>;

struct StationPlan {
  std::string stage;
  std::string camera;
  std::vector<double> target_um;
  bool measure = true;                          ///< false: only go there (a return home)
  std::optional<Eigen::Vector2d> predicted_px;  ///< where the feature should be
  int frames = 2;                               ///< measurements averaged
  double settle_tolerance_um = 0.3;             ///< at the target within this, and still
  int search_half_px = 60;                      ///< the window around predicted_px
  double settle_timeout_s = 20.0;               ///< the stage must arrive within this
  std::string what = "the station";             ///< for messages ("grid point 3 of 25")
  /// Backlash: arrive from the same side at every station, from target - approach_um (one entry
  /// per axis, each beyond the stage's play), so each slide is pressed the same way when it is
  /// measured. Empty: straight there.
  std::vector<double> approach_um;
};

class StationVisit {
 public:
  explicit StationVisit(StationPlan plan) : m_plan(std::move(plan)) {}

  enum class State : std::uint8_t { Busy, Done, Failed };
  struct Step {
    State state = State::Busy;
    std::vector<StageCommand> commands;
    std::string message;  ///< what it is doing, or why it failed
    /// Failed because the feature was not found at the station (the locator's NotSupported: not
    /// in the image, or hidden, e.g. the probe's end on a gripper jaw), the stage standing at the
    /// target: the caller may go on to its next station.
    bool not_found = false;
  };
  /// One tick. Done: measured() holds the mean (when the plan measures).
  Step step(const TaskContext& ctx, const FeatureLocator& locate);

  /// The mean image position (px) and encoder position (um per axis) of the measurements.
  const Eigen::Vector2d& imagePx() const noexcept { return m_image_px; }
  const std::vector<double>& stageUm() const noexcept { return m_stage_um; }
  const StationPlan& plan() const noexcept { return m_plan; }

 private:
  enum class Phase : std::uint8_t { Approach, Move, Settle, Measure };
  StationPlan m_plan;
  Phase m_phase = Phase::Approach;
  Timestamp m_move_started{0};
  bool m_approach_sent = false;
  std::optional<Timestamp> m_arrived;
  std::optional<std::vector<double>> m_last_pos;
  std::optional<std::uint64_t> m_last_sequence;
  std::vector<Eigen::Vector2d> m_px;
  std::vector<std::vector<double>> m_um;
  Eigen::Vector2d m_image_px = Eigen::Vector2d::Zero();
  std::vector<double> m_stage_um;
};

/// A task's anchor (PushTask, PatternTask): wait until the stage stands still (its encoders moved
/// less than still_um since the last tick, in norm), then until the feature was measured in a frame
/// of its camera whose exposure began after that (a frame exposed while the stage braked pairs the
/// image with an encoder position off by a micrometre or two). Ready hands out the feature, its
/// position the raw detection in that frame (not the tracked estimate, which after the tip was
/// hidden in contact with a sphere was seen to lag 26 px behind and stay there while the probe
/// stood still: a 9-sphere grid's seventh push then missed its sphere by 50 um), and the encoders
/// at that frame's mid-exposure. A value type stepped once per tick; engine thread.
class StillFeatureWait {
 public:
  StillFeatureWait(std::string stage, std::string camera, std::string feature,
                   double timeout_s = 5.0, double still_um = 0.05)
      : m_stage(std::move(stage)),
        m_camera(std::move(camera)),
        m_feature(std::move(feature)),
        m_timeout_s(timeout_s),
        m_still_um(still_um) {}

  enum class State : std::uint8_t { Waiting, Ready, Failed };
  struct Step {
    State state = State::Waiting;
    FeatureState feature;  ///< Ready: position = the raw detection after the stage stood still
    std::vector<double> stage_um;  ///< Ready: the encoders at that frame's time
    std::string message;           ///< what it waits for, or why it failed
  };
  /// One tick; elapsed_s: since the wait began (Failed after timeout_s).
  Step step(const TaskContext& ctx, double elapsed_s);

 private:
  std::string m_stage;
  std::string m_camera;
  std::string m_feature;
  double m_timeout_s;
  double m_still_um;
  std::optional<std::vector<double>> m_last_pos;
  std::optional<Timestamp> m_still_since;
};

}  // namespace umanip
