// SPDX-License-Identifier: GPL-3.0-or-later
// Experiment "embryo-compress" (thesis 5.2.3): a zebrafish embryo (SimWorld::setEmbryo, with its
// true membrane parameters) on the simulated workstation in lockstep; the probe tip at the egg's
// equator height, gap_um from its membrane, on the line through the centre along the probe's own
// horizontal direction (the thesis aligns the probe with the embryo so the load is uniaxial); the
// engine's CompressTask presses toward the centre at speed_um_s until max_force_uN, returns at the
// same speed, and fits the membrane model (4.40). The fit is compared with the simulator's truth.
//
// The sensing axis given to the task is the instrument's geometry from the config (the probe's
// long axis: sim.force.probe.axis, or the probe's azimuth and tilt), not a value read from the
// simulator; the sensor sees the membrane force times the cosine of the probe's tilt.
#pragma once

#include <cstdint>
#include <functional>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "app/experiments/Experiment.h"
#include "app/session/ProbeAxis.h"
#include "core/tasks/CompressTask.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

struct EmbryoRigOptions {
  sim::EmbryoSpec embryo;  ///< the truth (centre, diameter, m, b, k1, k2)
  double gap_um = 20.0;    ///< free travel from the tip to the membrane at the start
  /// The task's config: stage, sensor, direction, toward_um and sensor_axis are filled in.
  CompressConfig task;
  /// > 0: request the task's cancel (return to start) this long after it started (sim time).
  double cancel_after_s = 0.0;
  /// Move the embryo this far away along the push (so nothing is touched: tests a failure).
  double embryo_offset_um = 0.0;
  /// The tick camera's (fine) image size for this run; {0, 0}: the config's. The compression uses
  /// no image (the force sensor and the encoders only) and the camera only paces the engine's
  /// tick, but rendering a 1024 x 768 frame with a 1.4 mm embryo in it takes ~0.1 s: a 160 x 120
  /// frame makes a run ~30 times faster with the same physics.
  int tick_camera_width_px = 160, tick_camera_height_px = 120;
  /// Deformation from vision (task.vision_camera set): the fine camera's image size and zoom
  /// instead (the frames are tracked), the focal plane at the equator, and the scene placed so
  /// that the contact point lies vision_contact_offset of the view's smaller half-size from its
  /// centre, toward the probe (the rest of the view: the yolk's texture).
  int vision_width_px = 480, vision_height_px = 360;
  double vision_zoom = 2.0;
  double vision_contact_offset = 0.6;
  /// Align from the views first (CompressConfig::align): the embryo at the fine view's centre,
  /// the whole fine view at vision_zoom (the ring must be seen), every camera rendered, and the
  /// tip started misalign_side_um sideways (the horizontal normal to the push) and misalign_z_um
  /// up from the line through the centre.
  bool align = false;
  /// The stage's play for the task (CompressConfig::play_feature, issue 11's backlash), as an
  /// operator's session has it: before the dish with the embryo goes under the probe, the tip is
  /// found in the fine view (the encoders-only rig places it at the view's centre, the embryo
  /// beyond it) and the session's Jacobian is measured; then the compression itself moves the
  /// probe play_stroke_um back from the membrane and forth again play_cycles times in view before
  /// its baseline (CompressConfig::learn_play, as in the window), so the encoder fusion learns the
  /// play at the reversals (core/perception/EncoderFusion.h). Not with align.
  bool learn_play = true;
  double play_stroke_um = 10.0;
  int play_cycles = 2;
  double misalign_side_um = 0.0;
  double misalign_z_um = 0.0;
  RunFolder* run = nullptr;
  std::function<void(double, const std::string&)> progress;
};

struct EmbryoRun {
  TaskPhase phase = TaskPhase::Idle;
  std::string message;
  nlohmann::json result;  ///< the task's result JSON
  std::vector<CompressSample> samples;
  std::vector<double> start_um, end_um;  ///< probe stage, before and after (encoders)
  double force_range_uN = 0.0;
  double force_stop_uN = 0.0;
  double time_s = 0.0;  ///< simulated time of the task
  /// The simulator's truth (scoring only): the largest membrane force of the run (every physics
  /// step) and the membrane's true indentation per recorded row (at the row's tick).
  double true_peak_force_uN = 0.0;
  /// The simulator's true indentation at each recorded row's time (NaN where no tick was near).
  std::vector<double> true_x_um;
  est::CycleSeries cycle;       ///< what the task's end fit saw
  std::vector<double> play_um;  ///< the probe tip's play model when the compression began (um)
  /// With align: the true distance of the embryo's centre from the probe's line (through the true
  /// tip along the push) when the alignment ended, its horizontal and vertical parts (NaN: none).
  double alignment_error_um = std::numeric_limits<double>::quiet_NaN();
  double alignment_side_um = std::numeric_limits<double>::quiet_NaN();
  double alignment_z_um = std::numeric_limits<double>::quiet_NaN();
};

/// Builds the simulated workstation with the embryo and the engine, runs the CompressTask to its
/// end and returns what it did. Errors: the simulator's or the engine's (a safety trip is an
/// error: SafetyStop or HardwareFault); the task's own failure is a run with phase Failed.
Expected<EmbryoRun> runEmbryoCompression(const nlohmann::json& config, std::uint64_t seed,
                                         const EmbryoRigOptions& options);

void registerEmbryoExperiment(ExperimentRegistry& registry);

}  // namespace umanip
