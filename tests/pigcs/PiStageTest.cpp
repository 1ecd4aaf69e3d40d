// SPDX-License-Identifier: GPL-3.0-or-later
// The PI GCS driver against a GCS peer on loopback (GcsPeer.h): identification and travel limits
// from the controller, unit conversion (um <-> mm), moves and on-target, referencing on activation
// when configured, velocity mode as a bounded look-ahead move, controller errors with PI's text,
// the emergency stop byte, and timeouts/disconnects as device faults, numbers with '.' under a
// decimal-comma locale. Real sockets: waits are bounded and assert on state.
#include <algorithm>
#include <chrono>
#include <clocale>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>
#include <sys/wait.h>
#include <thread>

#include <gtest/gtest.h>

#include "devices/pigcs/GcsClient.h"
#include "devices/pigcs/PiStage.h"
#include "tests/common/CommaDecimalLocale.h"
#include "tests/pigcs/GcsPeer.h"

namespace umanip::pigcs {
namespace {

using umanip::testing::CommaDecimalLocale;

DeviceConfig stageConfig(int port) {
  return {{"transport", "tcp"},
          {"host", "127.0.0.1"},
          {"port", port},
          {"timeout_ms", 300},
          {"axes",
           {{{"name", "x"}, {"id", "1"}, {"max_velocity_um_s", 1500}},
            {{"name", "y"}, {"id", "2"}, {"max_velocity_um_s", 1500}},
            {{"name", "z"}, {"id", "3"}, {"max_velocity_um_s", 1500}}}}};
}

bool waitOnTarget(PiStage& s, std::chrono::milliseconds limit = std::chrono::seconds(5)) {
  auto until = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < until) {
    auto ont = s.onTarget();
    if (ont && *ont) {
      return true;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return false;
}

/// A transport that answers from a script, for malformed replies the peer never sends.
class ScriptedTransport final : public GcsTransport {
 public:
  explicit ScriptedTransport(std::deque<std::string> answers) : m_answers(std::move(answers)) {}
  Status write(const std::string&) override { return {}; }
  Expected<std::string> readLine(std::chrono::milliseconds) override {
    if (m_answers.empty()) {
      return makeError(ErrorCode::Timeout, "script: no more answers");
    }
    std::string l = m_answers.front();
    m_answers.pop_front();
    return l;
  }
  void drain() override {}
  std::string describe() const override { return "script"; }

 private:
  std::deque<std::string> m_answers;
};

TEST(PiGcsClientTest, NumbersUseAPointAndSixDecimals) {
  EXPECT_EQ(formatGcsNumber(1.5), "1.500000");
  EXPECT_EQ(formatGcsNumber(-0.0000504), "-0.000050");
  EXPECT_EQ(gcsErrorText(7), "position out of limits");
  EXPECT_EQ(gcsErrorCode(7), ErrorCode::OutOfRange);
  EXPECT_EQ(gcsErrorCode(5), ErrorCode::InvalidState);
  EXPECT_EQ(gcsErrorCode(504), ErrorCode::HardwareFault);
}

TEST(PiGcsClientTest, NumbersAreWrittenWithAPointUnderADecimalCommaLocale) {
  CommaDecimalLocale locale;
  ASSERT_TRUE(locale.error().empty()) << locale.error();
  char printed[16];
  std::snprintf(printed, sizeof printed, "%.1f", 12.5);
  ASSERT_STREQ(printed, "12,5");  // the locale is in effect: printf would write a comma
  EXPECT_EQ(formatGcsNumber(12.5), "12.500000");
  {
    test::GcsPeer peer;
    peer.setReferenced(true);
    PiStage stage("probe");
    ASSERT_TRUE(stage.configure(stageConfig(peer.port())).ok());
    EXPECT_DOUBLE_EQ(stage.axes()[2].max_um, 15000.0);  // TMX? "3=15.000000" read back
    ASSERT_TRUE(stage.activate().ok());
    std::vector<double> t{7612.5, 7400.0, 7500.25};
    Status s = stage.moveAbsoluteUm(t);
    ASSERT_TRUE(s.ok()) << s.toString();
    std::string mov;
    for (const std::string& l : peer.log()) {
      if (l.rfind("MOV ", 0) == 0) {
        mov = l;
      }
    }
    EXPECT_EQ(mov, "MOV 1 7.612500 2 7.400000 3 7.500250");
    EXPECT_NEAR(peer.axis("1").target, 7.6125, 1e-9);
    ASSERT_TRUE(waitOnTarget(stage));
    auto pos = stage.positionUm();
    ASSERT_TRUE(pos) << pos.error().toString();
    EXPECT_NEAR((*pos)[0], 7612.5, 1e-3);
    EXPECT_TRUE(stage.shutdown().ok());
  }
}

TEST(PiGcsClientTest, AnAnswerMustBeAWholeNumberNotItsPrefix) {
  // "7,500000" is what a printf under de_DE writes: from_chars alone would take the 7.
  GcsClient c(std::make_unique<ScriptedTransport>(
                  std::deque<std::string>{"1=7,500000\n", "0x\n", "1=7.500000\n"}),
              std::chrono::milliseconds(100));
  auto pos = c.queryAxisValues("POS? 1");
  ASSERT_FALSE(pos);
  EXPECT_EQ(pos.error().code(), ErrorCode::HardwareFault);
  EXPECT_NE(pos.error().message().find("'1=7,500000'"), std::string::npos) << pos.error().message();
  auto err = c.lastError();
  ASSERT_FALSE(err);
  EXPECT_NE(err.error().message().find("'0x'"), std::string::npos) << err.error().message();
  auto ok = c.queryAxisValues("POS? 1");
  ASSERT_TRUE(ok) << ok.error().toString();
  EXPECT_DOUBLE_EQ(ok->at("1"), 7.5);
}

TEST(PiGcsClientTest, ReadsMultiLineAnswersAndErrors) {
  test::GcsPeer peer;
  auto t = connectTcp("127.0.0.1", peer.port(), std::chrono::milliseconds(300));
  ASSERT_TRUE(t) << t.error().toString();
  GcsClient c(std::move(*t), std::chrono::milliseconds(300));
  auto sai = c.query("SAI?");
  ASSERT_TRUE(sai) << sai.error().toString();
  EXPECT_EQ(*sai, (std::vector<std::string>{"1", "2", "3"}));
  auto tmx = c.queryAxisValues("TMX? 1 3");
  ASSERT_TRUE(tmx);
  EXPECT_DOUBLE_EQ(tmx->at("3"), 15.0);
  Status s = c.command("FOO 1");
  EXPECT_EQ(s.code(), ErrorCode::InvalidArgument);
  EXPECT_NE(s.message().find("controller error 2 (unknown command)"), std::string::npos)
      << s.message();
  auto err = c.lastError();
  ASSERT_TRUE(err);
  EXPECT_EQ(*err, 0);  // ERR? reset it
  auto ready = c.queryChar(7);
  ASSERT_TRUE(ready);
  EXPECT_EQ(static_cast<unsigned char>(ready->back()), 0xB1);
}

TEST(PiStageTest, ConfiguresLimitsFromTheController) {
  test::GcsPeer peer;
  PiStage stage("probe");
  ASSERT_TRUE(stage.configure(stageConfig(peer.port())).ok());
  EXPECT_NE(stage.identity().find("C-884"), std::string::npos);
  ASSERT_EQ(stage.axisCount(), 3u);
  EXPECT_DOUBLE_EQ(stage.axes()[0].min_um, 0.0);
  EXPECT_DOUBLE_EQ(stage.axes()[2].max_um, 15000.0);  // 15 mm travel
  EXPECT_FALSE(stage.isReferenced());
  EXPECT_TRUE(stage.shutdown().ok());
}

TEST(PiStageTest, BadConfigAndNoControllerAreClearErrors) {
  PiStage a("probe");
  DeviceConfig noAxes = stageConfig(1);
  noAxes.erase("axes");
  EXPECT_EQ(a.configure(noAxes).code(), ErrorCode::InvalidArgument);
  PiStage b("probe");
  DeviceConfig badTransport = stageConfig(1);
  badTransport["transport"] = "carrier-pigeon";
  Status s = b.configure(badTransport);
  EXPECT_NE(s.message().find("transport=carrier-pigeon"), std::string::npos) << s.message();
  // Nothing listens on this port: NotConnected naming the address.
  int port;
  {
    test::GcsPeer gone;
    port = gone.port();
  }
  PiStage c("probe");
  s = c.configure(stageConfig(port));
  EXPECT_EQ(s.code(), ErrorCode::NotConnected) << s.toString();
  EXPECT_NE(s.message().find("127.0.0.1:" + std::to_string(port)), std::string::npos);
  test::GcsPeer peer;
  PiStage d("probe");
  DeviceConfig missingAxis = stageConfig(peer.port());
  missingAxis["axes"][2]["id"] = "9";
  s = d.configure(missingAxis);
  EXPECT_NE(s.message().find("no axis '9'"), std::string::npos) << s.message();
}

TEST(PiStageTest, MovesInMicrometresAndReachesTarget) {
  test::GcsPeer peer;
  PiStage stage("probe");
  ASSERT_TRUE(stage.configure(stageConfig(peer.port())).ok());
  ASSERT_TRUE(stage.activate().ok());
  EXPECT_TRUE(peer.axis("1").servo);
  // Not referenced: the controller refuses with error 5, reported with PI's text.
  std::vector<double> t{7600.0, 7400.0, 7500.5};
  Status s = stage.moveAbsoluteUm(t);
  EXPECT_EQ(s.code(), ErrorCode::InvalidState) << s.toString();
  EXPECT_NE(s.message().find("move without reference"), std::string::npos);
  ASSERT_TRUE(stage.reference().ok());
  EXPECT_TRUE(stage.isReferenced());
  ASSERT_TRUE(stage.moveAbsoluteUm(t).ok());
  EXPECT_NEAR(peer.axis("1").target, 7.6, 1e-9);  // mm on the wire
  ASSERT_TRUE(waitOnTarget(stage));
  auto pos = stage.positionUm();
  ASSERT_TRUE(pos);
  EXPECT_NEAR((*pos)[0], 7600.0, 1e-3);
  EXPECT_NEAR((*pos)[2], 7500.5, 1e-3);
  auto tgt = stage.targetUm();
  ASSERT_TRUE(tgt);
  EXPECT_NEAR((*tgt)[1], 7400.0, 1e-3);
  // Outside travel: refused by the Stage base before anything is sent.
  std::size_t sent = peer.log().size();
  std::vector<double> far{16000.0, 7400.0, 7500.0};
  EXPECT_EQ(stage.moveAbsoluteUm(far).code(), ErrorCode::OutOfRange);
  EXPECT_EQ(peer.log().size(), sent);
  EXPECT_TRUE(stage.shutdown().ok());
}

TEST(PiStageTest, ReferencesOnActivateOnlyWhenAskedAndNeeded) {
  test::GcsPeer peer;  // as after power-up: not referenced
  DeviceConfig cfg = stageConfig(peer.port());
  cfg["reference_on_activate"] = true;
  PiStage stage("probe");
  ASSERT_TRUE(stage.configure(cfg).ok());
  EXPECT_FALSE(stage.isReferenced());
  ASSERT_TRUE(stage.activate().ok());
  EXPECT_TRUE(stage.isReferenced());
  EXPECT_TRUE(peer.axis("2").referenced);
  auto log = peer.log();
  EXPECT_NE(std::find(log.begin(), log.end(), "FRF 1 2 3"), log.end());
  std::vector<double> t{7600.0, 7400.0, 7500.0};
  EXPECT_TRUE(stage.moveAbsoluteUm(t).ok());  // no error 5 now
  EXPECT_TRUE(stage.shutdown().ok());

  // Already referenced: activation sends no FRF (it would drive the axes to their switches).
  test::GcsPeer referenced;
  referenced.setReferenced(true);
  cfg["port"] = referenced.port();
  PiStage again("probe");
  ASSERT_TRUE(again.configure(cfg).ok());
  ASSERT_TRUE(again.activate().ok());
  log = referenced.log();
  EXPECT_EQ(std::count_if(log.begin(), log.end(),
                          [](const std::string& l) { return l.rfind("FRF ", 0) == 0; }),
            0);
  EXPECT_TRUE(again.shutdown().ok());

  // Not asked (the default): activation leaves an unreferenced controller alone.
  test::GcsPeer fresh;
  PiStage plain("probe");
  ASSERT_TRUE(plain.configure(stageConfig(fresh.port())).ok());
  ASSERT_TRUE(plain.activate().ok());
  EXPECT_FALSE(plain.isReferenced());
  EXPECT_TRUE(plain.shutdown().ok());

  cfg["reference_on_activate"] = "yes";
  PiStage bad("probe");
  Status s = bad.configure(cfg);
  EXPECT_EQ(s.code(), ErrorCode::InvalidArgument);
  // The driver's field table refuses it, naming the key and what it takes.
  EXPECT_NE(s.message().find("reference_on_activate=yes"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("true or false"), std::string::npos) << s.message();
}

TEST(PiStageTest, VelocityModeIsABoundedLookAheadMove) {
  test::GcsPeer peer;
  peer.setReferenced(true);
  PiStage stage("probe");
  ASSERT_TRUE(stage.configure(stageConfig(peer.port())).ok());
  ASSERT_TRUE(stage.activate().ok());
  std::vector<double> v{500.0, -200.0, 0.0};
  ASSERT_TRUE(stage.setVelocityUmS(v).ok());
  // Target = position + v * 0.1 s: if commands stop, the stage stops 50 um further at most.
  auto a = peer.axis("1");
  EXPECT_NEAR(a.target - 7.5, 0.05, 0.002);
  EXPECT_NEAR(a.vel, 0.5, 1e-9);
  EXPECT_NEAR(peer.axis("2").target - 7.5, -0.02, 0.002);
  EXPECT_NEAR(peer.axis("3").target, 7.5, 1e-6);  // zero velocity holds position
  ASSERT_TRUE(waitOnTarget(stage));
  auto pos = stage.positionUm();
  ASSERT_TRUE(pos);
  EXPECT_NEAR((*pos)[0], 7550.0, 2.0);
  std::vector<double> tooFast{1600.0, 0.0, 0.0};
  EXPECT_EQ(stage.setVelocityUmS(tooFast).code(), ErrorCode::OutOfRange);
}

TEST(PiStageTest, StopSendsStopAllAndClearsTheStopError) {
  test::GcsPeer peer;
  peer.setReferenced(true);
  PiStage stage("probe");
  ASSERT_TRUE(stage.configure(stageConfig(peer.port())).ok());
  ASSERT_TRUE(stage.activate().ok());
  std::vector<double> t{14000.0, 7500.0, 7500.0};
  ASSERT_TRUE(stage.moveAbsoluteUm(t).ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  ASSERT_TRUE(stage.stop().ok());
  auto log = peer.log();
  ASSERT_GE(log.size(), 2u);
  EXPECT_EQ(log[log.size() - 2], "#24");
  EXPECT_EQ(log.back(), "ERR?");
  auto a = peer.axis("1");
  EXPECT_LT(a.target, 14.0);  // the target was dropped where the axis stood
  EXPECT_TRUE(waitOnTarget(stage));
  EXPECT_TRUE(stage.halt().ok());
}

TEST(PiStageTest, SilenceAndDisconnectAreDeviceFaults) {
  test::GcsPeer peer;
  peer.setReferenced(true);
  PiStage stage("probe");
  ASSERT_TRUE(stage.configure(stageConfig(peer.port())).ok());
  ASSERT_TRUE(stage.activate().ok());
  peer.setSilent(true);
  auto pos = stage.positionUm();
  ASSERT_FALSE(pos);
  EXPECT_EQ(pos.error().code(), ErrorCode::Timeout);
  EXPECT_EQ(stage.state(), LifecycleState::Unconfigured);  // left Active: the engine must stop
  EXPECT_EQ(stage.faultCount(), 1u);
  // Recovery is a re-configure, once the controller answers again.
  peer.setSilent(false);
  peer.disconnect();
  std::this_thread::sleep_for(std::chrono::milliseconds(60));
  ASSERT_TRUE(stage.configure(stageConfig(peer.port())).ok());
  ASSERT_TRUE(stage.activate().ok());
  EXPECT_TRUE(stage.positionUm().hasValue());
}

}  // namespace
}  // namespace umanip::pigcs
