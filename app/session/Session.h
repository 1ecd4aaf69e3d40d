// SPDX-License-Identifier: GPL-3.0-or-later
// The Session: the one composition root of a workstation (DESIGN.md "Layers"). The window, the
// command line and every experiment open one. From a config and a workstation built by the one
// factory (app/workstation: simulated or lab) it builds
//   - the perception pipelines, composed (SessionPerception.cpp, the config's "perception"): the
//     probe tip of the fine camera (found by searching the image, tracked, fused with the
//     encoders), the sphere map of the fine camera, the gripper opening (with a gripper stage), the
//     probe tip in the side camera (with a side camera),
//   - the engine (tick camera, safety thresholds from the config and the sensors' ranges),
//   - the task factory (servo, trajectory, autofocus, calibrate, push, compress, bootstrap),
//   - the calibration store and its keeper (the Jacobian of every camera and stage at the zoom
//     now, loaded at start and after every zoom change, with a fallback to the nearest zoom that
//     says so; every accepted calibration saved),
//   - the online recalibration of the probe camera (OnlineRecalibration.h; config
//     session.online_calibration, default true): the magnification re-estimated from the probe tip
//     and the encoders while and after the zoom turns, its Jacobian installed once converged,
//   - the session record (a run folder: config.json with the program's version and commit,
//     events.jsonl, samples.csv).
//
// The truth firewall: a Session is handed a Workstation of devices/api interfaces and nothing
// else; this library does not link the simulator (tests/unit/LayeringTest checks the includes). An
// experiment that scores against the simulator's truth holds the SimWorld beside the session.
//
// Two pacings: RealTime (the window: the engine's own thread, start()) and Lockstep (experiments,
// tests: the caller ticks, tick()/run()). Thread safety: open, start, close and the lockstep calls
// from one controlling thread; engine(), tasks() and the read-only accessors from any thread once
// open (the engine and the task factory are thread-safe for what they offer).
#pragma once

#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "core/control/ServoLaw.h"
#include "core/engine/Engine.h"
#include "core/engine/RunFolder.h"
#include "core/engine/TaskRunner.h"
#include "core/tasks/TaskFactory.h"
#include "devices/api/Workstation.h"

namespace umanip {

class CalibrationKeeper;
class CompositePerception;
class GripperPipeline;
class Perception;
class ProbeTipPipeline;
class SideTipPipeline;
class SphereMap;
class SharedCalibrationStore;

struct SessionOptions {
  enum class Pacing : std::uint8_t { RealTime, Lockstep };
  Pacing pacing = Pacing::RealTime;

  /// Where the session record goes. Default: a new runs/<UTC timestamp>/ under the XDG data
  /// directory ($XDG_DATA_HOME/micromanip, else ~/.local/share/micromanip). Folder: record_dir,
  /// which must not hold a run unless overwrite_record. None: no record.
  enum class Record : std::uint8_t { Default, Folder, None };
  Record record = Record::Default;
  std::filesystem::path record_dir;
  bool overwrite_record = false;
  /// An already open run folder to record into (the CLI's --out, which writes its config.json and
  /// result.json itself); takes precedence over `record`.
  RunFolder* record_folder = nullptr;

  /// The calibration store. Default: $XDG_DATA_HOME/micromanip/calibrations. Directory:
  /// store_dir. None: nothing is loaded or saved (experiments: a run must not depend on the
  /// user's history).
  enum class Store : std::uint8_t { Default, Directory, None };
  Store store = Store::Default;
  std::filesystem::path store_dir;

  /// Track the probe tip (search the probe camera's images for it); false for a session without a
  /// tool in view (an autofocus bench on a glass).
  bool track_probe = true;
  /// Extra numbers for samples.csv (experiments log the simulator's truth this way).
  std::function<std::map<std::string, double>(const Snapshot&)> extra_sample;
  /// Replaces the safety config the session derives from the config (tests of the trips).
  std::optional<SafetyConfig> safety;
  /// Merged into config.json of the record (the experiment's name, parameters, seed).
  nlohmann::json record_extra = nlohmann::json::object();
  std::string program = "micromanip";
};

class Session {
 public:
  /// Builds everything (see the header comment) and initializes the engine; with RealTime pacing
  /// call start(). The devices must be active (the factory leaves them so). Errors: a config value
  /// of the wrong type or range (InvalidArgument naming its key), a record folder that holds a run,
  /// a device the engine cannot use.
  static Expected<std::unique_ptr<Session>> open(const nlohmann::json& config, Workstation devices,
                                                 SessionOptions options);
  ~Session();
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;

  /// RealTime: starts the engine's thread.
  Status start();
  /// Stops the engine (the task and every stage), records the end, shuts the devices down.
  /// Idempotent; the destructor calls it.
  Status close();

