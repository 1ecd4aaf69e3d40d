// SPDX-License-Identifier: GPL-3.0-or-later
// Experiment "autofocus" (thesis 3.1.4) and the rig it shares with the sim tests: the simulated
// workstation in lockstep (ManualClock), the fine top camera at a zoom, one target in view (the
// lithographic calibration glass or a single microsphere), a focus measure on a region of
// interest, and the focus drive moved at its finite speed. Each measurement commands the drive,
// advances simulated time until the drive has arrived and a frame whose whole exposure came after
// the arrival has been delivered, and evaluates the measure on that frame (measureAt, for sweeps),
// or the engine of a Session opened on the workstation runs its AutofocusTask, which does the same
// one tick at a time (runTask, what the experiment measures). The truth is the drive
// position at which the target's depth (SimWorld's convention: d = r3 . (p - (0, 0, focus))) is
// zero, from the camera's true angles.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include <nlohmann/json.hpp>
#include <opencv2/core/types.hpp>

#include "app/experiments/Experiment.h"
#include "app/session/Session.h"
#include "core/tasks/AutofocusTask.h"
#include "core/vision/Focus.h"
#include "devices/api/Clock.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

struct AutofocusRigOptions {
  double zoom = 4.0;
  /// "sphere": one microsphere of sphere_um at the image centre, focused at its equator;
  /// "glass": squares of calibration glass (feature half the pitch) on the glass surface z = 0
  /// (the simulator renders every square of the view with its blur: ~0.2 s a defocused frame);
  /// "empty": nothing in the view (the bare glass surface), for the task's refusal.
  std::string target = "sphere";
  double glass_pitch_um = 40.0;
  double sphere_um = 40.0;
  vision::FocusMeasure measure = vision::FocusMeasure::NormalizedVariance;
  /// The drive's start position relative to the target's nominal height (the initial defocus).
  double start_offset_um = 0.0;
};

class AutofocusRig {
 public:
  static Expected<std::unique_ptr<AutofocusRig>> create(const nlohmann::json& config,
                                                        std::uint64_t seed,
                                                        const AutofocusRigOptions& options);

  /// Moves the focus drive to focus_um, waits for a fresh frame (simulated time) and returns the
  /// focus measure on the ROI. Errors: focus_um outside the drive's limits (OutOfRange), no frame
  /// within 2 s after the arrival (Timeout), a focus-measure error.
  Expected<double> measureAt(double focus_um);
  /// The task's config for this rig: the fine camera, the rig's ROI and measure, range_um centred
  /// on the start, and the given resolution and coarse step.
  AutofocusConfig taskConfig(double range_um, double resolution_um,
                             double coarse_step_um = 0.0) const;
  /// Runs the engine's AutofocusTask (what the GUI's Autofocus runs) on this workstation in
  /// lockstep, and returns the task's result JSON (best_focus_um, best_value, evaluations,
  /// error_bound_um, history, time_s). Errors: the engine's, or the task's failure message.
  Expected<nlohmann::json> runTask(const AutofocusConfig& config,
                                   const std::function<void(double)>& progress = {});

  double trueFocusUm() const noexcept { return m_true_focus_um; }
  double dofUm() const noexcept { return m_dof_um; }
  double startFocusUm() const noexcept { return m_start_um; }
  double minFocusUm() const;
  double maxFocusUm() const;
  const cv::Rect& roi() const noexcept { return m_roi; }
  /// Simulated time since the rig was ready (drive motion and frames).
  double elapsedS() const;
  /// Frames the fine camera exposed since the rig was ready (used or discarded while moving).
  int framesExposed() const noexcept { return m_frames; }
  int measurements() const noexcept { return m_measurements; }
  /// The frame the last measureAt() measured (null before).
  const FramePtr& lastFrame() const noexcept { return m_last_frame; }
  sim::SimWorld& world() { return *m_world; }

 private:
  AutofocusRig() = default;
  Status advance(Duration d);

  std::shared_ptr<ManualClock> m_clock;
  std::shared_ptr<sim::SimWorld> m_world;  ///< the truth: scene and score only
  std::unique_ptr<Session> m_session;      ///< the loop (AutofocusTask runs in its engine)
  AutofocusRigOptions m_opt;
  cv::Rect m_roi;
  double m_true_focus_um = 0.0;
  double m_dof_um = 0.0;
  double m_start_um = 0.0;
  Timestamp m_t0{0};
  std::uint64_t m_seq0 = 0;
  bool m_have_seq0 = false;
  std::uint64_t m_last_seq = 0;
  int m_frames = 0;
  int m_measurements = 0;
  FramePtr m_last_frame;
};

void registerAutofocusExperiment(ExperimentRegistry& registry);

}  // namespace umanip
