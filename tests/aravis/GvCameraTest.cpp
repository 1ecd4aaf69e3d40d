// SPDX-License-Identifier: GPL-3.0-or-later
// The Aravis backend against Aravis's GigE Vision simulator on 127.0.0.1 (in-process
// arv_gv_fake_camera_new: real GVCP and GVSP over UDP, the code path of a GigE camera), with the
// simulator's packet loss on: frames still arrive, the lost packets are asked for again and
// counted in StreamStats, and a simulator that stops becomes a device fault within the camera's
// frame timeout, not a hang. Then the CLI end to end: `grab` saves the frames it reports (16-bit
// TIFF, metadata) and `devices` finds the camera by discovery. The program runs in a network
// namespace of its own (netns_main.cpp). Waits are bounded and assert on state, never on timing.
#include <chrono>
#include <filesystem>
#include <fstream>
#include <future>
#include <sstream>
#include <thread>

#include <arv.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "app/cli/Cli.h"
#include "devices/aravis/AravisCamera.h"

namespace umanip::aravis {
namespace {

namespace fs = std::filesystem;

bool privateNetwork() {
  const char* v = std::getenv("UMANIP_NETNS");
  return v && std::string(v) == "private";
}

/// The simulator, on 127.0.0.1 with serial "GVTest" (discovery shows "Aravis-Fake-GVTest").
class GvSimulator {
 public:
  explicit GvSimulator(double lost_ratio = 0.0) {
    m_sim = arv_gv_fake_camera_new("127.0.0.1", "GVTest");
    if (m_sim) {
      g_object_set(m_sim, "gvsp-lost-ratio", lost_ratio, nullptr);
    }
  }
  ~GvSimulator() { stop(); }
  GvSimulator(const GvSimulator&) = delete;
  GvSimulator& operator=(const GvSimulator&) = delete;
  bool running() const { return m_sim && arv_gv_fake_camera_is_running(m_sim); }
  /// The camera goes away (its threads joined, its sockets closed): a pulled cable.
  void stop() { g_clear_object(&m_sim); }

 private:
  ArvGvFakeCamera* m_sim = nullptr;
};

DeviceConfig gvConfig() {
  return {{"device_id", "127.0.0.1"},
          {"pixel_um", 5.5},
          {"interfaces", {"GigEVision"}},
          {"buffers", 8},
          {"frame_timeout_s", 1.0}};
}

class GvCameraTest : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!privateNetwork()) {
      // Without a namespace of its own the fixed port may be another program's simulator.
      GTEST_SKIP() << "no private network namespace: the GigE simulator's port is machine-wide";
    }
  }
  std::shared_ptr<SteadyClock> clock = std::make_shared<SteadyClock>();
};

