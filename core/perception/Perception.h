// SPDX-License-Identifier: GPL-3.0-or-later
// The perception hook of the engine tick: pipelines turn the newest frames into named features and
// overlays (DESIGN.md "Data flow"). The engine does not know how; the Session plugs in the
// pipelines of core/perception (probe tip with encoder fusion, sphere map, ...), tests plug in
// something small. Everything a pipeline needs comes in PerceptionInput: the frames, the stages'
// encoder history, the velocities commanded at the previous tick and the image-to-stage Jacobians
// the engine holds now (from the calibration store, a bootstrap or a calibration task). A pipeline
// never reads the engine back.
#pragma once

#include <cstdint>
#include <deque>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "core/control/InteractionMatrix.h"
#include "devices/api/Camera.h"
#include "devices/api/Clock.h"

namespace umanip {

struct PointPx {
  double u_px = 0.0;
  double v_px = 0.0;
};

struct Rgba {
  std::uint8_t r = 255, g = 255, b = 255, a = 255;
};

/// A shape to draw over one camera's image, in that image's pixels.
struct Overlay {
  enum class Shape : std::uint8_t {
    Point,      ///< points[0]
    Circle,     ///< centre points[0], radius_px
    Rectangle,  ///< corners points[0] (min u, min v) and points[1] (max u, max v)
    Polyline,   ///< points, open
  };
  Shape shape = Shape::Point;
  std::string camera;  ///< "coarse", "fine", "side"
  std::vector<PointPx> points;
  double radius_px = 0.0;
  double line_width_px = 1.0;
  Rgba colour;
  std::string label;  ///< "target", "probe_tip", "roi", "path"
};

/// A tracked image feature (probe tip, gripper centre, a sphere).
struct FeatureState {
  std::string name;
  std::string camera;
  PointPx position;  ///< the pipeline's best estimate (fused with the encoders where it can)
  bool valid = false;
  double frame_t_s = 0.0;  ///< mid-exposure time of the frame it was measured in
  /// The raw detection in that frame (what the image alone says), when there was one: a task that
  /// estimates a Jacobian or a calibration measures this, not the fused position, which already
  /// depends on a Jacobian.
  bool detected = false;
  PointPx measured;
  /// The encoder fusion's play model of the stage the feature rides on (EncoderFusion::Estimate),
  /// per axis at the frame's exposure: the play learnt (um) and slide - encoder (um). Empty when
  /// the pipeline has none.
  std::vector<double> play_um;
  std::vector<double> slide_offset_um;
};

/// Encoder positions of every stage over the last ticks, to look up where a stage was when a
/// frame was exposed (latency compensation, encoder fusion).
class StageHistory {
 public:
  explicit StageHistory(std::size_t capacity = 64) : m_capacity(capacity) {}
  void record(const std::string& stage, Timestamp t, std::vector<double> position_um);
  /// Linear interpolation at t, clamped to the oldest/newest record; nullopt without records.
  std::optional<std::vector<double>> positionAt(const std::string& stage, Timestamp t) const;
  std::optional<std::vector<double>> latest(const std::string& stage) const;

 private:
  struct Entry {
    Timestamp t;
    std::vector<double> p;
  };
  std::size_t m_capacity;
  std::map<std::string, std::deque<Entry>> m_entries;
};

/// The feature's slide - encoder (um per axis; FeatureState::slide_offset_um, at its frame)
/// carried to the stage's newest encoders through the play (FeatureState::play_um): a slide stays
/// where it is while its encoder moves inside the play. nullopt without a play model or encoders.
std::optional<std::vector<double>> slideOffsetNow(const FeatureState& f, const StageHistory& h,
                                                  const std::string& stage);

/// Image-to-stage Jacobians (px per um) by (camera, stage), from calibration.
using JacobianKey = std::pair<std::string, std::string>;
using JacobianStore = std::map<JacobianKey, ImageJacobian>;

struct PerceptionInput {
  Timestamp now{0};
  /// Per camera: the frame that arrived at this tick, or nullptr when none did.
  std::map<std::string, FramePtr> new_frames;
  /// Per camera: the newest frame seen so far (may be older than this tick).
  std::map<std::string, FramePtr> latest_frames;
  /// The stages' encoders up to this tick (read before perception runs).
  const StageHistory* stages = nullptr;
  /// The velocity each stage was commanded at the previous tick (um/s per axis; absent: none).
  const std::map<std::string, std::vector<double>>* commanded_v_um_s = nullptr;
  /// The Jacobians the engine holds now; absent key: not known yet.
  const JacobianStore* jacobians = nullptr;
};

struct PerceptionOutput {
  std::map<std::string, FeatureState> features;  ///< by name: "probe_tip", "gripper_centre"
  std::vector<Overlay> overlays;                 ///< ROIs, detections
  /// Something worth an event (a tip acquired or lost): type and message; the engine logs them.
  std::vector<std::pair<std::string, std::string>> events;
};

/// Called on the engine thread only, once per tick.
class Perception {
 public:
  virtual ~Perception() = default;
  virtual void perceive(const PerceptionInput& in, PerceptionOutput& out) = 0;
};

}  // namespace umanip
