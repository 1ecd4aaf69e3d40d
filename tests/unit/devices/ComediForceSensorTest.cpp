// SPDX-License-Identifier: GPL-3.0-or-later
// The Comedi force-sensor backend through its seam (AnalogInput): a fake board stands in for the
// DAQ, so the conversion from raw counts to uN (the certificate's sensitivity and offset), the
// tare, saturation at the ADC rails and above the rated range, the bounded sample buffer, a board
// that stops answering (a device fault), and config errors naming the key are all checked without
// hardware or the kernel's comedi modules. Real threads: waits are bounded and assert on values.
#include <atomic>
#include <chrono>
#include <thread>

#include <gtest/gtest.h>

#include "devices/comedi/ComediForceSensor.h"

namespace umanip::comedi {
namespace {

/// A 16-bit board, one analog-input subdevice (0) of 8 channels, range 0 = [-10, 10] V. The test
/// sets the raw value every read returns, and can make reads fail.
struct FakeBoardState {
  std::atomic<std::uint32_t> raw{32768};
  std::atomic<bool> fail{false};
  std::atomic<int> reads{0};
  std::atomic<unsigned> last_channel{99};
  std::atomic<int> last_aref{-1};
};

class FakeBoard final : public AnalogInput {
 public:
  explicit FakeBoard(std::shared_ptr<FakeBoardState> s) : m_s(std::move(s)) {}
  std::string boardName() const override { return "fake-daq"; }
  Expected<unsigned> analogInputSubdevice(int subdevice) override {
    if (subdevice > 0) {
      return makeError(ErrorCode::InvalidArgument,
                       "subdevice=" + std::to_string(subdevice) + " is not an analog input");
    }
    return 0u;
  }
  Expected<AnalogRange> channelRange(unsigned, unsigned channel, unsigned range) override {
    if (channel >= 8) {
      return makeError(ErrorCode::InvalidArgument,
                       "channel=" + std::to_string(channel) + " but subdevice 0 has 8 channels");
    }
    if (range != 0) {
      return makeError(ErrorCode::InvalidArgument,
                       "range=" + std::to_string(range) + " but channel has 1 ranges");
    }
    return AnalogRange{-10.0, 10.0, 65535};
  }
  Expected<std::uint32_t> read(unsigned, unsigned channel, unsigned,
                               AnalogReference aref) override {
    m_s->reads.fetch_add(1);
    m_s->last_channel.store(channel);
    m_s->last_aref.store(static_cast<int>(aref));
    if (m_s->fail.load()) {
      return makeError(ErrorCode::HardwareFault, "comedi_data_read on fake channel " +
                                                     std::to_string(channel) + ": I/O error");
    }
    return m_s->raw.load();
  }

 private:
  std::shared_ptr<FakeBoardState> m_s;
};

class ComediForceSensorTest : public ::testing::Test {
 protected:
  std::shared_ptr<FakeBoardState> board = std::make_shared<FakeBoardState>();
  std::shared_ptr<SteadyClock> clock = std::make_shared<SteadyClock>();
  std::string opened;

