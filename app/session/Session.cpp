// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/session/Session.h"

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <ctime>

#include "app/GitCommit.h"
#include "app/Version.h"
#include "app/session/CalibrationKeeper.h"
#include "app/session/Config.h"
#include "app/session/OnlineRecalibration.h"
#include "core/perception/CompositePerception.h"
#include "core/perception/GripperPipeline.h"
#include "core/perception/ProbeTipPipeline.h"
#include "core/perception/SideTipPipeline.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace fs = std::filesystem;

namespace {

/// The "session" object of the config: its keys, their types, their defaults.
struct SessionSettings {
  std::string tick_camera = "fine";
  std::string probe_camera = "fine";
  std::string probe_stage = "probe";
  std::vector<std::string> zoomed_cameras = {"fine", "coarse"};
  double force_warn_fraction = 0.56;  ///< of each force sensor's range
  double force_stop_fraction = 0.8;
  double retract_um = 20.0;
  double braking_margin = 0.95;  ///< the predictive law plans its braking at this of the rated
  /// lockstep: tick on the tick camera's frame arrival, as on a bench whose loop waits on its
  /// camera (issue 11; the default, as the shipped config says); false: a grid one period apart
  /// from the first tick (1-2 periods of frame age, phased by how long the rig waited).
  bool tick_on_frame = true;
  double tick_phase_s = 0.0;  ///< lockstep: after the arrival (the bench's transfer delay)
  /// Online recalibration of the probe camera's Jacobian through a zoom change
  /// (OnlineRecalibration.h), when that camera follows the zoom.
  bool online_calibration = true;
};

Status badSetting(const std::string& key, const nlohmann::json& v, const std::string& want) {
  return makeError(ErrorCode::InvalidArgument,
                   "config: session." + key + "=" + v.dump() + ": expected " + want);
}

Expected<SessionSettings> readSettings(const nlohmann::json& config) {
  SessionSettings s;
  auto it = config.find("session");
  if (it == config.end() || it->is_null()) {
    return s;
  }
  if (!it->is_object()) {
    return makeError(ErrorCode::InvalidArgument, "config: session must be an object");
  }
  for (const auto& [k, v] : it->items()) {
    if (k == "tick_camera" || k == "probe_camera" || k == "probe_stage") {
      if (!v.is_string() || v.get<std::string>().empty()) {
        return badSetting(k, v, "a device role (text)");
      }
      (k == "tick_camera"    ? s.tick_camera
       : k == "probe_camera" ? s.probe_camera
                             : s.probe_stage) = v.get<std::string>();
    } else if (k == "zoomed_cameras") {
      if (!v.is_array()) {
        return badSetting(k, v, "a list of camera roles");
      }
      s.zoomed_cameras.clear();
      for (const auto& c : v) {
        if (!c.is_string()) {
          return badSetting(k, v, "a list of camera roles");
        }
        s.zoomed_cameras.push_back(c.get<std::string>());
      }
    } else if (k == "tick_on_frame" || k == "online_calibration") {
      if (!v.is_boolean()) {
        return badSetting(k, v, "true or false");
      }
      (k == "tick_on_frame" ? s.tick_on_frame : s.online_calibration) = v.get<bool>();
    } else if (k == "tick_phase_s") {
      if (!v.is_number() || !std::isfinite(v.get<double>()) || v.get<double>() < 0.0 ||
          v.get<double>() >= 1.0) {
        return badSetting(k, v, "a number in [0, 1) s, below the tick camera's frame period");
      }
      s.tick_phase_s = v.get<double>();
    } else if (k == "force_warn_fraction" || k == "force_stop_fraction" || k == "retract_um" ||
               k == "braking_margin") {
      if (!v.is_number() || !std::isfinite(v.get<double>())) {
        return badSetting(k, v, "a number");
      }
      const double x = v.get<double>();
      const bool fraction = k != "retract_um";
      if (fraction ? !(x > 0.0 && x <= 1.0) : !(x >= 0.0 && x <= 1000.0)) {
        return badSetting(k, v, fraction ? "a number in (0, 1]" : "a number in [0, 1000] um");
      }
      (k == "force_warn_fraction"   ? s.force_warn_fraction
       : k == "force_stop_fraction" ? s.force_stop_fraction
       : k == "retract_um"          ? s.retract_um
                                    : s.braking_margin) = x;
    } else {
      return makeError(ErrorCode::InvalidArgument,
                       "config: session." + k +
                           " is not a setting (known: tick_camera, probe_camera, probe_stage, "
                           "zoomed_cameras, force_warn_fraction, force_stop_fraction, retract_um, "
                           "braking_margin, tick_on_frame, tick_phase_s, online_calibration)");
    }
  }
  if (s.force_warn_fraction > s.force_stop_fraction) {
    return makeError(
        ErrorCode::InvalidArgument,
        "config: session.force_warn_fraction=" + formatNumber(s.force_warn_fraction) +
            " is above session.force_stop_fraction=" + formatNumber(s.force_stop_fraction));
  }
  return s;
}

std::string utcStamp(const char* format) {
  const std::time_t t = std::chrono::system_clock::to_time_t(std::chrono::system_clock::now());
  std::tm tm{};
  gmtime_r(&t, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, format, &tm);
  return buf;
}

}  // namespace

