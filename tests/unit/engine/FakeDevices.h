// SPDX-License-Identifier: GPL-3.0-or-later
// Small fake devices for the engine's unit tests: a first-order x-y-z stage in velocity mode, a
// camera that draws the probe tip as a bright Gaussian dot with one frame of latency, a force
// sensor that reads a spring above a contact height, and a centroid "perception". All driven by
// FakeWorld::advanceTo in lockstep with a ManualClock.
#pragma once

#include <cmath>
#include <memory>
#include <mutex>

#include <opencv2/core.hpp>

#include "core/perception/Perception.h"
#include "devices/api/Workstation.h"

namespace umanip::testing {

class FakeStage final : public Stage {
 public:
  explicit FakeStage(std::string label) : Stage({std::move(label), "stage", "test", "fake", "1"}) {
    for (const char* n : {"x", "y", "z"}) {
      m_axes.push_back({n, -5000.0, 5000.0, 2000.0, 0.01, false, 0.0, 0.0});
    }
  }
  const std::vector<AxisInfo>& axes() const noexcept override { return m_axes; }
  Expected<std::vector<double>> positionUm() const override {
    std::lock_guard l(m_mutex);
    return m_pos;
  }
  Expected<std::vector<double>> targetUm() const override {
    std::lock_guard l(m_mutex);
    return m_target ? *m_target : m_pos;
  }
  Expected<bool> onTarget() const override { return true; }
  bool isReferenced() const noexcept override { return true; }

  void advance(double dt_s) {
    std::lock_guard l(m_mutex);
    const double a = 1.0 - std::exp(-dt_s / tau_s);
    for (int i = 0; i < 3; ++i) {
      if (m_target) {
        const double d = (*m_target)[i] - m_pos[i];
        const double step =
            std::clamp(d, -m_axes[i].max_velocity_um_s * dt_s, m_axes[i].max_velocity_um_s * dt_s);
        m_pos[i] += step;
        continue;
      }
      m_v[i] += a * (m_cmd[i] - m_v[i]);
      m_pos[i] += m_v[i] * dt_s;
    }
  }
  void place(std::vector<double> p) {
    std::lock_guard l(m_mutex);
    m_pos = std::move(p);
  }
  std::vector<double> velocity() const {
    std::lock_guard l(m_mutex);
    return m_cmd;
  }
  double tau_s = 0.005;
  bool fail_next_command = false;
  bool fail_halt = false;  ///< halt() answers an error (and does nothing)
  int stops = 0, halts = 0;

 protected:
  Status onConfigure(const DeviceConfig&) override { return {}; }
  Status onActivate() override { return {}; }
  Status onDeactivate() override { return {}; }
  Status onShutdown() override { return {}; }
  Status doMoveAbsoluteUm(std::span<const double> t) override {
    std::lock_guard l(m_mutex);
    m_target = std::vector<double>(t.begin(), t.end());
    m_cmd.assign(3, 0.0);
    m_v.assign(3, 0.0);
    return {};
  }
  Status doSetVelocityUmS(std::span<const double> v) override {
    if (fail_next_command) {
      return reportFault(makeError(ErrorCode::HardwareFault, "following error (injected)"));
    }
    std::lock_guard l(m_mutex);
    m_target.reset();
    m_cmd.assign(v.begin(), v.end());
    return {};
  }
  Status doStop() override {
    std::lock_guard l(m_mutex);
    ++stops;
    m_cmd.assign(3, 0.0);
    m_v.assign(3, 0.0);
    m_target.reset();
    return {};
  }
  Status doHalt() override {
    if (fail_halt) {
      return makeError(ErrorCode::Timeout, "halt: no answer (injected)");
    }
    std::lock_guard l(m_mutex);
    ++halts;
    m_cmd.assign(3, 0.0);
    m_v.assign(3, 0.0);
    m_target.reset();
    return {};
  }
  Status doReference() override { return {}; }