  std::unique_ptr<ComediForceSensor> sensor() {
    return std::make_unique<ComediForceSensor>(
        "probe", clock, [this](const std::string& dev) -> Expected<std::unique_ptr<AnalogInput>> {
          opened = dev;
          if (dev == "/dev/comedi9") {
            return makeError(ErrorCode::NotConnected, "cannot open Comedi device " + dev);
          }
          return std::unique_ptr<AnalogInput>(std::make_unique<FakeBoard>(board));
        });
  }
  static DeviceConfig config() {
    return {{"driver", "comedi"},   {"device", "/dev/comedi0"}, {"channel", 3},
            {"uN_per_volt", 200.0}, {"offset_v", 0.5},          {"sample_rate_hz", 2000}};
  }
  /// Waits (bounded) until the sensor has read the board min_reads times after the call (so the
  /// newest sample is of the raw value set before it); returns the samples taken meanwhile.
  std::vector<ForceSample> freshSamples(ComediForceSensor& s, int min_reads = 3) {
    const int reads0 = board->reads.load();
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
    std::vector<ForceSample> all;
    (void)s.takeSamples();
    while (std::chrono::steady_clock::now() < until) {
      if (board->reads.load() >= reads0 + min_reads) {
        auto t = s.takeSamples();
        if (t && !t->empty()) {
          return *t;
        }
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
    return all;
  }
  static double volts(std::uint32_t raw) { return -10.0 + 20.0 * raw / 65535.0; }
};

TEST_F(ComediForceSensorTest, ConvertsCountsToMicronewtonsWithTheCertificate) {
  auto s = sensor();
  ASSERT_TRUE(s->configure(config()).ok());
  EXPECT_EQ(opened, "/dev/comedi0");
  EXPECT_EQ(s->boardName(), "fake-daq");
  // 20 V over 65535 counts at 200 uN/V; the ADC spans 9.5 V below and 10.5 V above the offset.
  EXPECT_NEAR(s->resolutionUN(), 20.0 / 65535 * 200.0, 1e-12);
  EXPECT_NEAR(s->rangeUN(), 9.5 * 200.0, 1e-9);
  EXPECT_DOUBLE_EQ(s->sampleRateHz(), 2000.0);
  ASSERT_TRUE(s->activate().ok());
  board->raw = 40000;
  auto got = freshSamples(*s);
  ASSERT_FALSE(got.empty());
  EXPECT_NEAR(got.back().force_uN, (volts(40000) - 0.5) * 200.0, 1e-9);
  EXPECT_FALSE(got.back().saturated);
  EXPECT_EQ(board->last_channel.load(), 3u);
  EXPECT_EQ(board->last_aref.load(), static_cast<int>(AnalogReference::Differential));
  for (std::size_t i = 1; i < got.size(); ++i) {
    EXPECT_GE(got[i].t, got[i - 1].t);  // oldest first
  }
  auto latest = s->latestSample();
  ASSERT_TRUE(latest);
  EXPECT_NEAR(latest->force_uN, got.back().force_uN, 1e-9);
  EXPECT_TRUE(s->shutdown().ok());
}

TEST_F(ComediForceSensorTest, TareZeroesTheReadingAtTheCurrentLoad) {
  auto s = sensor();
  DeviceConfig c = config();
  c["tare_uN"] = 10.0;
  ASSERT_TRUE(s->configure(c).ok());
  // Before any sample there is nothing to tare on (and a tare needs an active sensor).
  EXPECT_EQ(s->tare().code(), ErrorCode::InvalidState);
  ASSERT_TRUE(s->activate().ok());
  board->raw = 36000;
  // The tare averages the last 50 ms (100 samples at 2 kHz): let the window fill with this load.
  auto before = freshSamples(*s, 110);
  ASSERT_FALSE(before.empty());
  EXPECT_NEAR(before.back().force_uN, (volts(36000) - 0.5) * 200.0 - 10.0, 1e-9);
  ASSERT_TRUE(s->tare().ok());
  EXPECT_NEAR(s->tareUN(), (volts(36000) - 0.5) * 200.0, 1e-9);
  auto after = freshSamples(*s);
  ASSERT_FALSE(after.empty());
  EXPECT_NEAR(after.back().force_uN, 0.0, 1e-9);
  board->raw = 37000;  // a load after the tare reads as its change
  auto loaded = freshSamples(*s);
  ASSERT_FALSE(loaded.empty());
  EXPECT_NEAR(loaded.back().force_uN, (volts(37000) - volts(36000)) * 200.0, 1e-9);
  EXPECT_TRUE(s->shutdown().ok());
}

TEST_F(ComediForceSensorTest, RailsAndTheRatedRangeSaturate) {
  auto s = sensor();
  DeviceConfig c = config();
  c["range_uN"] = 1000.0;
  ASSERT_TRUE(s->configure(c).ok());
  EXPECT_DOUBLE_EQ(s->rangeUN(), 1000.0);  // the sensor's rating, narrower than the ADC's 1900
  EXPECT_TRUE(s->convert(65535, Timestamp{0}).saturated);   // the ADC's top rail
  EXPECT_TRUE(s->convert(0, Timestamp{0}).saturated);       // its bottom rail
  EXPECT_TRUE(s->convert(60000, Timestamp{0}).saturated);   // 1562 uN: above the rating
  EXPECT_FALSE(s->convert(50000, Timestamp{0}).saturated);  // 952 uN: inside it
  EXPECT_TRUE(s->shutdown().ok());
}

TEST_F(ComediForceSensorTest, ABoardThatFailsIsADeviceFault) {
  auto s = sensor();
  ASSERT_TRUE(s->configure(config()).ok());
  ASSERT_TRUE(s->activate().ok());
  ASSERT_FALSE(freshSamples(*s).empty());
  board->fail = true;
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (s->isActive() && std::chrono::steady_clock::now() < until) {
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  EXPECT_EQ(s->state(), LifecycleState::Unconfigured);  // left Active: the engine stops motion
  EXPECT_EQ(s->faultCount(), 1u);
  EXPECT_NE(s->lastError().message().find("force 'probe'"), std::string::npos)
      << s->lastError().message();
  EXPECT_NE(s->lastError().message().find("channel 3"), std::string::npos);
  EXPECT_EQ(s->takeSamples().error().code(), ErrorCode::InvalidState);
  EXPECT_TRUE(s->shutdown().ok());
}

TEST_F(ComediForceSensorTest, ASlowConsumerLosesTheOldestSamplesCounted) {
  auto s = sensor();
  DeviceConfig c = config();
  c["buffer_samples"] = 16;
  ASSERT_TRUE(s->configure(c).ok());
  ASSERT_TRUE(s->activate().ok());
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (s->overflowCount() == 0 && std::chrono::steady_clock::now() < until) {
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  EXPECT_GT(s->overflowCount(), 0u);
  auto got = s->takeSamples();
  ASSERT_TRUE(got);
  EXPECT_LE(got->size(), 16u);
  EXPECT_TRUE(s->shutdown().ok());
}

TEST_F(ComediForceSensorTest, ConfigErrorsNameTheKey) {
  struct Case {
    DeviceConfig patch;
    std::string says;
  };
  for (const Case& k : std::vector<Case>{
           {{{"channel", nullptr}}, "channel is required"},
           {{{"uN_per_volt", "400"}}, "uN_per_volt=400: expected a non-zero number"},
           {{{"aref", "floating"}}, "aref=floating: expected one of ground, common, diff, other"},
           {{{"sample_rate_hz", 50000}}, "sample_rate_hz=50000"},
           {{{"channel", 12}}, "channel=12 but subdevice 0 has 8 channels"},
           {{{"range", 2}}, "range=2"},
           {{{"device", "/dev/comedi9"}}, "cannot open Comedi device /dev/comedi9"}}) {
    DeviceConfig c = config();
    c.merge_patch(k.patch);
    auto s = sensor();
    Status st = s->configure(c);
    EXPECT_FALSE(st.ok()) << k.patch.dump();
    EXPECT_NE(st.message().find(k.says), std::string::npos) << st.message();
    EXPECT_NE(st.message().find("force 'probe'"), std::string::npos) << st.message();
    EXPECT_EQ(s->state(), LifecycleState::Unconfigured);
  }
}

}  // namespace
}  // namespace umanip::comedi
