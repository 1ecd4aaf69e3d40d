// SPDX-License-Identifier: GPL-3.0-or-later
// The devices/api adapters over one SimWorld, and makeSimWorkstation. Each adapter is a thin view
// of the world's state: commands lock the world mutex and change it; the physics happens in
// SimWorld::advanceTo. Faults raised by the physics (a stall, a disconnect) are reported by the
// devices themselves in pollFault(), which the workstation's advanceTo calls after each step, so
// the world never calls into a device under its own lock.
#include <atomic>
#include <cmath>

#include "devices/api/Checks.h"
#include "devices/sim/WorldState.h"

namespace umanip::sim {

namespace {

using detail::AxisMode;
using detail::World;

DeviceInfo simInfo(const std::string& label, const std::string& kind, const std::string& model) {
  return {label, kind, "MicroManip simulator", model, "SIM-" + label};
}

constexpr double kMinExposureUs = 1.0;
constexpr double kMinGainDb = 0.0;
constexpr double kMaxGainDb = 24.0;
constexpr double kMinFrameRateHz = 1.0;

class SimCamera final : public Camera {
 public:
  SimCamera(std::shared_ptr<SimWorld> world, const std::string& name)
      : Camera(simInfo(name, "camera", "sim-camera")),
        m_world(std::move(world)),
        m_c(m_world->impl().cameras.at(name)) {}

  int widthPx() const noexcept override { return m_c.width; }
  int heightPx() const noexcept override { return m_c.height; }
  double pixelSizeUm() const noexcept override { return m_c.pixel_um; }
  PixelFormat pixelFormat() const noexcept override { return PixelFormat::Mono8; }
  double exposureUs() const noexcept override {
    std::lock_guard lock(w().mutex);
    return m_c.exposure_us;
  }
  double gainDb() const noexcept override {
    std::lock_guard lock(w().mutex);
    return m_c.gain_db;
  }
  double frameRateHz() const noexcept override {
    std::lock_guard lock(w().mutex);
    return m_c.fps;
  }
  double maxFrameRateHz() const noexcept override { return m_c.max_fps; }
  // The simulated sensor's limits: an exposure up to the frame period, a gain of 0 to 24 dB (as a
  // typical CMOS machine-vision camera), a frame rate of 1 Hz up to the configured maximum.
  SettingRange exposureRangeUs() const noexcept override {
    std::lock_guard lock(w().mutex);
    return {kMinExposureUs, 1e6 / m_c.fps};
  }
  SettingRange gainRangeDb() const noexcept override { return {kMinGainDb, kMaxGainDb}; }
  SettingRange frameRateRangeHz() const noexcept override { return {kMinFrameRateHz, m_c.max_fps}; }
  bool isStreaming() const noexcept override {
    std::lock_guard lock(w().mutex);
    return m_c.streaming;
  }

  FramePtr latestFrame() override {
    if (m_c.disconnected_flag.load()) {
      pollFault();
      return nullptr;
    }
    std::lock_guard lock(m_c.mailbox_mutex);
    FramePtr f = std::move(m_c.mailbox);
    m_c.mailbox.reset();
    if (f) {
      ++m_c.stats.delivered;
    }
    return f;
  }
  StreamStats streamStats() const override {
    std::lock_guard lock(m_c.mailbox_mutex);
    return m_c.stats;
  }

  void pollFault() {
    if (m_c.disconnected_flag.load() &&
        (state() == LifecycleState::Active || state() == LifecycleState::Inactive) &&
        !m_reported.exchange(true)) {
      (void)reportFault(makeError(ErrorCode::NotConnected, "camera disconnected (injected fault)"));
    }
  }

 protected:
  Status onConfigure(const DeviceConfig&) override {
    if (m_c.disconnected_flag.load()) {
      return makeError(ErrorCode::NotConnected, "the simulated camera is disconnected");
    }
    m_reported = false;  // a fault after this one is reported again
    return {};
  }
  Status onActivate() override { return {}; }
  Status onDeactivate() override { return doStopStream(); }
  Status onShutdown() override { return doStopStream(); }

