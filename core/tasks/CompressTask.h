// SPDX-License-Identifier: GPL-3.0-or-later
// Embryo compression (thesis 5.2.3) and the membrane model fit (4.4): the probe stage moves along
// a direction (default: toward a point, the embryo's centre, in x-y) at a constant speed (5 um/s)
// with Velocity commands, finds contact from the force sensor, presses until a maximum force or
// indentation, returns to where it started at the same speed, and fits F = m x'' + b x' + k1 x +
// k2 x^3 to what it recorded (core/estimation/MembraneModel, batch at the end; an RLS runs live).
//
// Phases: baseline (still for baseline_s: the sensor's offset and noise), approach (until the
// tick's mean force exceeds the baseline by contact_sigma standard deviations of a tick mean),
// compress, return (velocity back; the last fraction of a period by a MoveAbsolute to the exact
// start), hold (still for baseline_s: the end baseline), then the fit. The sensor's offset drifts
// (0.02 uN/s in the simulator's config): the samples off the membrane on the way back and during
// the hold give a second baseline, and the rows are corrected by the line through the two. A
// constant force offset matters: at small indentations the fit explains it with k2 (0.1 uN is
// several % of k2 at 50 um). The contact instant within the two ticks around detection is refined
// by a change-point fit on the raw samples (constant baseline, then a jump plus a ramp), so the
// indentation's origin is known to a few sensor samples rather than a tick.
//
// One row per tick: the mean of the tick's force samples (baseline subtracted, divided by the
// cosine between the sensing axis and the motion, so it is the force along the motion), at the
// samples' mean time, and the indentation x = encoder travel along the direction since the contact
// point, interpolated at that time (StageHistory). The fit leaves out rows whose averaging window
// straddles the contact instant, rows within half_window + 1 ticks of the reversal (the smoothed
// x' is wrong there: a smoothing artefact, not noise), rows out of contact (x <= 0) and ticks
// without a sample. The live RLS (telemetry, result "online") skips the same reversal rows but sees
// the forces before the drift correction: a drift of 0.02 uN/s over a 70 s run looks like
// hysteresis and biases its b by several %. Under the supervisor's force warning the speed is
// scaled like every task's.
//
// Variants (thesis 5.2.3, core/estimation/MembraneVariants.h): `variant` picks the fit made at the
// end: the whole cycle, loading and unloading apart (b = 0 on the unloading), the loading only, or
// the offset correction (5.2) for a membrane that does not recover. The result carries the
// variant's reconstruction of every row (predicted_uN) and its force_error_pct.
//
// Force-safe control (force_safe, default on): the thesis's stated goal. Each tick of the
// compression the force now is estimated from the tick's raw samples (a line through them, at the
// tick's time) and the live model predicts the force one control period ahead for a candidate
// speed: F(t + H) = F(t) + k_eff v H, k_eff = dF/dx = k1 + 3 k2 x^2 from the live RLS (or the
// measured slope dF/dt / v when larger: the RLS starts at its prior), H two control periods (the
// command acts until the next tick, whose measurement is one period old when the next command
// acts). The commanded speed is the largest that keeps F(t + H) at or below the limit less a
// margin of force_safe_sigma standard deviations of the force estimate; damping is left out of
// the prediction (slowing down only lowers b x'), and once shaping began the speed never rises
// again (a rise would add b dv at once). The force thus approaches the limit
// geometrically (the gap halves each tick) and the probe reverses when the shaped speed falls
// below force_safe_min_fraction of the set speed: it never has to pass the limit to learn it is
// there. Off: the probe reverses on the first sample at or above the limit (a stop after it was
// passed, by up to k_eff v T plus the noise).
//
// Telemetry, every recorded tick (the window's compression panel plots it): t_s, force_uN, x_um,
// model_uN (the live model's force at the row: x and the commanded speed), m, b, k1, k2 and their
// standard errors se_m... (the RLS's; absent until it has them), fit_error_pct (the live model's
// reconstruction of every row so far with its parameters now, as force_error_pct), limit_uN,
// speed_um_s.
//
// Cancel (Task::stop with StopReason::Cancelled, from the engine's CancelTaskCommand): the task
// returns to its start at the same speed and ends Cancelled there, so the probe never stays in the
// membrane; a second cancel ends it at once, stopping the stage where it is. An emergency stop or a
// safety trip ends it at once (motion is disabled).
// Failures (the stage stops where it is): no contact within max_approach_um, a saturated or stale
// force sensor, a timeout, a stage that cannot be read, a fit that cannot be made.
// Engine thread only (a Task).
#pragma once