 private:
  std::vector<AxisInfo> m_axes;
  mutable std::mutex m_mutex;
  std::vector<double> m_pos{0.0, 0.0, 0.0};
  std::vector<double> m_cmd{0.0, 0.0, 0.0};
  std::vector<double> m_v{0.0, 0.0, 0.0};
  std::optional<std::vector<double>> m_target;
};

class FakeCamera final : public Camera {
 public:
  explicit FakeCamera(std::string label)
      : Camera({std::move(label), "camera", "test", "fake", "1"}) {}
  int widthPx() const noexcept override { return 320; }
  int heightPx() const noexcept override { return 240; }
  double pixelSizeUm() const noexcept override { return 4.7; }
  PixelFormat pixelFormat() const noexcept override { return PixelFormat::Mono8; }
  double exposureUs() const noexcept override { return 1000; }
  double gainDb() const noexcept override { return 0; }
  double frameRateHz() const noexcept override { return 30.0; }
  double maxFrameRateHz() const noexcept override { return 60.0; }
  SettingRange exposureRangeUs() const noexcept override { return {10.0, 1e6 / 30.0}; }
  SettingRange gainRangeDb() const noexcept override { return {0.0, 12.0}; }
  SettingRange frameRateRangeHz() const noexcept override { return {1.0, 60.0}; }
  bool isStreaming() const noexcept override { return true; }
  FramePtr latestFrame() override {
    std::lock_guard l(m_mutex);
    FramePtr f = std::move(m_mailbox);
    m_mailbox.reset();
    return f;
  }
  StreamStats streamStats() const override {
    std::lock_guard l(m_mutex);
    return m_stats;
  }
  /// Counts frames the camera threw away as incomplete (a GigE camera losing packets).
  void addFailures(std::uint64_t n) {
    std::lock_guard l(m_mutex);
    m_stats.failures += n;
  }
  /// Publishes a frame showing the dot at (u, v), exposed at t.
  void publish(double u_px, double v_px, Timestamp t) {
    auto f = std::make_shared<Frame>();
    f->image = cv::Mat(heightPx(), widthPx(), CV_8UC1, cv::Scalar(10));
    for (int y = std::max(0, int(v_px) - 6); y < std::min(heightPx(), int(v_px) + 7); ++y) {
      for (int x = std::max(0, int(u_px) - 6); x < std::min(widthPx(), int(u_px) + 7); ++x) {
        const double r2 = (x - u_px) * (x - u_px) + (y - v_px) * (y - v_px);
        f->image.at<std::uint8_t>(y, x) =
            static_cast<std::uint8_t>(10 + 240 * std::exp(-r2 / (2 * 2.0 * 2.0)));
      }
    }
    f->sequence = ++m_seq;
    f->timestamp = t;
    f->camera = label();
    std::lock_guard l(m_mutex);
    if (m_mailbox) {
      ++m_stats.dropped;  // replaced before anyone took it, as real cameras count
    }
    m_mailbox = std::move(f);
  }

 protected:
  Status onConfigure(const DeviceConfig&) override { return {}; }
  Status onActivate() override { return {}; }
  Status onDeactivate() override { return {}; }
  Status onShutdown() override { return {}; }
  Status doSetExposureUs(double) override { return {}; }
  Status doSetGainDb(double) override { return {}; }
  Status doSetFrameRateHz(double) override { return {}; }
  Status doStartStream() override { return {}; }
  Status doStopStream() override { return {}; }

 private:
  mutable std::mutex m_mutex;
  StreamStats m_stats;
  FramePtr m_mailbox;
  std::uint64_t m_seq = 0;
};

class FakeForce final : public ForceSensor {
 public:
  explicit FakeForce(std::string label)
      : ForceSensor({std::move(label), "force", "test", "fake", "1"}) {}
  double rangeUN() const noexcept override { return 1000; }
  double resolutionUN() const noexcept override { return 0.1; }
  double sampleRateHz() const noexcept override { return 1000; }
  Expected<std::vector<ForceSample>> takeSamples() override {
    if (fail_next_take) {
      fail_next_take = false;
      return makeError(ErrorCode::Timeout, "force sensor: no answer (injected)");
    }
    std::lock_guard l(m_mutex);
    auto s = std::move(m_samples);
    m_samples.clear();
    return s;
  }
  Expected<ForceSample> latestSample() const override {
    std::lock_guard l(m_mutex);
    return m_latest;
  }
  std::uint64_t overflowCount() const noexcept override { return 0; }
  bool fail_next_take = false;
  void push(ForceSample s) {
    std::lock_guard l(m_mutex);
    m_latest = s;
    m_samples.push_back(s);
  }

