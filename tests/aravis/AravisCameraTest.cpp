// SPDX-License-Identifier: GPL-3.0-or-later
// The Aravis backend against Aravis's own in-process fake camera ("Fake_1"): lifecycle, settings
// with bounds, streaming through the latest-frame mailbox, and the image content end to end (the
// fake camera is told to fill every buffer with a known pattern). Real threads and a real camera
// stack: waits are bounded and assert on state, never on timing.
#include <chrono>
#include <thread>

#include <gtest/gtest.h>

#include "devices/aravis/AravisCamera.h"

namespace umanip::aravis {
namespace {

DeviceConfig fakeConfig() {
  return {
      {"device_id", "Fake_1"}, {"pixel_um", 4.65}, {"enable_fake_interface", true}, {"buffers", 4}};
}

/// Waits (bounded) for a frame from the mailbox.
FramePtr waitFrame(AravisCamera& cam, std::chrono::milliseconds limit = std::chrono::seconds(5)) {
  auto until = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < until) {
    if (FramePtr f = cam.latestFrame()) {
      return f;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return nullptr;
}

class AravisCameraTest : public ::testing::Test {
 protected:
  std::shared_ptr<SteadyClock> clock = std::make_shared<SteadyClock>();
};

TEST_F(AravisCameraTest, ConfiguresFromTheFakeCamera) {
  AravisCamera cam("fine", clock);
  ASSERT_TRUE(cam.configure(fakeConfig()).ok());
  EXPECT_EQ(cam.widthPx(), 512);
  EXPECT_EQ(cam.heightPx(), 512);
  EXPECT_DOUBLE_EQ(cam.pixelSizeUm(), 4.65);
  EXPECT_EQ(cam.pixelFormat(), PixelFormat::Mono8);
  EXPECT_GT(cam.maxFrameRateHz(), 0.0);
  // The camera's own identity (Aravis's fake camera: vendor Aravis, model Fake, serial 1): the
  // calibration store tells physical cameras apart by it.
  EXPECT_EQ(cam.info().vendor, "Aravis");
  EXPECT_EQ(cam.info().model, "Fake");
  EXPECT_EQ(cam.info().serial, "1");
  EXPECT_TRUE(cam.shutdown().ok());
}

TEST_F(AravisCameraTest, BadConfigAndUnknownCameraAreClearErrors) {
  AravisCamera a("fine", clock);
  Status s = a.configure({{"pixel_um", 4.65}});
  EXPECT_EQ(s.code(), ErrorCode::InvalidArgument);
  EXPECT_NE(s.message().find("device_id"), std::string::npos) << s.message();
  AravisCamera b("fine", clock);
  s = b.configure({{"device_id", "Fake_1"}, {"interfaces", {"Fake"}}});
  EXPECT_NE(s.message().find("pixel_um"), std::string::npos) << s.message();
  AravisCamera c("fine", clock);
  s = c.configure(
      {{"device_id", "NoSuchVendor-000"}, {"pixel_um", 4.65}, {"interfaces", {"Fake"}}});
  EXPECT_EQ(s.code(), ErrorCode::NotConnected) << s.toString();
  EXPECT_NE(s.message().find("NoSuchVendor-000"), std::string::npos);
  EXPECT_EQ(c.state(), LifecycleState::Unconfigured);
  AravisCamera d("fine", clock);
  DeviceConfig cfg = fakeConfig();
  cfg["pixel_format"] = "RGB8";
  EXPECT_EQ(d.configure(cfg).code(), ErrorCode::InvalidArgument);
}

TEST_F(AravisCameraTest, SettingsAreCheckedAgainstTheCameraBounds) {
  AravisCamera cam("fine", clock);
  ASSERT_TRUE(cam.configure(fakeConfig()).ok());
  ASSERT_TRUE(cam.setExposureUs(5000.0).ok());
  EXPECT_NEAR(cam.exposureUs(), 5000.0, 1.0);
  EXPECT_EQ(cam.setExposureUs(1e9).code(), ErrorCode::OutOfRange);
  EXPECT_NEAR(cam.exposureUs(), 5000.0, 1.0);
  ASSERT_TRUE(cam.setFrameRateHz(50.0).ok());
  EXPECT_NEAR(cam.frameRateHz(), 50.0, 0.5);
  EXPECT_EQ(cam.setFrameRateHz(cam.maxFrameRateHz() * 2).code(), ErrorCode::OutOfRange);
  EXPECT_EQ(cam.setGainDb(-1000.0).code(), ErrorCode::OutOfRange);
  EXPECT_TRUE(cam.shutdown().ok());
}

TEST_F(AravisCameraTest, StreamsFramesWithIncreasingSequence) {
  AravisCamera cam("fine", clock);
  ASSERT_TRUE(cam.configure(fakeConfig()).ok());
  EXPECT_EQ(cam.startStream().code(), ErrorCode::InvalidState);  // not active yet
  ASSERT_TRUE(cam.activate().ok());
  ASSERT_TRUE(cam.setFrameRateHz(100.0).ok());
  ASSERT_TRUE(cam.startStream().ok());
  EXPECT_TRUE(cam.isStreaming());
  FramePtr a = waitFrame(cam);
  ASSERT_NE(a, nullptr);
  EXPECT_EQ(a->image.cols, 512);
  EXPECT_EQ(a->image.rows, 512);
  EXPECT_EQ(a->image.type(), CV_8UC1);
  EXPECT_EQ(a->camera, "fine");
  FramePtr b = waitFrame(cam);
  ASSERT_NE(b, nullptr);
  EXPECT_GT(b->sequence, a->sequence);
  EXPECT_GE(b->timestamp.count(), a->timestamp.count());
  ASSERT_TRUE(cam.stopStream().ok());
  EXPECT_FALSE(cam.isStreaming());
  StreamStats st = cam.streamStats();
  EXPECT_GE(st.delivered, 2u);
  EXPECT_EQ(st.failures, 0u);
  // Frames counted by sequence: every exposed frame was delivered or counted dropped.
  EXPECT_GE(st.delivered + st.dropped, b->sequence - a->sequence + 1);
  EXPECT_TRUE(cam.shutdown().ok());
  EXPECT_TRUE(cam.shutdown().ok());
}

TEST_F(AravisCameraTest, ImageContentArrivesIntact) {
  // At exposure 10 ms and gain 0 the fake camera fills Mono8 buffers with the diagonal ramp
  // (x + y + frame_id) % 255 (arvfakecamera.c): every pixel of the received frame must follow it.
  AravisCamera cam("fine", clock);
  DeviceConfig cfg = fakeConfig();
  cfg["exposure_us"] = 10000.0;
  cfg["gain"] = 0.0;
  ASSERT_TRUE(cam.configure(cfg).ok());
  ASSERT_TRUE(cam.activate().ok());
  ASSERT_TRUE(cam.startStream().ok());
  FramePtr f = waitFrame(cam);
  ASSERT_NE(f, nullptr);
  ASSERT_TRUE(cam.stopStream().ok());
  (void)cam.shutdown();
  const int k = f->image.at<unsigned char>(0, 0);
  int wrong = 0;
  for (int y = 0; y < f->image.rows; ++y) {
    for (int x = 0; x < f->image.cols; ++x) {
      wrong += f->image.at<unsigned char>(y, x) != (x + y + k) % 255;
    }
  }
  EXPECT_EQ(wrong, 0);
  EXPECT_NEAR(f->exposure_us, 10000.0, 1.0);
}

TEST_F(AravisCameraTest, StopWhenNotStreamingIsHarmless) {
  AravisCamera cam("fine", clock);
  ASSERT_TRUE(cam.configure(fakeConfig()).ok());
  ASSERT_TRUE(cam.activate().ok());
  EXPECT_TRUE(cam.stopStream().ok());
  EXPECT_EQ(cam.latestFrame(), nullptr);
  ASSERT_TRUE(cam.deactivate().ok());
  EXPECT_TRUE(cam.shutdown().ok());
}

}  // namespace
}  // namespace umanip::aravis