#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/engine/Task.h"
#include "core/estimation/MembraneModel.h"
#include "core/estimation/MembraneVariants.h"
#include "core/tasks/EmbryoAlign.h"

namespace umanip::vision {
class ContactFlow;
}

namespace umanip {

struct CompressConfig {
  std::string stage = "probe";
  std::string sensor = "probe";
  /// Motion direction in the stage's frame (normalised); empty: toward toward_um in x-y.
  std::vector<double> direction;
  /// The point to move toward (the embryo's centre, stage frame), used when direction is empty.
  std::vector<double> toward_um;
  /// The sensor's sensing axis in the stage frame; empty: along the motion. The reading is divided
  /// by its cosine with the direction (refused below 0.2: the sensor would not see the push).
  std::vector<double> sensor_axis;
  double speed_um_s = 5.0;          ///< thesis: 5 um/s in and out
  double max_force_uN = 0.0;        ///< required, > 0, below the supervisor's stop threshold
  double max_indentation_um = 300;  ///< stop pressing at this indentation too
  double max_approach_um = 500;     ///< no contact within this travel: fail
  double baseline_s = 0.5;
  double contact_sigma = 5.0;
  double stale_s = 0.1;  ///< no force sample for longer: fail
  double return_tolerance_um = 0.5;
  est::LocalPolyOptions derivative;
  double online_lambda = 1.0;     ///< the live RLS's forgetting factor
  std::string variant = "full";   ///< the end fit: full | split | loading | offset
  bool force_safe = true;         ///< shape the speed so the force never passes max_force_uN
  double force_safe_sigma = 3.0;  ///< margin below the limit, in sigmas of the estimate
  double force_safe_min_fraction = 0.05;  ///< reverse when the shaped speed falls below this
  double timeout_s = 0.0;  ///< 0: from the travel and the speed (with a 50 % margin + 10 s)
  /// Deformation from the images (thesis 5.2.3): the camera whose frames the contact point and
  /// the body are tracked in by Lucas-Kanade (core/vision/ContactFlow), from the approach on.
  /// Empty: encoders only. Needs the probe tip found in that camera (perception's "probe_tip"),
  /// the camera's Jacobian for the stage and toward_um (the body's centre). Tracking starts at
  /// contact and follows the probe's end (the contact point while they touch) and the body.
  std::string vision_camera;
  /// What the end fit uses: "encoders" (the stage's travel since contact) or "vision" (needs
  /// vision_camera). The live model and force-safe control use the encoders either way (they
  /// need a value every tick). If tracking is lost while the encoders say the probe is in
  /// contact, the fit falls back to the encoders and the result says so (deformation_used,
  /// vision_error).
  std::string deformation = "encoders";
  /// Align the probe with the embryo's centre first (core/tasks/EmbryoAlign.h: the top and side
  /// views), then compress along `direction` from there toward the centre found (toward_um is
  /// then computed, and vision takes the alignment's top-view Jacobian for its scale). Needs
  /// direction (the probe's axis); alignment.direction is taken from it.
  bool align = false;
  EmbryoAlignConfig alignment;
  /// Backlash (issue 11): the image feature whose encoder fusion holds the stage's play model
  /// (FeatureState::play_um and slide_offset_um, learnt from the images at the stage's reversals,
  /// core/perception/EncoderFusion.h). The encoders sit on the motors: at the reversal from loading
  /// to unloading they run back through the play before the tool does, so their travel under-
  /// states the unloading's indentation by the play along the push. With a model, the task carries
  /// the slide through the play (slide = clamp(slide, p - b/2, p + b/2) per axis, from where the
  /// model put it when the task began) and the indentation is the slide's travel. Empty, or no
  /// model on that feature when the compression starts: the encoders' travel (result
  /// play_source says which).
  std::string play_feature = "probe_tip";
  /// Learn the play first (as an operator would before a measurement): after the alignment (or
  /// from the start without one) the probe moves play_stroke_um back from the embryo along the
  /// push and forth again play_cycles times, waiting play_frames fresh detections of play_feature
  /// at each end, so its encoder fusion learns the play at the reversals in view. Away from the
  /// membrane: nothing is pressed. It needs the feature tracked and the engine's Jacobian of its
  /// camera for the stage (a calibration or a bootstrap); without them the compression runs on
  /// the model the fusion has (or the encoders), and the result's play_note says why.
  bool learn_play = true;
  double play_stroke_um = 10.0;
  int play_cycles = 2;
  int play_frames = 3;
  double play_timeout_s = 30.0;
};

Status checkCompressConfig(const CompressConfig& c);

/// One recorded tick.
struct CompressSample {
  double t_s = 0.0;         ///< since the task started (mean time of the tick's samples)
  double force_uN = 0.0;    ///< along the motion, baseline subtracted
  double reading_uN = 0.0;  ///< the sensor's mean reading, baseline subtracted
  double x_um = 0.0;        ///< indentation the fit uses (after the task: the chosen source)
  /// Travel since the contact point, from the encoders through the play model (play_feature);
  /// the encoders' own travel without one.
  double x_encoder_um = 0.0;
  double x_motor_um = 0.0;  ///< the encoders' own travel since the contact point
  /// From the images (contact point less body, along the push), NaN without vision.
  double x_vision_um = std::numeric_limits<double>::quiet_NaN();
  bool loading = true;  ///< before the reversal
  bool held = false;    ///< the tick had no sample (force repeated, not fitted)
  bool used = false;    ///< entered the fit
  double predicted_uN = 0.0;
};

class CompressTask final : public Task {
 public:
  explicit CompressTask(CompressConfig config);
  std::string name() const override { return "compress"; }
  Expected<std::vector<PlannedTarget>> start(const TaskContext& ctx) override;
  TaskStep step(const TaskContext& ctx) override;
  std::vector<std::string> stages() const override { return {m_config.stage}; }
  nlohmann::json result() const override;