  Status doSetExposureUs(double exposure_us) override {
    std::lock_guard lock(w().mutex);
    double period_us = 1e6 / m_c.fps;
    if (exposure_us < kMinExposureUs) {
      return makeError(ErrorCode::OutOfRange,
                       describe() + ": exposure_us=" + formatNumber(exposure_us) + " is below " +
                           formatNumber(kMinExposureUs) + " us");
    }
    if (exposure_us > period_us) {
      return makeError(ErrorCode::OutOfRange,
                       describe() + ": exposure_us=" + formatNumber(exposure_us) +
                           " is longer than the frame period " + formatNumber(period_us) + " us");
    }
    m_c.exposure_us = exposure_us;
    return {};
  }
  Status doSetGainDb(double gain_db) override {
    if (Status s = checkInRange(describe(), "gain_db", gain_db, kMinGainDb, kMaxGainDb); !s) {
      return s;
    }
    std::lock_guard lock(w().mutex);
    m_c.gain_db = gain_db;
    return {};
  }
  Status doSetFrameRateHz(double rate_hz) override {
    if (Status s = checkInRange(describe(), "frame_rate_hz", rate_hz, kMinFrameRateHz, m_c.max_fps);
        !s) {
      return s;
    }
    std::lock_guard lock(w().mutex);
    m_c.fps = rate_hz;
    m_c.exposure_us = std::min(m_c.exposure_us, 1e6 / rate_hz);
    m_c.stream_start = w().now;
    m_c.frame_index = 0;
    return {};
  }
  Status doStartStream() override {
    std::lock_guard lock(w().mutex);
    if (m_c.disconnected) {
      return makeError(ErrorCode::NotConnected, describe() + ": disconnected");
    }
    if (!m_c.streaming) {
      m_c.streaming = true;
      m_c.stream_start = w().now;
      m_c.frame_index = 0;
    }
    return {};
  }
  Status doStopStream() override {
    std::lock_guard lock(w().mutex);
    m_c.streaming = false;
    m_c.pending.clear();
    return {};
  }

 private:
  World& w() const { return m_world->impl(); }
  std::shared_ptr<SimWorld> m_world;
  detail::CameraState& m_c;
  std::atomic<bool> m_reported{false};  // latestFrame() may run on any thread
};

class SimStage final : public Stage {
 public:
  SimStage(std::shared_ptr<SimWorld> world, const std::string& name)
      : Stage(simInfo(name, "stage", "sim-M-111.1DG")),
        m_world(std::move(world)),
        m_s(m_world->impl().stages.at(name)) {
    for (const auto& a : m_s.axes) {
      m_axes.push_back(a.info);
    }
  }

  const std::vector<AxisInfo>& axes() const noexcept override { return m_axes; }

  Expected<std::vector<double>> positionUm() const override {
    std::lock_guard lock(w().mutex);
    if (m_s.faulted) {
      return faultStatus();
    }
    std::vector<double> out;
    for (const auto& a : m_s.axes) {
      double v = a.pos + (w().noise ? m_s.encoder_noise_um * m_s.rng.normal() : 0.0);
      if (m_s.encoder_resolution_um > 0) {
        v = std::round(v / m_s.encoder_resolution_um) * m_s.encoder_resolution_um;
      }
      out.push_back(v);
    }
    return out;
  }
  Expected<std::vector<double>> targetUm() const override {
    std::lock_guard lock(w().mutex);
    std::vector<double> out;
    for (const auto& a : m_s.axes) {
      out.push_back(a.target);
    }
    return out;
  }
  Expected<bool> onTarget() const override {
    std::lock_guard lock(w().mutex);
    if (m_s.faulted) {
      return faultStatus();
    }
    for (const auto& a : m_s.axes) {
      if (a.mode == AxisMode::Velocity || a.ref_pos != a.eff_target || a.ref_vel != 0 ||
          std::abs(a.pos - a.eff_target) > m_s.settle_window_um) {
        return false;
      }
    }
    return true;
  }
  bool isReferenced() const noexcept override {
    std::lock_guard lock(w().mutex);
    return m_s.referenced;
  }