  Engine& engine() noexcept { return *m_engine; }
  const TaskFactory& tasks() const noexcept { return m_tasks; }
  Workstation& devices() noexcept { return m_devices; }
  const nlohmann::json& config() const noexcept { return m_config; }
  /// workstation.name; simulated() when workstation.backend is "sim".
  const std::string& name() const noexcept { return m_name; }
  bool simulated() const noexcept { return m_simulated; }
  /// The record's folder (empty path without one).
  std::filesystem::path recordDir() const;
  RunFolder* record() noexcept { return m_record; }
  /// The calibration store's directory (empty without a store).
  std::filesystem::path storeDir() const;
  /// The store's listing (CalibrationStore::toJson), {} without one. Any thread.
  nlohmann::json calibrations() const;
  /// The camera and stage the probe tip is tracked in and moved by ("fine", "probe").
  const std::string& probeCamera() const noexcept { return m_probe_camera; }
  const std::string& probeStage() const noexcept { return m_probe_stage; }
  /// Ask the probe-tip pipeline to search the image again (any thread).
  void findProbeTip();
  /// The first device of the workstation that is no longer active (a camera lost, a stage that
  /// faulted) as a device error naming it and its last error (NotConnected, Timeout or
  /// HardwareFault: the CLI's exit 3); Ok while every device is active. Set-up steps that wait for
  /// something (a frame, the probe tip) report this instead of their own timeout.
  Status deviceFault() const;
  /// Ask the gripper pipeline to search the image again (any thread; no-op without one).
  void findGripper();
  /// The operator marks the probe's tip in the side image: the side tip's template is cut there
  /// from the next frame (any thread). InvalidState without a side-tip pipeline.
  Status setSideTipAt(double u_px, double v_px);
  /// The pipelines (null when the workstation or the config has none). Their state is the engine
  /// thread's: read it from a task, or between lockstep ticks.
  SphereMap* sphereMap() noexcept { return m_sphere_map.get(); }
  GripperPipeline* gripper() noexcept { return m_gripper.get(); }
  SideTipPipeline* sideTip() noexcept { return m_side_tip.get(); }
  CompositePerception* perception() noexcept { return m_perception.get(); }

  // ---- lockstep (Pacing::Lockstep only) ----
  /// n engine ticks.
  Status tick(std::size_t n = 1);
  /// Ticks until the feature is tracked (the probe tip found by its search), at most max_s of
  /// simulated time: NotSupported with the pipeline's reason when it is not found.
  Status waitForFeature(const std::string& feature, double max_s = 5.0);
  /// The named task (TaskFactory) run to its end.
  Expected<TaskState> run(const std::string& task, const nlohmann::json& params,
                          const RunToEndOptions& options = {});
  Expected<TaskState> run(std::shared_ptr<Task> task, const RunToEndOptions& options = {});
  /// The image-to-stage Jacobian of camera and stage: the engine's when it has one (the store),
  /// else measured by the bootstrap task now.
  Expected<ImageJacobian> ensureJacobian(const std::string& camera, const std::string& stage);

 private:
  Session() = default;
  Status build(const nlohmann::json& config, SessionOptions options);
  Status openRecord();
  Expected<std::shared_ptr<Perception>> buildPerception();
  void registerTasks();
  /// "calibrate" (virtual pattern, every camera and tool), "calibrate-glass",
  /// "accept-calibration" (SessionCalibration.cpp).
  void registerCalibrationTasks();

  nlohmann::json m_config;
  SessionOptions m_options;
  Workstation m_devices;
  std::string m_name;
  bool m_simulated = false;
  std::string m_probe_camera = "fine";
  std::string m_probe_stage = "probe";
  std::unique_ptr<RunFolder> m_own_record;
  RunFolder* m_record = nullptr;
  std::shared_ptr<SharedCalibrationStore> m_store;
  std::shared_ptr<CalibrationKeeper> m_keeper;
  std::shared_ptr<ProbeTipPipeline> m_probe_tip;
  std::shared_ptr<SphereMap> m_sphere_map;
  std::shared_ptr<GripperPipeline> m_gripper;
  std::shared_ptr<SideTipPipeline> m_side_tip;
  std::shared_ptr<CompositePerception> m_perception;
  TaskFactory m_tasks;
  std::unique_ptr<Engine> m_engine;
  ServoGains m_gains;
  bool m_closed = false;
};

/// $XDG_DATA_HOME/micromanip, else $HOME/.local/share/micromanip (XDG base directories);
/// InvalidArgument when neither is set to an absolute path.
Expected<std::filesystem::path> dataDirectory();

}  // namespace umanip