  /// Cancelled: return to the start at the same speed, then end Cancelled (true). Other reasons:
  /// end now (false).
  bool stop(const TaskContext& ctx, StopReason why) override;
  /// Every recorded row (after the task ended: with used and predicted_uN filled).
  const std::vector<CompressSample>& samples() const noexcept { return m_samples; }
  /// The batch fit, once the task succeeded (the variant's main least squares).
  const std::optional<est::MembraneFit>& fit() const noexcept { return m_fit; }
  /// The cycle the end fit saw (drift corrected; the fit and scored masks), once it was made.
  const est::CycleSeries& cycle() const noexcept { return m_cycle; }
  /// The variant's fit and reconstruction, once the task succeeded.
  const std::optional<est::VariantFit>& variantFit() const noexcept { return m_variant_fit; }
  /// The live model's parameters now (the RLS), and how many updates it has had.
  est::MembraneParams liveParams() const {
    return m_online ? m_online->params() : est::MembraneParams{};
  }
  long liveUpdates() const { return m_online ? m_online->updates() : 0; }

 private:
  enum class Phase { Align, Play, Baseline, Approach, Compress, Return, Settle, Hold, Done };
  /// The compression's geometry from where the stage is (direction, sensing axis, limits, the
  /// live model); the far point along the push it may reach.
  Expected<std::vector<double>> prepare(const TaskContext& ctx, const std::vector<double>& pos);
  TaskStep fail(TaskStep s, const std::string& why);
  TaskStep finish(TaskStep s, const TaskContext& ctx);
  std::optional<double> travelAt(const TaskContext& ctx, Timestamp t) const;
  /// The play model's slide - encoder along the push at t (between the last tick and this one: the
  /// slide carried from the last tick through the encoders' path); 0 without a model.
  double playOffsetAt(const TaskContext& ctx, Timestamp t) const;
  /// Carries the slide to the newest encoders (once a tick, before anything reads it).
  void updatePlay(const TaskContext& ctx);
  /// The play model from play_feature's encoder fusion, where it has put the slide now.
  void readPlay(const TaskContext& ctx);
  /// After prepare(): the play's strokes (Phase::Play) when learn_play and they can be made, else
  /// the reason in m_play_note (the baseline then begins).
  void beginPlay(const TaskContext& ctx);
  TaskStep stepPlay(const TaskContext& ctx);
  void refineContact(const TaskContext& ctx, const std::vector<ForceSample>& window);
  std::vector<double> velocity(double sign, const TaskContext& ctx) const;
  std::vector<double> velocityAt(double speed_um_s) const;
  /// Force-safe control: the largest speed (>= 0) that keeps the force predicted one horizon
  /// ahead below the limit's margin, from the tick's samples; sets m_force_now_uN.
  double safeSpeed(const TaskContext& ctx, const std::vector<ForceSample>& tick, double x_um);
  /// Vision: starts the tracker (first approach tick), then tracks each new frame; a failure
  /// stops vision for the run (vision_error) without failing the task.
  void trackVision(const TaskContext& ctx, TaskStep& s);
  /// The vision deformation (um, from the reference frame) at t (s since the start), linear
  /// between the tracked frames (extrapolated past the newest by its last slope).
  std::optional<double> visionAt(double t_s) const;

