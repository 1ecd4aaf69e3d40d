// SPDX-License-Identifier: GPL-3.0-or-later
// The camera and light dock on the simulated workstation: exposure, gain and backlight change the
// frames as the simulator's sensor model says (the grey level is linear in backlight x exposure x
// gain; the noise variance is level x gain / e_per_dn + (read noise x gain)^2, plus 1/12 of
// rounding), the frame rate changes how many frames a camera delivers, and the tick camera's
// frame rate retimes the engine but is refused while a task runs.
#include <cmath>
#include <functional>

#include <QDoubleSpinBox>
#include <QSignalSpy>

#include "tests/ui/WindowBench.h"
#include "ui/CameraPanel.h"

namespace umanip {
namespace {

using CameraControlsTest = WindowBench;

double median(const cv::Mat& img) {
  std::vector<std::uint8_t> v(img.begin<std::uint8_t>(), img.end<std::uint8_t>());
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

/// The sensor model's figures of the fine camera in the config the bench runs.
struct SensorModel {
  double e_per_dn = 0.0;
  double read_noise_dn = 0.0;
};
SensorModel fineSensor() {
  const auto& c = defaultWorkstationConfig().at("sim").at("cameras").at("fine");
  return {c.at("e_per_dn").get<double>(), c.at("read_noise_dn").get<double>()};
}

/// The variance of the difference of two frames of a still scene, measured and as the noise model
/// expects it at each pixel's level, averaged over the pixels (saturated and black ones left out,
/// and the few that moved between the frames: beyond 6 sigma).
struct NoiseCheck {
  double measured = 0.0;
  double expected = 0.0;
};
NoiseCheck noise(const cv::Mat& a, const cv::Mat& b, double gain_db) {
  const SensorModel m = fineSensor();
  const double g = std::pow(10.0, gain_db / 20.0);
  double measured = 0.0, expected = 0.0, n = 0.0;
  for (int y = 0; y < a.rows; ++y) {
    for (int x = 0; x < a.cols; ++x) {
      const double pa = a.at<std::uint8_t>(y, x), pb = b.at<std::uint8_t>(y, x);
      if (pa <= 0.0 || pb <= 0.0 || pa >= 255.0 || pb >= 255.0) {
        continue;
      }
      const double level = 0.5 * (pa + pb);
      const double var = 2.0 * (level * g / m.e_per_dn +
                                (m.read_noise_dn * g) * (m.read_noise_dn * g) + 1.0 / 12.0);
      const double d = pa - pb;
      if (d * d > 36.0 * var) {
        continue;
      }
      measured += d * d;
      expected += var;
      n += 1.0;
    }
  }
  return n > 0.0 ? NoiseCheck{measured / n, expected / n} : NoiseCheck{};
}

/// Two consecutive fine frames taken with exposure_us and gain_db (ticking until they come).
std::pair<cv::Mat, cv::Mat> twoFrames(const std::function<void()>& tick, EngineBridge& bridge,
                                      double exposure_us, double gain_db) {
  std::vector<cv::Mat> got;
  std::uint64_t last = 0;
  for (int i = 0; i < 30 && got.size() < 2; ++i) {
    tick();
    const FramePtr f = bridge.snapshot()->cameras.at("fine").frame;
    if (f && f->sequence != last && f->exposure_us == exposure_us && f->gain_db == gain_db) {
      got.push_back(f->image.clone());
      last = f->sequence;
    }
  }
  EXPECT_EQ(got.size(), 2u) << "no frames with exposure " << exposure_us << " gain " << gain_db;
  return got.size() == 2 ? std::make_pair(got[0], got[1]) : std::make_pair(cv::Mat(), cv::Mat());
}

TEST_F(CameraControlsTest, ExposureAndGainChangeTheSimulatedImageAsTheSensorModelSays) {
  CameraPanel* panel = window->cameraPanel();
  ASSERT_NE(panel, nullptr);
  QDoubleSpinBox* exposure = panel->exposureBox(QStringLiteral("fine"));
  QDoubleSpinBox* gain = panel->gainBox(QStringLiteral("fine"));
  ASSERT_TRUE(exposure && gain);
  ASSERT_TRUE(exposure->isEnabled());
  const CameraView v0 = bridge->snapshot()->cameras.at("fine");
  const double e0 = v0.exposure_us, g0 = v0.gain_db;
  EXPECT_DOUBLE_EQ(exposure->value(), e0);  // the box shows the device's setting
  EXPECT_NEAR(exposure->maximum(), v0.exposure_range_us.max, 0.5);  // the box shows whole us
  auto tick = [this] { step(1); };
  const auto [a0, b0] = twoFrames(tick, *bridge, e0, g0);
  ASSERT_FALSE(a0.empty());
  const double m0 = median(a0);
  ASSERT_GT(m0, 100.0);  // a bright background, far from black and from saturation
  ASSERT_LT(m0, 250.0);

  // Half the exposure: half the grey level.
  exposure->setValue(e0 / 2.0);
  const auto [a1, b1] = twoFrames(tick, *bridge, e0 / 2.0, g0);
  ASSERT_FALSE(a1.empty());
  EXPECT_DOUBLE_EQ(bridge->snapshot()->cameras.at("fine").exposure_us, e0 / 2.0);
  EXPECT_NEAR(median(a1) / m0, 0.5, 0.02);

  // +6 dB of gain: the level back to (nearly) where it was, the noise amplified with it.
  gain->setValue(g0 + 6.0);
  const auto [a2, b2] = twoFrames(tick, *bridge, e0 / 2.0, g0 + 6.0);
  ASSERT_FALSE(a2.empty());
  EXPECT_NEAR(median(a2) / m0, 0.5 * std::pow(10.0, 6.0 / 20.0), 0.02);
  // Each frame pair's noise is the model's at its gain (the variance estimate over ~10^5 pixels
  // is good to a few %), and 6 dB more gain at about the same level means clearly more noise.
  const NoiseCheck n0 = noise(a0, b0, g0), n2 = noise(a2, b2, g0 + 6.0);
  EXPECT_NEAR(n0.measured / n0.expected, 1.0, 0.1);
  EXPECT_NEAR(n2.measured / n2.expected, 1.0, 0.1);
  EXPECT_GT(n2.expected / n0.expected, 1.4);
  EXPECT_NEAR(n2.measured / n0.measured, n2.expected / n0.expected,
              0.15 * n2.expected / n0.expected);

  // A value the camera refuses is reported, and the box shows the device's value again.
  QSignalSpy events(bridge.get(), &EngineBridge::engineEvent);
  bridge->setCameraGain(QStringLiteral("fine"), 60.0);
  step(2);
  bool refused = false;
  for (const auto& e : events) {
    refused = refused || e.at(0).toString() == QStringLiteral("camera_refused");
  }
  EXPECT_TRUE(refused);
  EXPECT_NEAR(gain->value(), g0 + 6.0, 0.05);
}

TEST_F(CameraControlsTest, TheBacklightScalesEveryView) {
  CameraPanel* panel = window->cameraPanel();
  ASSERT_NE(panel, nullptr);
  QDoubleSpinBox* light = panel->lightBox();
  ASSERT_TRUE(light->isEnabled());
  ASSERT_TRUE(bridge->snapshot()->light.has_value());
  const double i0 = bridge->snapshot()->light->intensity;
  EXPECT_NEAR(light->value(), i0 * 100.0, 0.5);
  const CameraView v = bridge->snapshot()->cameras.at("fine");
  auto tick = [this] { step(1); };
  const auto [a0, b0] = twoFrames(tick, *bridge, v.exposure_us, v.gain_db);
  ASSERT_FALSE(a0.empty());
  light->setValue(i0 * 50.0);  // half, in %
  step(4);
  EXPECT_NEAR(bridge->snapshot()->light->intensity, i0 / 2.0, 1e-9);
  const auto [a1, b1] = twoFrames(tick, *bridge, v.exposure_us, v.gain_db);
  ASSERT_FALSE(a1.empty());
  EXPECT_NEAR(median(a1) / median(a0), 0.5, 0.02);
}

TEST_F(CameraControlsTest, FrameRateSetsTheFramesDeliveredAndTheTickCameraRetimesTheEngine) {
  CameraPanel* panel = window->cameraPanel();
  ASSERT_NE(panel, nullptr);
  const double period0 = bridge->snapshot()->timing.nominal_period_s;
  // The coarse camera at 10 Hz while the engine ticks at the fine camera's rate.
  panel->frameRateBox(QStringLiteral("coarse"))->setValue(10.0);
  step(3);
  EXPECT_DOUBLE_EQ(bridge->snapshot()->cameras.at("coarse").frame_rate_hz, 10.0);
  const std::uint64_t c0 = bridge->snapshot()->cameras.at("coarse").frames_received;
  const std::uint64_t f0 = bridge->snapshot()->cameras.at("fine").frames_received;
  const int ticks = 90;
  step(ticks);
  const double seconds = ticks * period0;
  const auto c1 = bridge->snapshot()->cameras.at("coarse").frames_received;
  const auto f1 = bridge->snapshot()->cameras.at("fine").frames_received;
  EXPECT_NEAR(static_cast<double>(c1 - c0), 10.0 * seconds, 1.0);
  EXPECT_NEAR(static_cast<double>(f1 - f0), seconds / period0, 1.0);

  // The fine camera at 15 Hz: the engine ticks at 15 Hz, one frame per tick.
  panel->frameRateBox(QStringLiteral("fine"))->setValue(15.0);
  step(2);
  EXPECT_NEAR(bridge->snapshot()->timing.nominal_period_s, 1.0 / 15.0, 1e-12);
  const double t0 = bridge->snapshot()->t_s;
  const auto g0 = bridge->snapshot()->cameras.at("fine").frames_received;
  step(30);
  EXPECT_NEAR(bridge->snapshot()->t_s - t0, 2.0, 1e-6);
  EXPECT_NEAR(static_cast<double>(bridge->snapshot()->cameras.at("fine").frames_received - g0),
              30.0, 1.0);

  // Below the stale-frame watchdog's rate, and while a task runs: refused, the tick kept.
  QSignalSpy events(bridge.get(), &EngineBridge::engineEvent);
  bridge->setCameraFrameRate(QStringLiteral("fine"), 2.0);
  step(1);
  bridge->startTrajectory(QStringLiteral("circle"), 20.0, 4.0, 4.0);
  step(3);
  ASSERT_EQ(bridge->snapshot()->task.phase, TaskPhase::Running);
  bridge->setCameraFrameRate(QStringLiteral("fine"), 20.0);
  step(2);
  int refused = 0;
  for (const auto& e : events) {
    refused += e.at(0).toString() == QStringLiteral("camera_refused") ? 1 : 0;
  }
  EXPECT_EQ(refused, 2);
  EXPECT_NEAR(bridge->snapshot()->timing.nominal_period_s, 1.0 / 15.0, 1e-12);
  EXPECT_DOUBLE_EQ(bridge->snapshot()->cameras.at("fine").frame_rate_hz, 15.0);
  bridge->cancelTask();
  step(5);
}

}  // namespace
}  // namespace umanip