Status checkSessionSection(const nlohmann::json& config) {
  auto s = readSettings(config);
  return s ? Status() : s.error();
}

Expected<fs::path> dataDirectory() {
  if (const char* x = std::getenv("XDG_DATA_HOME"); x && *x && fs::path(x).is_absolute()) {
    return fs::path(x) / "micromanip";
  }
  if (const char* h = std::getenv("HOME"); h && *h && fs::path(h).is_absolute()) {
    return fs::path(h) / ".local" / "share" / "micromanip";
  }
  return makeError(ErrorCode::InvalidArgument,
                   "no data directory: neither XDG_DATA_HOME nor HOME is an absolute path");
}

Expected<std::unique_ptr<Session>> Session::open(const nlohmann::json& config, Workstation devices,
                                                 SessionOptions options) {
  std::unique_ptr<Session> s(new Session());
  s->m_devices = std::move(devices);
  if (Status st = s->build(config, std::move(options)); !st) {
    (void)s->close();
    return st;
  }
  return s;
}

Status Session::openRecord() {
  if (m_options.record_folder) {
    m_record = m_options.record_folder;
    return {};
  }
  Expected<std::unique_ptr<RunFolder>> f = makeError(ErrorCode::Internal, "no record");
  switch (m_options.record) {
    case SessionOptions::Record::None:
      return {};
    case SessionOptions::Record::Folder:
      f = RunFolder::create(m_options.record_dir, m_options.overwrite_record
                                                      ? RunFolder::IfHoldsRun::Overwrite
                                                      : RunFolder::IfHoldsRun::Refuse);
      break;
    case SessionOptions::Record::Default: {
      auto data = dataDirectory();
      if (!data) {
        return data.error().withContext("session record");
      }
      f = RunFolder::createNumbered(*data / "runs", utcStamp("%Y-%m-%dT%H-%M-%SZ"));
      break;
    }
  }
  if (!f) {
    return f.error();
  }
  m_own_record = std::move(*f);
  m_record = m_own_record.get();
  return {};
}