  void pollFault() {
    std::optional<Status> f;
    {
      std::lock_guard lock(w().mutex);
      f.swap(m_s.fault);
    }
    if (f) {
      (void)reportFault(*f);
    }
  }

 protected:
  Status onConfigure(const DeviceConfig&) override {
    std::lock_guard lock(w().mutex);
    // Re-configure recovers from a fault that has happened (the stall is cleared as well);
    // faults scheduled for later stay armed.
    auto fired = [&](std::optional<Timestamp>& at) {
      if (at && *at <= w().now) {
        at.reset();
      }
    };
    fired(m_s.stall_at);
    fired(m_s.error_at);
    m_s.faulted = false;
    m_s.stalled = false;
    m_s.stall_time_s = 0;
    m_s.fault.reset();
    stopLocked();
    return {};
  }
  Status onActivate() override { return {}; }
  Status onDeactivate() override {
    std::lock_guard lock(w().mutex);
    stopLocked();
    return {};
  }
  Status onShutdown() override {
    std::lock_guard lock(w().mutex);
    stopLocked();
    return {};
  }

  Status doMoveAbsoluteUm(std::span<const double> target_um) override {
    std::lock_guard lock(w().mutex);
    if (Status s = commandable("moveAbsoluteUm"); !s) {
      return s;
    }
    if (!m_s.referenced) {
      return makeError(ErrorCode::InvalidState,
                       describe() + ": moveAbsoluteUm before a reference move (call reference())");
    }
    for (std::size_t i = 0; i < m_s.axes.size(); ++i) {
      auto& a = m_s.axes[i];
      a.target = target_um[i];
      double inc = a.info.min_increment_um;
      double q = inc > 0 ? std::round(a.target / inc) * inc : a.target;
      double err = w().noise ? 0.25 * m_s.repeatability_um * m_s.rng.normal() : 0.0;
      a.eff_target = std::clamp(q + err, a.info.min_um, a.info.max_um);
      a.move_v = a.info.max_velocity_um_s;
      a.mode = AxisMode::Position;
    }
    return {};
  }
  Status doSetVelocityUmS(std::span<const double> v_um_s) override {
    std::lock_guard lock(w().mutex);
    if (Status s = commandable("setVelocityUmS"); !s) {
      return s;
    }
    for (std::size_t i = 0; i < m_s.axes.size(); ++i) {
      auto& a = m_s.axes[i];
      a.v_cmd = v_um_s[i];
      a.mode = AxisMode::Velocity;
    }
    return {};
  }
  Status doStop() override {
    std::lock_guard lock(w().mutex);
    stopLocked();
    return {};
  }
  Status doHalt() override {
    std::lock_guard lock(w().mutex);
    for (auto& a : m_s.axes) {
      double amax = a.info.rotary ? m_s.accel_um_s2 * 0.02 : m_s.accel_um_s2;
      double stop = a.ref_pos + std::copysign(a.ref_vel * a.ref_vel / (2 * amax), a.ref_vel);
      stop = std::clamp(stop, a.info.min_um, a.info.max_um);
      a.target = a.eff_target = stop;
      a.move_v = std::max(std::abs(a.ref_vel), 1e-6);
      a.mode = AxisMode::Position;
    }
    return {};
  }
  Status doReference() override {
    std::lock_guard lock(w().mutex);
    if (Status s = commandable("reference"); !s) {
      return s;
    }
    m_s.referencing = true;
    for (std::size_t i = 0; i < m_s.axes.size(); ++i) {
      auto& a = m_s.axes[i];
      a.target = a.eff_target = m_s.reference_pos[i];
      a.move_v = 0.25 * a.info.max_velocity_um_s;
      a.mode = AxisMode::Position;
    }
    return {};
  }

