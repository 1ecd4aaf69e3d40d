// SPDX-License-Identifier: GPL-3.0-or-later
// The engine (DESIGN.md "Data flow and threads"): one tick per frame of the tick camera. A tick
//   1. reads the emergency-stop flag, 2. applies queued commands, 3. takes the newest frame of each
//   camera (older ones were dropped by the mailbox and are counted), reads the stages and drains
//   the force sensors, 4. runs perception and the estimators, 5. checks device health and the
//   watchdogs, 6. steps the active task, 7. lets the safety supervisor veto its commands, 8.
//   checks the emergency-stop flag again and actuates, 9. records the samples and publishes one
//   immutable Snapshot.
// Two ways to run it:
//   lockstep (ManualClock; tests, the headless runner): runTicks(n) on the calling thread advances
//     the clock to the next tick, calls workstation.advanceTo(t), and ticks, as fast as possible.
//     The next tick is the tick camera's next frame arrival plus EngineConfig::tick_phase_s when
//     the workstation can tell it (the simulator), else one period after the last. Between calls
//     the caller may advance the clock and the workstation by less than a period (finer
//     ground-truth sampling); the ticks stay where they were.
//   real time (start()/stop(); the GUI): its own std::thread sleeps to each frame time; with a
//     ManualClock it advances it by one period per tick (a simulator paced at wall-clock speed),
//     with a real clock it reads it; it calls advanceTo when the workstation has one.
// Tasks start by the one StartTaskCommand; pushCommand returns its id, which TaskState and the
// task's events carry. Estimators (core/engine/Estimator.h) run every tick in the background.
// samples.csv is long: one row per number per tick (t_s, tick, task_id, name, value): the stages'
// encoders and commanded velocities, the forces, the tick's duration, the task's and the
// estimators' telemetry, and the caller's extra numbers.
// Thread safety: pushCommand, latestSnapshot, emergencyStop, resetEmergencyStop, isRunning: any
// thread. initialize, runTicks, runUntil, start, stop: one controlling thread (not the engine's);
// runTicks/runUntil are refused while the real-time thread runs.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "core/engine/Commands.h"
#include "core/engine/DeviceHandle.h"
#include "core/engine/Estimator.h"
#include "core/engine/SafetySupervisor.h"
#include "core/engine/Snapshot.h"
#include "core/engine/Task.h"
#include "core/perception/Perception.h"
#include "devices/api/Workstation.h"

namespace umanip {

class RunFolder;

struct EngineConfig {
  std::string tick_camera = "fine";  ///< the top camera whose frame rate sets the tick
  double frame_period_s = 0.0;       ///< 0: 1 / tick camera's frameRateHz()
  /// Lockstep: each tick falls when the tick camera's next frame arrives in its mailbox
  /// (Workstation::nextFrameArrival) plus tick_phase_s, as on a bench, whose loop waits on its
  /// camera: the newest frame is then one frame period old (from mid-exposure) plus the phase.
  /// false, or a workstation that cannot tell: a grid one period apart from the first tick, whose
  /// phase against the frames depends on when the run started (up to one more period of age).
  bool tick_on_frame = true;
  double tick_phase_s = 0.0;  ///< [0, frame period): the bench's transfer and wake-up delay
  SafetyConfig safety;
  JacobianStore jacobians;  ///< (camera, stage) -> px per um, known at start
  /// Background jobs, stepped every tick in this order.
  std::vector<std::shared_ptr<Estimator>> estimators;
  /// Extra numbers for samples.csv, computed on the engine thread after each tick (the
  /// experiments log ground truth this way): name -> value.
  std::function<std::map<std::string, double>(const Snapshot&)> extra_sample;
  std::size_t recent_events = 32;  ///< kept in each snapshot
};

class Engine {
 public:
  /// perception may be null (no features). run may be null (no run folder).
  Engine(Workstation& workstation, EngineConfig config, std::shared_ptr<Perception> perception,
         RunFolder* run = nullptr);
  ~Engine();
  Engine(const Engine&) = delete;
  Engine& operator=(const Engine&) = delete;

  /// Checks the config and the devices (the tick camera exists, stages have axes), builds the
  /// device wrappers, opens samples.csv. Devices must already be active. Call once.
  Status initialize();

  /// Lockstep: n ticks on the calling thread. Needs a ManualClock. Stops early and returns the
  /// error if the clock or the simulator refuses to advance.
  Status runTicks(std::size_t n);
  /// Lockstep until pred(snapshot) holds or max_ticks passed; true when pred held.
  Expected<bool> runUntil(const std::function<bool(const Snapshot&)>& pred, std::size_t max_ticks);

  /// Real time: starts the engine thread; stop() joins it (stops the task and every stage).
  Status start();
  void stop();
  bool isRunning() const noexcept { return m_running.load(); }

  /// Queues a command for the next tick; returns its id (for StartTaskCommand: the task's id).
  CommandId pushCommand(Command command);
  SnapshotPtr latestSnapshot() const;
  /// Sets the latched emergency-stop flag and stops every stage now, from the calling thread.
  void emergencyStop();
  /// Clears the emergency stop (and the latch it caused) at the next tick.
  void resetEmergencyStop();