Status Session::build(const nlohmann::json& config, SessionOptions options) {
  m_config = config;
  m_options = std::move(options);
  if (!m_config.is_object()) {
    return makeError(ErrorCode::InvalidArgument, "config: the top level must be an object");
  }
  auto settings = readSettings(m_config);
  if (!settings) {
    return settings.error();
  }
  m_name = m_config.value("/workstation/name"_json_pointer, std::string("workstation"));
  m_simulated =
      m_config.value("/workstation/backend"_json_pointer, std::string("sim")) == std::string("sim");
  m_probe_camera = settings->probe_camera;
  m_probe_stage = settings->probe_stage;
  if (!m_devices.clock) {
    return makeError(ErrorCode::InvalidArgument, "session: the workstation has no clock");
  }

  if (Status s = openRecord(); !s) {
    return s;
  }
  if (m_own_record) {
    nlohmann::json rec = {
        {"program", m_options.program}, {"version", kVersion},
        {"git_commit", kGitCommit},     {"started_utc", utcStamp("%Y-%m-%dT%H:%M:%SZ")},
        {"simulated", m_simulated},     {"workstation", m_config}};
    for (const auto& [k, v] : m_options.record_extra.items()) {
      rec[k] = v;
    }
    if (Status s = m_record->writeJson("config.json", rec); !s) {
      return s;
    }
  }

  // The calibration store.
  std::vector<calib::RefusedCalibrationFile> store_problems;
  if (m_options.store != SessionOptions::Store::None) {
    fs::path dir = m_options.store_dir;
    if (m_options.store == SessionOptions::Store::Default) {
      auto d = calib::defaultStoreDirectory();
      if (!d) {
        return d.error().withContext("calibration store");
      }
      dir = *d;
    }
    auto store = calib::CalibrationStore::open(dir);
    if (!store) {
      return store.error().withContext("calibration store");
    }
    store_problems = store->problems();
    m_store = std::make_shared<SharedCalibrationStore>(std::move(*store));
  }

  // Perception: the pipelines the workstation can feed (SessionPerception.cpp).
  auto perception = buildPerception();
  if (!perception) {
    return perception.error();
  }
  auto stage = m_devices.stages.find(m_probe_stage);
  if (stage != m_devices.stages.end() && stage->second) {
    // The predictive law plans with the stage's rated dynamics (its driver's, not a guess here).
    const auto& axes = stage->second->axes();
    double accel = 0.0, lag = 0.0;
    for (const AxisInfo& a : axes) {
      if (!a.rotary) {
        accel = accel == 0.0 ? a.acceleration_um_s2 : std::min(accel, a.acceleration_um_s2);
        lag = std::max(lag, a.servo_lag_s);
      }
    }
    m_gains.stage_accel_um_s2 = accel;
    m_gains.stage_lag_s = lag;
    m_gains.accel_um_s2 = settings->braking_margin * accel;
  }

  // The engine.
  EngineConfig ec;
  ec.tick_camera = settings->tick_camera;
  ec.tick_on_frame = settings->tick_on_frame;
  ec.tick_phase_s = settings->tick_phase_s;
  if (m_options.safety) {
    ec.safety = *m_options.safety;
  } else {
    for (const auto& [label, f] : m_devices.forceSensors) {
      if (!f) {
        continue;
      }
      const double range = f->rangeUN();
      ec.safety.force[label] = {
          settings->force_warn_fraction * range, settings->force_stop_fraction * range,
          m_devices.stages.count(label) ? label : std::string(), settings->retract_um};
    }
  }
  std::vector<CalibrationKeeper::Key> keys;
  for (const auto& [role, c] : m_devices.cameras) {
    if (!c) {
      continue;
    }
    const DeviceInfo& info = c->info();
    for (const auto& [st, sp] : m_devices.stages) {
      keys.push_back({role, calibrationCameraId(role, info.vendor, info.model, info.serial), st});
    }
  }
  m_keeper = std::make_shared<CalibrationKeeper>(m_store, std::move(keys), settings->zoomed_cameras,
                                                 kVersion);
  ec.estimators.push_back(m_keeper);
  // Online recalibration of the probe camera through a zoom change (after the keeper: its
  // zoom-ratio scaling is an approximation the online estimate replaces).
  auto cam = m_devices.cameras.find(m_probe_camera);
  if (settings->online_calibration && m_options.track_probe && cam != m_devices.cameras.end() &&
      cam->second && m_devices.zoomFocus) {
    OnlineRecalibrationConfig oc;
    oc.camera = m_probe_camera;
    oc.stage = m_probe_stage;
    oc.pixel_um = cam->second->pixelSizeUm();
    oc.width_px = cam->second->widthPx();
    oc.height_px = cam->second->heightPx();
    auto online = OnlineRecalibration::create(oc);
    if (!online) {
      return online.error().withContext("online recalibration");
    }
    ec.estimators.push_back(*online);
  }
  ec.extra_sample = m_options.extra_sample;
  m_engine = std::make_unique<Engine>(m_devices, ec, *perception, m_record);
  if (Status s = m_engine->initialize(); !s) {
    return s;
  }
  registerTasks();
  if (m_record) {
    (void)m_record->appendEvent({{"t_s", m_devices.clock->nowSeconds()},
                                 {"type", "session_opened"},
                                 {"message", m_name + (m_simulated ? " (simulated)" : "")}});
    for (const auto& p : store_problems) {
      (void)m_record->appendEvent({{"t_s", m_devices.clock->nowSeconds()},
                                   {"type", "calibration_refused"},
                                   {"message", p.message}});
    }
  }
  return {};
}

Session::~Session() {
  (void)close();
}

Status Session::start() {
  if (m_options.pacing != SessionOptions::Pacing::RealTime) {
    return makeError(ErrorCode::InvalidState, "session: start() is for real-time pacing");
  }
  return m_engine->start();
}