 private:
  World& w() const { return m_world->impl(); }
  Status faultStatus() const {
    return makeError(ErrorCode::HardwareFault, describe() + ": in fault; re-configure to recover");
  }
  Status commandable(const char* op) const {
    if (m_s.faulted) {
      return makeError(ErrorCode::HardwareFault,
                       describe() + ": " + op + " refused: the stage is in fault");
    }
    return {};
  }
  void stopLocked() {
    for (auto& a : m_s.axes) {
      a.ref_vel = 0;
      a.ref_acc = 0;
      a.ref_slope = 0;
      a.ref_pos = a.pos;
      a.target = a.eff_target = a.pos;
      a.v_cmd = 0;
      a.mode = AxisMode::Idle;
    }
  }
  std::shared_ptr<SimWorld> m_world;
  detail::StageState& m_s;
  std::vector<AxisInfo> m_axes;
};

class SimForce final : public ForceSensor {
 public:
  SimForce(std::shared_ptr<SimWorld> world, const std::string& name)
      : ForceSensor(simInfo(name + "-force", "force", "sim-capacitive")),
        m_world(std::move(world)),
        m_f(m_world->impl().forces.at(name)) {}
  double rangeUN() const noexcept override { return m_f.range_uN; }
  double resolutionUN() const noexcept override { return m_f.resolution_uN; }
  double sampleRateHz() const noexcept override { return m_f.rate_hz; }
  Expected<std::vector<ForceSample>> takeSamples() override {
    std::lock_guard lock(w().mutex);
    std::vector<ForceSample> out(m_f.buffer.begin(), m_f.buffer.end());
    m_f.buffer.clear();
    return out;
  }
  Expected<ForceSample> latestSample() const override {
    std::lock_guard lock(w().mutex);
    if (!m_f.latest) {
      return makeError(ErrorCode::Timeout, describe() + ": no sample has arrived yet");
    }
    return *m_f.latest;
  }
  std::uint64_t overflowCount() const noexcept override {
    std::lock_guard lock(w().mutex);
    return m_f.overflow;
  }

 protected:
  Status onConfigure(const DeviceConfig&) override { return {}; }
  Status onActivate() override {
    std::lock_guard lock(w().mutex);
    m_f.active = true;
    m_f.buffer.clear();
    return {};
  }
  Status onDeactivate() override {
    std::lock_guard lock(w().mutex);
    m_f.active = false;
    return {};
  }
  Status onShutdown() override { return {}; }
  Status doTare() override {
    std::lock_guard lock(w().mutex);
    m_f.tare_uN = m_f.last_raw_uN;
    return {};
  }

 private:
  World& w() const { return m_world->impl(); }
  std::shared_ptr<SimWorld> m_world;
  detail::ForceState& m_f;
};

class SimZoomFocus final : public ZoomFocus {
 public:
  explicit SimZoomFocus(std::shared_ptr<SimWorld> world)
      : ZoomFocus(simInfo("zoom-focus", "zoomfocus", "sim-zoom")), m_world(std::move(world)) {}
  double minZoom() const noexcept override { return zf().zoom_min; }
  double maxZoom() const noexcept override { return zf().zoom_max; }
  Expected<double> zoom() const override {
    std::lock_guard lock(w().mutex);
    return zf().zoom;
  }
  double targetZoom() const noexcept override {
    std::lock_guard lock(w().mutex);
    return zf().zoom_target;
  }
  bool zoomMoving() const noexcept override {
    std::lock_guard lock(w().mutex);
    return zf().zoom != zf().zoom_target;
  }
  double minFocusUm() const noexcept override { return zf().focus_min_um; }
  double maxFocusUm() const noexcept override { return zf().focus_max_um; }
  Expected<double> focusUm() const override {
    std::lock_guard lock(w().mutex);
    return zf().focus_um;
  }
  bool focusMoving() const noexcept override {
    std::lock_guard lock(w().mutex);
    return zf().focus_um != zf().focus_target_um;
  }