 protected:
  Status onConfigure(const DeviceConfig&) override { return {}; }
  Status onActivate() override { return {}; }
  Status onDeactivate() override { return {}; }
  Status onShutdown() override { return {}; }
  Status doTare() override { return {}; }

 private:
  mutable std::mutex m_mutex;
  std::vector<ForceSample> m_samples;
  ForceSample m_latest;
};

/// The fake workstation: probe stage, fine camera (u = u0 + k x, v = v0 + k y), probe force
/// sensor (spring of k_uN_per_um below contact_z_um).
struct FakeWorld {
  std::shared_ptr<ManualClock> clock = std::make_shared<ManualClock>();
  std::shared_ptr<FakeStage> stage = std::make_shared<FakeStage>("probe");
  std::shared_ptr<FakeCamera> camera = std::make_shared<FakeCamera>("fine");
  std::shared_ptr<FakeForce> force = std::make_shared<FakeForce>("probe");
  Workstation ws;
  double k_px_per_um = 0.3;
  double u0_px = 100, v0_px = 120;
  double contact_z_um = -1e9;  ///< force = k (contact_z - z) when z < contact_z
  double spring_uN_per_um = 2.0;
  bool frames_paused = false;
  bool force_paused = false;
  Timestamp last{0};
  std::vector<double> shown{0, 0, 0};  ///< the position the next frame shows (one frame late)

  FakeWorld() {
    ws.stages["probe"] = stage;
    ws.cameras["fine"] = camera;
    ws.forceSensors["probe"] = force;
    ws.clock = clock;
    ws.advanceTo = [this](Timestamp t) { return advanceTo(t); };
    for (Device* d : ws.allDevices()) {
      (void)d->configure({});
      (void)d->activate();
    }
  }
  Status advanceTo(Timestamp t) {
    const double dt = toSeconds(t - last);
    // The frame published now was exposed at the previous tick: one frame of latency.
    if (!frames_paused) {
      camera->publish(u0_px + k_px_per_um * shown[0], v0_px + k_px_per_um * shown[1], last);
    }
    stage->advance(dt);
    shown = *stage->positionUm();
    if (!force_paused) {
      const double z = shown[2];
      const double f = z < contact_z_um ? spring_uN_per_um * (contact_z_um - z) : 0.0;
      force->push({t, f, false});
    }
    last = t;
    return {};
  }
  JacobianStore jacobians() const {
    ImageJacobian j(2, 3);
    j << k_px_per_um, 0, 0, 0, k_px_per_um, 0;
    return {{{"fine", "probe"}, j}};
  }
};

/// Intensity centroid of the bright pixels: "probe_tip" at the frame's timestamp.
class CentroidPerception final : public Perception {
 public:
  void perceive(const PerceptionInput& in, PerceptionOutput& out) override {
    auto it = in.latest_frames.find("fine");
    if (it == in.latest_frames.end() || !it->second) {
      return;
    }
    const cv::Mat& img = it->second->image;
    double sw = 0, su = 0, sv = 0;
    for (int y = 0; y < img.rows; ++y) {
      for (int x = 0; x < img.cols; ++x) {
        const double w = std::max(0, img.at<std::uint8_t>(y, x) - 30);
        sw += w;
        su += w * x;
        sv += w * y;
      }
    }
    FeatureState f;
    f.name = "probe_tip";
    f.camera = "fine";
    f.valid = sw > 0;
    f.position = {sw > 0 ? su / sw : 0, sw > 0 ? sv / sw : 0};
    f.frame_t_s = toSeconds(it->second->timestamp);
    out.features[f.name] = f;
  }
};

}  // namespace umanip::testing
