// SPDX-License-Identifier: GPL-3.0-or-later
// The Stage base refuses bad commands before any implementation sees them: never clamps.
#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "devices/api/Stage.h"

namespace umanip {
namespace {

class RecordingStage : public Stage {
 public:
  RecordingStage() : Stage({"probe", "stage", "test", "", ""}) {
    m_axes = {{"x", 0, 15000, 1500, 0.05, false}, {"y", 0, 15000, 1500, 0.05, false}};
  }
  const std::vector<AxisInfo>& axes() const noexcept override { return m_axes; }
  Expected<std::vector<double>> positionUm() const override { return m_target; }
  Expected<std::vector<double>> targetUm() const override { return m_target; }
  Expected<bool> onTarget() const override { return true; }
  bool isReferenced() const noexcept override { return true; }
  int moves = 0, velocities = 0, stops = 0;
  std::vector<double> m_target{100.0, 200.0};

 protected:
  Status onConfigure(const DeviceConfig&) override { return {}; }
  Status onActivate() override { return {}; }
  Status onDeactivate() override { return {}; }
  Status onShutdown() override { return {}; }
  Status doMoveAbsoluteUm(std::span<const double> t) override {
    ++moves;
    m_target.assign(t.begin(), t.end());
    return {};
  }
  Status doSetVelocityUmS(std::span<const double>) override {
    ++velocities;
    return {};
  }
  Status doStop() override {
    ++stops;
    return {};
  }
  Status doHalt() override { return {}; }
  Status doReference() override { return {}; }

 private:
  std::vector<AxisInfo> m_axes;
};

class StageChecksTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(stage.configure({}).ok());
    ASSERT_TRUE(stage.activate().ok());
  }
  RecordingStage stage;
};

TEST_F(StageChecksTest, InRangeMovePassesThrough) {
  std::vector<double> t{1000.0, 15000.0};
  ASSERT_TRUE(stage.moveAbsoluteUm(t).ok());
  EXPECT_EQ(stage.moves, 1);
  EXPECT_EQ(stage.m_target, t);
  EXPECT_EQ(stage.axisIndex("y"), 1);
  EXPECT_EQ(stage.axisIndex("theta"), -1);
}

TEST_F(StageChecksTest, OutOfRangeIsRefusedNotClamped) {
  std::vector<double> t{1000.0, 15000.5};
  Status s = stage.moveAbsoluteUm(t);
  EXPECT_EQ(s.code(), ErrorCode::OutOfRange);
  EXPECT_NE(s.message().find("y_um=15000.5 is outside [0, 15000]"), std::string::npos)
      << s.message();
  EXPECT_EQ(stage.moves, 0);
  EXPECT_EQ(stage.m_target, (std::vector<double>{100.0, 200.0}));
}

TEST_F(StageChecksTest, RelativeMoveBeyondLimitIsRefused) {
  std::vector<double> d{-101.0, 0.0};
  EXPECT_EQ(stage.moveRelativeUm(d).code(), ErrorCode::OutOfRange);
  std::vector<double> ok{-100.0, 10.0};
  ASSERT_TRUE(stage.moveRelativeUm(ok).ok());
  EXPECT_EQ(stage.m_target, (std::vector<double>{0.0, 210.0}));
}

TEST_F(StageChecksTest, SingleAxisMoveKeepsOtherTargets) {
  ASSERT_TRUE(stage.moveAxisAbsoluteUm(1, 500.0).ok());
  EXPECT_EQ(stage.m_target, (std::vector<double>{100.0, 500.0}));
  EXPECT_EQ(stage.moveAxisAbsoluteUm(2, 1.0).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(stage.moveAxisAbsoluteUm(0, -1.0).code(), ErrorCode::OutOfRange);
}

TEST_F(StageChecksTest, WrongSizeAndNanAreInvalid) {
  std::vector<double> one{1.0};
  EXPECT_EQ(stage.moveAbsoluteUm(one).code(), ErrorCode::InvalidArgument);
  std::vector<double> nan{std::nan(""), 1.0};
  EXPECT_EQ(stage.moveAbsoluteUm(nan).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(stage.setVelocityUmS(nan).code(), ErrorCode::InvalidArgument);
  EXPECT_EQ(stage.moves + stage.velocities, 0);
}

TEST_F(StageChecksTest, VelocityAboveMaximumIsRefused) {
  std::vector<double> fast{1500.1, 0.0};
  EXPECT_EQ(stage.setVelocityUmS(fast).code(), ErrorCode::OutOfRange);
  std::vector<double> ok{-1500.0, 1500.0};
  EXPECT_TRUE(stage.setVelocityUmS(ok).ok());
  EXPECT_EQ(stage.velocities, 1);
}

TEST_F(StageChecksTest, CommandsNeedActiveButStopNeverFails) {
  ASSERT_TRUE(stage.deactivate().ok());
  std::vector<double> t{1.0, 1.0};
  EXPECT_EQ(stage.moveAbsoluteUm(t).code(), ErrorCode::InvalidState);
  EXPECT_EQ(stage.setVelocityUmS(t).code(), ErrorCode::InvalidState);
  EXPECT_EQ(stage.reference().code(), ErrorCode::InvalidState);
  EXPECT_TRUE(stage.stop().ok());
  EXPECT_EQ(stage.stops, 0);  // not active: nothing is moving, the device is not bothered
  ASSERT_TRUE(stage.activate().ok());
  EXPECT_TRUE(stage.stop().ok());
  EXPECT_EQ(stage.stops, 1);
}

}  // namespace
}  // namespace umanip