 protected:
  Status onConfigure(const DeviceConfig&) override { return {}; }
  Status onActivate() override { return {}; }
  Status onDeactivate() override {
    std::lock_guard lock(w().mutex);
    zf().zoom_target = zf().zoom;
    zf().focus_target_um = zf().focus_um;
    return {};
  }
  Status onShutdown() override { return {}; }
  Status doSetZoom(double zoom) override {
    std::lock_guard lock(w().mutex);
    zf().zoom_target = zoom;
    return {};
  }
  Status doSetFocusUm(double focus_um) override {
    std::lock_guard lock(w().mutex);
    zf().focus_target_um = focus_um;
    return {};
  }

 private:
  World& w() const { return m_world->impl(); }
  detail::ZoomFocusState& zf() const { return m_world->impl().zf; }
  std::shared_ptr<SimWorld> m_world;
};

class SimLight final : public Light {
 public:
  explicit SimLight(std::shared_ptr<SimWorld> world)
      : Light(simInfo("light", "light", "sim-backlight")), m_world(std::move(world)) {}
  double intensity() const noexcept override {
    std::lock_guard lock(m_world->impl().mutex);
    return m_world->impl().light;
  }

 protected:
  Status onConfigure(const DeviceConfig&) override { return {}; }
  Status onActivate() override { return {}; }
  Status onDeactivate() override { return {}; }
  Status onShutdown() override { return {}; }
  Status doSetIntensity(double level) override {
    std::lock_guard lock(m_world->impl().mutex);
    m_world->impl().light = level;
    return {};
  }

 private:
  std::shared_ptr<SimWorld> m_world;
};

}  // namespace

Expected<SimWorkstation> makeSimWorkstation(const nlohmann::json& workstationConfig,
                                            std::uint64_t seed, std::shared_ptr<Clock> clock) {
  if (!clock) {
    return makeError(ErrorCode::InvalidArgument, "makeSimWorkstation: clock is null");
  }
  nlohmann::json sim = nlohmann::json::object();
  if (workstationConfig.is_object() && workstationConfig.contains("sim")) {
    sim = workstationConfig.at("sim");
  }
  auto world = SimWorld::create(sim, seed);
  if (!world) {
    return world.error();
  }
  std::shared_ptr<SimWorld> wp = *world;
  {
    World& w = wp->impl();
    std::lock_guard lock(w.mutex);
    w.now = clock->now();  // the world starts at the clock's present, without replaying the past
    w.start_time = w.now;
    for (auto& [_, f] : w.forces) {
      f.sample_index = static_cast<std::int64_t>(std::ceil(toSeconds(w.now) * f.rate_hz));
    }
  }
  SimWorkstation ws;
  ws.world = wp;
  ws.devices.clock = clock;
  std::vector<std::shared_ptr<SimCamera>> cams;
  std::vector<std::shared_ptr<SimStage>> stages;
  for (const char* name : {"coarse", "fine", "side"}) {
    auto c = std::make_shared<SimCamera>(wp, name);
    cams.push_back(c);
    ws.devices.cameras[name] = c;
  }
  for (const char* name : {"probe", "gripper", "sample"}) {
    auto s = std::make_shared<SimStage>(wp, name);
    stages.push_back(s);
    ws.devices.stages[name] = s;
  }
  for (const char* name : {"probe", "gripper"}) {
    ws.devices.forceSensors[name] = std::make_shared<SimForce>(wp, name);
  }
  ws.devices.zoomFocus = std::make_shared<SimZoomFocus>(wp);
  ws.devices.light = std::make_shared<SimLight>(wp);
  for (Device* d : ws.devices.allDevices()) {
    if (Status s = d->configure({}); !s) {
      return s;
    }
  }
  if (Status s = ws.devices.activateAll(); !s) {
    return s;
  }
  for (auto& c : cams) {
    if (Status s = c->startStream(); !s) {
      return s;
    }
  }
  ws.devices.advanceTo = [wp, cams, stages](Timestamp t) -> Status {
    Status s = wp->advanceTo(t);
    for (const auto& c : cams) {
      c->pollFault();
    }
    for (const auto& st : stages) {
      st->pollFault();
    }
    return s;
  };
  ws.devices.nextFrameArrival = [wp](const std::string& camera) {
    return wp->nextFrameArrival(camera);
  };
  return ws;
}

}  // namespace umanip::sim