  double periodS() const noexcept { return m_period_s; }
  const SafetySupervisor& supervisor() const noexcept { return m_supervisor; }

 private:
  void tick();
  void applyCommand(Command& c, CommandId id, SafetyActions& actions);
  void setCamera(const SetCameraCommand& c, double t_s);
  void startTask(std::shared_ptr<Task> task, TaskId id, SafetyActions& actions);
  /// Asks the running task to stop (Task::stop); ends it unless it winds down by itself.
  void stopTask(StopReason why, const std::string& message);
  void endTask(TaskPhase phase, std::string message);
  void installJacobian(const JacobianKey& key, const ImageJacobian& j, const std::string& source,
                       double t_s, bool* refused);
  void execute(SafetyActions& actions);
  void actuate(const std::vector<StageCommand>& commands);
  void event(EngineEvent e);
  void taskEvent(const TaskEvent& e, double t_s);
  void stopAllStages();
  void threadMain();
  TaskContext context() const;
  void recordSamples(const Snapshot& snap, double duration_s);
  void senseCameras(PerceptionInput& pin, std::map<std::string, double>& frame_age, Timestamp now);
  void senseForces(std::map<std::string, std::vector<ForceSample>>& forces,
                   std::map<std::string, double>& sample_age, Timestamp now, double t_s);
  void runEstimators(double t_s);
  void stepTask(const std::map<std::string, std::vector<double>>& positions, double t_s,
                SafetyActions& actions);
  SnapshotPtr publish(const PerceptionInput& pin, const std::map<std::string, double>& frame_age,
                      const std::map<std::string, std::vector<double>>& positions,
                      const std::map<std::string, std::vector<ForceSample>>& forces,
                      const std::map<std::string, double>& sample_age, double t_s);

  Workstation& m_ws;
  EngineConfig m_config;
  std::shared_ptr<Perception> m_perception;
  RunFolder* m_run;
  SafetySupervisor m_supervisor;
  std::map<std::string, double> m_force_stops;  ///< the supervisor's stop per sensor (config)
  bool m_initialized = false;
  double m_period_s = 1.0 / 30.0;
  std::optional<Timestamp> m_next_lockstep_tick;  ///< runTicks's next tick (see runTicks)
  /// The lockstep tick after t (the workstation is at t): the tick camera's next frame arrival
  /// plus the phase, or t + period.
  Timestamp nextLockstepTick(Timestamp t) const;

  // Engine-thread state.
  std::map<std::string, std::unique_ptr<StageHandle>> m_stages;
  std::vector<std::unique_ptr<DeviceHandle>> m_others;  ///< cameras, sensors, zoom, light
  std::map<std::string, DeviceHandle*> m_camera_handles, m_force_handles;  ///< in m_others
  DeviceHandle* m_zoom_handle = nullptr;   ///< the zoom/focus drive's, in m_others
  DeviceHandle* m_light_handle = nullptr;  ///< the backlight's, in m_others
  std::optional<OpticsView> m_optics;      ///< read this tick
  std::map<std::string, FramePtr> m_latest_frames;
  std::map<std::string, Timestamp> m_last_frame_time;
  std::map<std::string, std::uint64_t> m_frames_received, m_frames_dropped, m_last_sequence;
  std::map<std::string, std::uint64_t> m_stream_failures;  ///< StreamStats::failures seen
  std::map<std::string, Timestamp> m_last_sample_time;
  std::map<std::string, double> m_latest_force;
  std::map<std::string, std::vector<ForceSample>> m_tick_forces;  ///< drained this tick (tasks)
  StageHistory m_history{128};
  PerceptionOutput m_perceived;
  std::shared_ptr<Task> m_task;
  TaskId m_task_id = 0;
  bool m_task_stopping = false;
  TaskState m_task_state;
  std::map<std::string, double> m_estimator_telemetry;
  std::vector<Overlay> m_task_overlays;
  std::map<std::string, std::vector<double>> m_last_velocity_cmd;
  std::deque<EngineEvent> m_events;
  TickTiming m_timing;
  double m_jitter_sq_sum = 0.0;
  std::optional<Timestamp> m_prev_tick;
  std::optional<std::chrono::steady_clock::time_point> m_prev_wall;
  std::uint64_t m_tick = 0;
  bool m_estop_seen = false;
  bool m_samples_open = false;
  bool m_record_failed = false;  ///< a run-folder write failed (reported once)

  // Cross-thread.
  mutable std::mutex m_command_mutex;
  std::vector<std::pair<CommandId, Command>> m_commands;
  CommandId m_next_command_id = 1;
  mutable std::mutex m_snapshot_mutex;
  SnapshotPtr m_snapshot;
  std::atomic<bool> m_estop{false};
  std::atomic<bool> m_estop_reset{false};
  std::atomic<bool> m_running{false};
  std::atomic<bool> m_stop_requested{false};
  std::mutex m_thread_mutex;
  std::condition_variable m_thread_cv;
  std::thread m_thread;
};

}  // namespace umanip
