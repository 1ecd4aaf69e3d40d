// SPDX-License-Identifier: GPL-3.0-or-later
// Every legal and illegal transition of the lifecycle base, failing hooks, faults, idempotent
// shutdown.
#include <tuple>

#include <gtest/gtest.h>

#include "devices/api/Device.h"

namespace umanip {
namespace {

class FakeDevice : public Device {
 public:
  FakeDevice() : Device({"dut", "fake", "test", "v1", "0"}) {}
  int configured = 0, activated = 0, deactivated = 0, cleaned = 0, shut = 0;
  Status failNext;  // returned by the next hook, then cleared

  Status fault(const Status& s) { return reportFault(s); }
  Status needActive() const { return requireActive("move"); }

 protected:
  Status hook(int& counter) {
    ++counter;
    Status s = failNext;
    failNext = {};
    return s;
  }
  Status onConfigure(const DeviceConfig& /*config*/) override { return hook(configured); }
  Status onActivate() override { return hook(activated); }
  Status onDeactivate() override { return hook(deactivated); }
  Status onCleanup() override { return hook(cleaned); }
  Status onShutdown() override { return hook(shut); }
};

using S = LifecycleState;

void bringTo(FakeDevice& d, S target) {
  if (target == S::Unconfigured) {
    return;
  }
  if (target == S::Finalized) {
    ASSERT_TRUE(d.shutdown().ok());
    return;
  }
  ASSERT_TRUE(d.configure({}).ok());
  if (target == S::Active) {
    ASSERT_TRUE(d.activate().ok());
  }
}

enum class Op { Configure, Activate, Deactivate, Cleanup };
Status apply(FakeDevice& d, Op op) {
  switch (op) {
    case Op::Configure:
      return d.configure({});
    case Op::Activate:
      return d.activate();
    case Op::Deactivate:
      return d.deactivate();
    case Op::Cleanup:
      return d.cleanup();
  }
  return {};
}

// (from, op, legal, to-if-legal)
class LifecycleTransitionTest : public ::testing::TestWithParam<std::tuple<S, Op, bool, S>> {};

TEST_P(LifecycleTransitionTest, LegalMovesIllegalRefused) {
  auto [from, op, legal, to] = GetParam();
  FakeDevice d;
  bringTo(d, from);
  ASSERT_EQ(d.state(), from);
  Status s = apply(d, op);
  if (legal) {
    EXPECT_TRUE(s.ok()) << s.toString();
    EXPECT_EQ(d.state(), to);
  } else {
    EXPECT_EQ(s.code(), ErrorCode::InvalidState) << s.toString();
    EXPECT_EQ(d.state(), from);
    EXPECT_NE(s.message().find("fake 'dut'"), std::string::npos) << s.message();
  }
}

INSTANTIATE_TEST_SUITE_P(
    AllPairs, LifecycleTransitionTest,
    ::testing::Values(std::make_tuple(S::Unconfigured, Op::Configure, true, S::Inactive),
                      std::make_tuple(S::Unconfigured, Op::Activate, false, S::Unconfigured),
                      std::make_tuple(S::Unconfigured, Op::Deactivate, false, S::Unconfigured),
                      std::make_tuple(S::Unconfigured, Op::Cleanup, false, S::Unconfigured),
                      std::make_tuple(S::Inactive, Op::Configure, false, S::Inactive),
                      std::make_tuple(S::Inactive, Op::Activate, true, S::Active),
                      std::make_tuple(S::Inactive, Op::Deactivate, false, S::Inactive),
                      std::make_tuple(S::Inactive, Op::Cleanup, true, S::Unconfigured),
                      std::make_tuple(S::Active, Op::Configure, false, S::Active),
                      std::make_tuple(S::Active, Op::Activate, false, S::Active),
                      std::make_tuple(S::Active, Op::Deactivate, true, S::Inactive),
                      std::make_tuple(S::Active, Op::Cleanup, false, S::Active),
                      std::make_tuple(S::Finalized, Op::Configure, false, S::Finalized),
                      std::make_tuple(S::Finalized, Op::Activate, false, S::Finalized),
                      std::make_tuple(S::Finalized, Op::Deactivate, false, S::Finalized),
                      std::make_tuple(S::Finalized, Op::Cleanup, false, S::Finalized)));

TEST(DeviceLifecycleTest, StartsUnconfiguredWithInfo) {
  FakeDevice d;
  EXPECT_EQ(d.state(), S::Unconfigured);
  EXPECT_EQ(d.label(), "dut");
  EXPECT_EQ(d.info().kind, "fake");
  EXPECT_TRUE(d.lastError().ok());
  EXPECT_EQ(d.faultCount(), 0u);
}

TEST(DeviceLifecycleTest, ShutdownIsIdempotentFromEveryState) {
  for (S from : {S::Unconfigured, S::Inactive, S::Active}) {
    FakeDevice d;
    bringTo(d, from);
    EXPECT_TRUE(d.shutdown().ok());
    EXPECT_EQ(d.state(), S::Finalized);
    EXPECT_TRUE(d.shutdown().ok());
    EXPECT_TRUE(d.shutdown().ok());
    EXPECT_EQ(d.shut, 1) << "onShutdown must run once, from " << lifecycleStateName(from);
    EXPECT_EQ(d.deactivated, from == S::Active ? 1 : 0);
  }
}

TEST(DeviceLifecycleTest, FailingConfigureStaysUnconfigured) {
  FakeDevice d;
  d.failNext = Status(ErrorCode::NotConnected, "no cable");
  Status s = d.configure({});
  EXPECT_EQ(s.code(), ErrorCode::NotConnected);
  EXPECT_EQ(s.message(), "fake 'dut': configure: no cable");
  EXPECT_EQ(d.state(), S::Unconfigured);
  EXPECT_TRUE(d.configure({}).ok());  // a retry is allowed
  EXPECT_EQ(d.state(), S::Inactive);
}

TEST(DeviceLifecycleTest, FailingActivateStaysInactive) {
  FakeDevice d;
  bringTo(d, S::Inactive);
  d.failNext = Status(ErrorCode::HardwareFault, "servo off");
  EXPECT_EQ(d.activate().code(), ErrorCode::HardwareFault);
  EXPECT_EQ(d.state(), S::Inactive);
}

TEST(DeviceLifecycleTest, FailingDeactivateStillLeavesActive) {
  FakeDevice d;
  bringTo(d, S::Active);
  d.failNext = Status(ErrorCode::Timeout, "no answer");
  EXPECT_EQ(d.deactivate().code(), ErrorCode::Timeout);
  EXPECT_EQ(d.state(), S::Inactive);
}

TEST(DeviceLifecycleTest, FailingShutdownStillFinalizes) {
  FakeDevice d;
  bringTo(d, S::Inactive);
  d.failNext = Status(ErrorCode::Io, "port busy");
  EXPECT_EQ(d.shutdown().code(), ErrorCode::Io);
  EXPECT_EQ(d.state(), S::Finalized);
  EXPECT_TRUE(d.shutdown().ok());
}

TEST(DeviceLifecycleTest, RequireActiveNamesOperationAndState) {
  FakeDevice d;
  Status s = d.needActive();
  EXPECT_EQ(s.code(), ErrorCode::InvalidState);
  EXPECT_EQ(s.message(), "fake 'dut': move needs state active, is unconfigured");
  bringTo(d, S::Active);
  EXPECT_TRUE(d.needActive().ok());
}

TEST(DeviceLifecycleTest, ReportedFaultLeavesActiveAndIsKept) {
  FakeDevice d;
  bringTo(d, S::Active);
  Status f = d.fault(Status(ErrorCode::HardwareFault, "axis 1 stalled"));
  EXPECT_EQ(f.message(), "fake 'dut': axis 1 stalled");
  EXPECT_EQ(d.state(), S::Unconfigured);
  EXPECT_EQ(d.faultCount(), 1u);
  EXPECT_EQ(d.lastError(), f);
  // Recovery is a re-configure.
  EXPECT_TRUE(d.configure({}).ok());
  EXPECT_TRUE(d.activate().ok());
}

TEST(DeviceLifecycleTest, FaultAfterFinalizeDoesNotResurrect) {
  FakeDevice d;
  bringTo(d, S::Finalized);
  (void)d.fault(Status(ErrorCode::HardwareFault, "late"));
  EXPECT_EQ(d.state(), S::Finalized);
  EXPECT_EQ(d.faultCount(), 1u);
}

TEST(DeviceLifecycleTest, StateNames) {
  EXPECT_EQ(lifecycleStateName(S::Unconfigured), "unconfigured");
  EXPECT_EQ(lifecycleStateName(S::Inactive), "inactive");
  EXPECT_EQ(lifecycleStateName(S::Active), "active");
  EXPECT_EQ(lifecycleStateName(S::Finalized), "finalized");
}

}  // namespace
}  // namespace umanip