  CompressConfig m_config;
  Phase m_phase = Phase::Baseline;
  bool m_cancel = false;  ///< stop(Cancelled) asked for the return
  bool m_cancelled = false;
  Timestamp m_start{0};
  std::vector<double> m_start_um;
  std::vector<double> m_dir;
  double m_cos = 1.0;
  double m_timeout_s = 0.0;
  // Force bookkeeping.
  std::optional<Timestamp> m_last_sample_t;
  std::vector<double> m_baseline_means;
  std::vector<double> m_baseline_raw;
  double m_baseline_uN = 0.0;
  double m_baseline_t_s = 0.0;                  ///< mean time of the baseline's samples
  double m_post_sum = 0.0, m_post_t_sum = 0.0;  ///< the end baseline (free return and hold)
  std::size_t m_post_n = 0;
  double m_hold_start_s = 0.0;
  double m_sigma_mean_uN = 0.0;
  double m_sigma_raw_uN = 0.0;
  double m_threshold_uN = 0.0;
  std::vector<ForceSample> m_prev_tick;
  double m_last_mean_uN = 0.0;
  // Contact and the record.
  double m_contact_travel_um = 0.0;
  double m_contact_t_s = 0.0;
  double m_max_force_uN = 0.0;
  double m_max_indentation_um = 0.0;
  double m_max_travel_um = 0.0;
  std::optional<std::size_t> m_reversal_row;
  int m_out_of_contact_rows = 0;
  bool m_recording = false;
  std::vector<CompressSample> m_samples;
  std::optional<est::OnlineMembraneEstimator> m_online;
  std::optional<est::MembraneFit> m_fit;
  std::optional<est::VariantFit> m_variant_fit;
  est::CycleSeries m_cycle;
  est::MembraneVariant m_variant = est::MembraneVariant::Full;
  double m_speed_now_um_s = 0.0;   ///< the speed commanded at the last tick (along m_dir)
  double m_force_now_uN = 0.0;     ///< force-safe: the estimate at the last tick
  double m_peak_sample_uN = 0.0;   ///< the largest raw sample along the motion, recorded rows
  double m_min_shaped_um_s = 0.0;  ///< the lowest shaped speed commanded
  int m_shaped_ticks = 0;
  std::vector<double> m_row_speed_um_s;  ///< the speed commanded during each row
  // The play model (play_feature): per axis the play (um), slide - encoder at the last update, and
  // the encoders then.
  std::vector<double> m_play_um;
  std::vector<double> m_slide_off_um;
  std::vector<double> m_play_pos_um;
  std::vector<double> m_play_prev_off_um, m_play_prev_pos_um;  ///< the same, a tick before
  double m_contact_play_um = 0.0;                              ///< playOffsetAt the contact instant
  double m_max_play_shift_um = 0.0;  ///< the largest play correction of a row
  std::string m_play_source = "none";
  // Learning the play (learn_play): the strokes' targets, the one moved to, whether it was
  // commanded and reached (when), the fresh detections seen there, and why it was not learnt.
  std::vector<std::vector<double>> m_play_targets;
  std::size_t m_play_index = 0;
  bool m_play_commanded = false;
  std::optional<double> m_play_reached_t_s;
  double m_play_last_frame_t_s = 0.0;
  int m_play_seen = 0;
  Timestamp m_play_t0{0};
  bool m_play_learnt = false;
  bool m_play_reported = false;  ///< the event saying how the play was taken has been sent
  std::string m_play_note;
  std::optional<EmbryoAlignment> m_align;
  std::optional<Eigen::MatrixXd> m_align_jacobian;  ///< the top view's, from the alignment
  // Vision (vision_camera set).
  std::shared_ptr<vision::ContactFlow> m_flow;
  std::uint64_t m_flow_seq = 0;
  double m_um_per_px = 0.0;                         ///< along the push's image direction
  std::vector<std::pair<double, double>> m_vision;  ///< (frame t s since start, um)
  std::optional<double> m_vision_origin_um;         ///< at the contact instant
  std::string m_vision_error;
  nlohmann::json m_result = nlohmann::json::object();
};

}  // namespace umanip
