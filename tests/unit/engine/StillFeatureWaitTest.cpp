// SPDX-License-Identifier: GPL-3.0-or-later
// The anchor of PushTask and PatternTask (core/tasks/StationVisit.h, StillFeatureWait): it waits
// for the stage to stand still and for a detection in a frame exposed after that, and hands out
// the raw detection, not the tracked estimate (which was seen stuck 26 px off after the tip had
// been hidden in contact: the 9-sphere grid's seventh push then missed its sphere by 50 um).
#include <map>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "core/tasks/StationVisit.h"
#include "tests/unit/engine/TaskInputs.h"

namespace umanip {
namespace {

struct Bench : TaskInputs {
  double t_s = 0.0;

  /// One tick at t_s: the stage at `pos`, the tip tracked at `tracked`, detected at `raw` (if
  /// any) in a frame exposed at frame_t_s.
  TaskContext tick(const std::vector<double>& pos, PointPx tracked, std::optional<PointPx> raw,
                   double frame_t_s) {
    t_s += 1.0 / 30.0;
    stages.record("probe", fromSeconds(t_s), pos);
    FeatureState f;
    f.name = "probe_tip";
    f.camera = "fine";
    f.valid = true;
    f.position = tracked;
    f.frame_t_s = frame_t_s;
    f.detected = raw.has_value();
    f.measured = raw.value_or(PointPx{});
    perception.features["probe_tip"] = f;
    return context(t_s);
  }
};

TEST(StillFeatureWait, HandsOutTheRawDetectionOnceStill) {
  Bench b;
  StillFeatureWait w("probe", "fine", "probe_tip");
  const PointPx tracked{766.12, 377.65};  // the stuck track of the grid9 run
  const PointPx raw{747.46, 358.88};      // the tip in the image
  // Moving: waits, whatever the detections say.
  for (int i = 0; i < 5; ++i) {
    auto s = w.step(b.tick({100.0 + i, 200.0, 35.0}, tracked, raw, b.t_s), b.t_s);
    EXPECT_EQ(s.state, StillFeatureWait::State::Waiting);
  }
  // Still from now on; a frame exposed before the stop does not count.
  const double stopped = b.t_s;
  auto s = w.step(b.tick({104.0, 200.0, 35.0}, tracked, raw, stopped - 0.02), 0.2);
  EXPECT_EQ(s.state, StillFeatureWait::State::Waiting);
  // Still, but the tip not detected in this frame: waits.
  s = w.step(b.tick({104.0, 200.0, 35.0}, tracked, std::nullopt, b.t_s), 0.3);
  EXPECT_EQ(s.state, StillFeatureWait::State::Waiting);
  s = w.step(b.tick({104.0, 200.0, 35.0}, tracked, raw, b.t_s), 0.4);
  ASSERT_EQ(s.state, StillFeatureWait::State::Ready) << s.message;
  EXPECT_DOUBLE_EQ(s.feature.position.u_px, raw.u_px);
  EXPECT_DOUBLE_EQ(s.feature.position.v_px, raw.v_px);
  ASSERT_EQ(s.stage_um.size(), 3u);
  EXPECT_NEAR(s.stage_um[0], 104.0, 1e-9);
}

TEST(StillFeatureWait, FailsWithTheReasonAfterItsTimeout) {
  Bench b;
  StillFeatureWait w("probe", "fine", "probe_tip", 2.0);
  StillFeatureWait::Step s;
  for (int i = 0; i < 90 && s.state == StillFeatureWait::State::Waiting; ++i) {
    s = w.step(b.tick({100.0 + i, 200.0, 35.0}, {1, 1}, PointPx{1, 1}, b.t_s), b.t_s);
  }
  ASSERT_EQ(s.state, StillFeatureWait::State::Failed);
  EXPECT_GT(b.t_s, 2.0);
  EXPECT_LT(b.t_s, 2.1);
  EXPECT_NE(s.message.find("did not stand still"), std::string::npos) << s.message;
}

}  // namespace
}  // namespace umanip