Status Session::close() {
  if (m_closed) {
    return {};
  }
  m_closed = true;
  if (m_engine) {
    m_engine->stop();
    if (m_record) {
      (void)m_record->appendEvent({{"t_s", m_devices.clock ? m_devices.clock->nowSeconds() : 0.0},
                                   {"type", "session_closed"},
                                   {"message", m_name}});
    }
    m_engine.reset();
  }
  return m_devices.shutdownAll();
}

fs::path Session::recordDir() const {
  return m_record ? m_record->dir() : fs::path();
}

fs::path Session::storeDir() const {
  return m_store ? m_store->directory() : fs::path();
}

nlohmann::json Session::calibrations() const {
  return m_store ? m_store->toJson() : nlohmann::json::object();
}

void Session::findProbeTip() {
  if (m_probe_tip) {
    m_probe_tip->requestSearch();
  }
}

Status Session::deviceFault() const {
  for (const Device* d : m_devices.allDevices()) {
    if (!d || d->isActive()) {
      continue;
    }
    const Status last = d->lastError();
    const ErrorCode code =
        last.code() == ErrorCode::NotConnected || last.code() == ErrorCode::Timeout
            ? last.code()
            : ErrorCode::HardwareFault;
    return makeError(code, d->info().kind + " '" + d->label() + "' failed (state " +
                               std::string(lifecycleStateName(d->state())) + ")" +
                               (last.ok() ? std::string() : ": " + last.message()));
  }
  return {};
}

void Session::findGripper() {
  if (m_gripper) {
    m_gripper->requestSearch();
  }
}

Status Session::setSideTipAt(double u_px, double v_px) {
  if (!m_side_tip) {
    return makeError(ErrorCode::InvalidState, "session: this workstation has no side-tip pipeline");
  }
  if (!std::isfinite(u_px) || !std::isfinite(v_px)) {
    return makeError(ErrorCode::InvalidArgument, "session: side tip at (" + formatNumber(u_px) +
                                                     ", " + formatNumber(v_px) +
                                                     ") px: not a point");
  }
  m_side_tip->setTemplateAt(u_px, v_px);
  return {};
}

Status Session::tick(std::size_t n) {
  return m_engine->runTicks(n);
}

Status Session::waitForFeature(const std::string& feature, double max_s) {
  const auto ticks = static_cast<std::size_t>(std::ceil(max_s / m_engine->periodS())) + 1;
  auto seen = m_engine->runUntil(
      [&feature](const Snapshot& s) {
        auto f = s.features.find(feature);
        return f != s.features.end() && f->second.valid;
      },
      ticks);
  if (!seen) {
    return seen.error();
  }
  if (!*seen) {
    // A device that failed meanwhile is the reason, not the feature.
    if (Status fault = deviceFault(); !fault) {
      return fault.withContext("session: waiting for the " + feature);
    }
    std::string why;
    for (const auto& e : m_engine->latestSnapshot()->recent_events) {
      if (e.type == feature + "_not_found") {
        why = ": " + e.message;
      }
    }
    return makeError(ErrorCode::NotSupported, "session: the " + feature + " was not found within " +
                                                  formatNumber(max_s) + " s" + why);
  }
  return {};
}

Expected<TaskState> Session::run(const std::string& task, const nlohmann::json& params,
                                 const RunToEndOptions& options) {
  auto t = m_tasks.make(task, params);
  if (!t) {
    return t.error();
  }
  return run(*t, options);
}

Expected<TaskState> Session::run(std::shared_ptr<Task> task, const RunToEndOptions& options) {
  return runTaskToEnd(*m_engine, std::move(task), options);
}

Expected<ImageJacobian> Session::ensureJacobian(const std::string& camera,
                                                const std::string& stage) {
  // One tick first, so the keeper had its look at the store.
  if (Status s = tick(1); !s) {
    return s;
  }
  auto snap = m_engine->latestSnapshot();
  if (auto it = snap->jacobians.find({camera, stage}); it != snap->jacobians.end()) {
    return it->second;
  }
  auto st = run("bootstrap", {{"camera", camera}, {"stage", stage}});
  if (!st) {
    return st.error();
  }
  if (st->phase != TaskPhase::Succeeded) {
    if (Status s = safetyStatus(*m_engine->latestSnapshot()); !s) {
      return s;
    }
    return makeError(ErrorCode::InvalidState, "session: " + st->message);
  }
  snap = m_engine->latestSnapshot();
  auto it = snap->jacobians.find({camera, stage});
  if (it == snap->jacobians.end()) {
    return makeError(ErrorCode::Internal, "session: the bootstrap installed no Jacobian");
  }
  return it->second;
}

}  // namespace umanip