/// Streams at 50 Hz until `frames` complete frames arrived (bounded); the stream's statistics.
StreamStats streamThroughLoss(AravisCamera& cam, int frames, int& complete) {
  complete = 0;
  EXPECT_TRUE(cam.activate().ok());
  EXPECT_TRUE(cam.setFrameRateHz(50.0).ok());
  EXPECT_TRUE(cam.startStream().ok());
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (complete < frames && std::chrono::steady_clock::now() < until && cam.isActive()) {
    if (FramePtr f = cam.latestFrame()) {
      ++complete;
      EXPECT_EQ(f->image.cols, 512);
    } else {
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
  }
  const StreamStats st = cam.streamStats();
  EXPECT_TRUE(cam.stopStream().ok());
  EXPECT_TRUE(cam.shutdown().ok());
  return st;
}

TEST_F(GvCameraTest, FramesArriveThroughPacketLossAndTheLossIsCounted) {
  GvSimulator sim(0.002);  // 2 packets in 1000 lost
  ASSERT_TRUE(sim.running());
  AravisCamera cam("fine", clock);
  Status s = cam.configure(gvConfig());
  ASSERT_TRUE(s.ok()) << s.toString();
  EXPECT_EQ(cam.widthPx(), 512);
  int complete = 0;
  const StreamStats st = streamThroughLoss(cam, 20, complete);
  EXPECT_GE(complete, 20) << "complete frames through the loss";
  // The simulator does not advertise packet resend, so Aravis (arvgvdevice.c) asks for nothing
  // again: the lost packets stay missing, and their frames are counted incomplete, never
  // published.
  EXPECT_GT(st.missing_packets, 0u);
  EXPECT_GT(st.failures, 0u);
  EXPECT_EQ(st.resend_requests, 0u);
}

TEST_F(GvCameraTest, WithResendForcedTheRequestsAreCounted) {
  GvSimulator sim(0.002);
  ASSERT_TRUE(sim.running());
  AravisCamera cam("fine", clock);
  DeviceConfig c = gvConfig();
  c["packet_resend"] = "always";  // ask for lost packets again, capability or not
  ASSERT_TRUE(cam.configure(c).ok());
  int complete = 0;
  const StreamStats st = streamThroughLoss(cam, 20, complete);
  EXPECT_GE(complete, 20);
  EXPECT_GT(st.resend_requests, 0u) << "lost packets are asked for again";
  EXPECT_EQ(st.resent_packets, 0u);  // the simulator ignores the requests
  EXPECT_GT(st.missing_packets, 0u);
}

TEST_F(GvCameraTest, AStoppedSimulatorIsADeviceFaultNotAHang) {
  GvSimulator sim;
  ASSERT_TRUE(sim.running());
  AravisCamera cam("fine", clock);
  ASSERT_TRUE(cam.configure(gvConfig()).ok());
  ASSERT_TRUE(cam.activate().ok());
  ASSERT_TRUE(cam.startStream().ok());
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  FramePtr first;
  while (!first && std::chrono::steady_clock::now() < until) {
    first = cam.latestFrame();
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  ASSERT_NE(first, nullptr);
  sim.stop();
  // The camera's own frame timeout (1 s here), far inside the wait's bound.
  while (cam.isActive() && std::chrono::steady_clock::now() < until + std::chrono::seconds(10)) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_EQ(cam.state(), LifecycleState::Unconfigured);
  EXPECT_EQ(cam.faultCount(), 1u);
  const Status why = cam.lastError();
  EXPECT_TRUE(why.code() == ErrorCode::Timeout || why.code() == ErrorCode::NotConnected)
      << why.toString();
  EXPECT_NE(why.message().find("camera 'fine'"), std::string::npos) << why.message();
  // Shutting down a camera that is gone returns (Aravis's own bounded retries), it does not hang.
  auto done = std::async(std::launch::async, [&cam] { return cam.shutdown(); });
  ASSERT_EQ(done.wait_for(std::chrono::seconds(30)), std::future_status::ready);
}

struct Cli {
  int code;
  std::string out, err;
};
Cli cli(const std::vector<std::string>& args) {
  std::ostringstream out, err;
  const int code = runCli(args, out, err);
  return {code, out.str(), err.str()};
}

TEST_F(GvCameraTest, GrabSavesTheFramesItReports) {
  GvSimulator sim(0.001);
  ASSERT_TRUE(sim.running());
  const fs::path dir = fs::temp_directory_path() / "umanip-grab-test";
  fs::remove_all(dir);
  Cli r = cli({"grab", "--camera", "127.0.0.1", "--frames", "6", "--out", dir.string(), "--format",
               "tiff", "--pixel-format", "Mono16", "--interfaces", "GigEVision"});
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  ASSERT_EQ(j["frames"], 6);
  ASSERT_EQ(j["files"].size(), 6u);
  EXPECT_GT(j["frame_rate_hz"].get<double>(), 0.0);
  EXPECT_TRUE(j.contains("resend_requests"));
  std::uint64_t last_seq = 0;
  for (const auto& f : j["files"]) {
    const fs::path img = dir / f.get<std::string>();
    cv::Mat m = cv::imread(img.string(), cv::IMREAD_UNCHANGED);
    ASSERT_FALSE(m.empty()) << img;
    EXPECT_EQ(m.depth(), CV_16U);  // TIFF kept the 16 bits
    EXPECT_EQ(m.cols, 512);
    fs::path meta = img;
    meta.replace_extension(".json");
    std::ifstream in(meta);
    const auto mj = nlohmann::json::parse(in);
    EXPECT_EQ(mj["file"], f);
    EXPECT_EQ(mj["format"], "Mono16");
    EXPECT_EQ(mj["width"], 512);
    EXPECT_GT(mj["sequence"].get<std::uint64_t>(), last_seq);  // in order
    last_seq = mj["sequence"].get<std::uint64_t>();
  }
  // CSV metadata: a header and one line per frame.
  fs::remove_all(dir);
  Cli c = cli({"grab", "--camera", "127.0.0.1", "--frames", "3", "--out", dir.string(),
               "--metadata", "csv", "--interfaces", "GigEVision"});
  ASSERT_EQ(c.code, 0) << c.err;
  std::ifstream csv(dir / "frames.csv");
  std::string line;
  int lines = 0;
  std::getline(csv, line);
  EXPECT_EQ(line, "file,sequence,timestamp_s,exposure_us,gain,width,height,format");
  while (std::getline(csv, line)) {
    ++lines;
    EXPECT_TRUE(fs::exists(dir / line.substr(0, line.find(',')))) << line;
  }
  EXPECT_EQ(lines, 3);
  fs::remove_all(dir);
}

TEST_F(GvCameraTest, GrabFromACameraThatIsNotThereIsADeviceError) {
  // No simulator: nothing answers on 127.0.0.1 (unicast only).
  Cli r = cli({"grab", "--camera", "127.0.0.1", "--frames", "2", "--out",
               (fs::temp_directory_path() / "umanip-grab-none").string(), "--interfaces",
               "GigEVision"});
  EXPECT_EQ(r.code, 3) << r.err;
  EXPECT_NE(r.err.find("127.0.0.1"), std::string::npos) << r.err;
}

TEST_F(GvCameraTest, DevicesFindsTheCameraByDiscovery) {
  GvSimulator sim;
  ASSERT_TRUE(sim.running());
  Cli r = cli({"devices", "--json", "--no-probe-serial", "--camera-interfaces", "GigEVision"});
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  bool found = false;
  for (const auto& c : j["cameras"]) {
    found = found || (c["id"] == "Aravis-Fake-GVTest" && c["protocol"] == "GigEVision" &&
                      c["address"] == "127.0.0.1");
  }
  EXPECT_TRUE(found) << r.out;
}

}  // namespace
}  // namespace umanip::aravis
