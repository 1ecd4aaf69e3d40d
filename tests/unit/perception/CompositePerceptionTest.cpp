// SPDX-License-Identifier: GPL-3.0-or-later
// CompositePerception: the parts run in order each tick, their outputs are merged, a feature name
// published twice is reported once and the first publisher keeps it, and a bad composition is
// refused at construction.
#include <memory>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "core/perception/CompositePerception.h"
#include "tests/unit/perception/PerceptionRig.h"

namespace umanip {
namespace {

/// A pipeline that publishes fixed features and logs the order it ran in.
class Fixed final : public Perception {
 public:
  Fixed(std::string tag, std::vector<std::string> features, std::vector<std::string>* order)
      : m_tag(std::move(tag)), m_features(std::move(features)), m_order(order) {}
  void perceive(const PerceptionInput& in, PerceptionOutput& out) override {
    m_order->push_back(m_tag);
    for (const auto& name : m_features) {
      FeatureState f;
      f.name = name;
      f.camera = m_tag;
      f.valid = true;
      f.frame_t_s = toSeconds(in.now);
      out.features[name] = f;
    }
    out.overlays.push_back({Overlay::Shape::Point, m_tag, {{1.0, 2.0}}, 0.0, 1.0, {}, m_tag});
    out.events.emplace_back(m_tag + "_ran", m_tag);
  }

 private:
  std::string m_tag;
  std::vector<std::string> m_features;
  std::vector<std::string>* m_order;
};

TEST(CompositePerception, RunsThePartsInOrderAndMergesTheirOutputs) {
  std::vector<std::string> order;
  auto c = CompositePerception::create(
      {{"a", std::make_shared<Fixed>("a", std::vector<std::string>{"probe_tip"}, &order)},
       {"b",
        std::make_shared<Fixed>("b", std::vector<std::string>{"sphere/1", "sphere/2"}, &order)}});
  ASSERT_TRUE(c) << c.error().toString();
  testing::PerceptionRig rig;
  PerceptionOutput out = rig.idle(**c, 1.5);
  EXPECT_EQ(order, (std::vector<std::string>{"a", "b"}));
  ASSERT_EQ(out.features.size(), 3u);
  EXPECT_EQ(out.features.at("probe_tip").camera, "a");
  EXPECT_EQ(out.features.at("sphere/2").camera, "b");
  EXPECT_DOUBLE_EQ(out.features.at("sphere/1").frame_t_s, 1.5);
  ASSERT_EQ(out.overlays.size(), 2u);
  EXPECT_EQ(out.overlays[0].label, "a");
  EXPECT_EQ(out.overlays[1].label, "b");
  ASSERT_EQ(out.events.size(), 2u);
  EXPECT_EQ(out.events[0].first, "a_ran");
  EXPECT_EQ(out.events[1].first, "b_ran");
  // Timing per part, for diagnostics.
  ASSERT_EQ((*c)->timing().size(), 2u);
  EXPECT_EQ((*c)->timing()[1].name, "b");
  EXPECT_EQ((*c)->timing()[1].ticks, 1u);
  EXPECT_GE((*c)->timing()[1].max_s, (*c)->timing()[1].last_s);
}

// Two parts configured with one feature name: a bug in the composition. The first part keeps the
// name, the conflict is reported once (not at every tick), the other features still merge.
TEST(CompositePerception, AFeatureNameUsedTwiceIsReportedOnce) {
  std::vector<std::string> order;
  auto c = CompositePerception::create(
      {{"first", std::make_shared<Fixed>("first", std::vector<std::string>{"tip"}, &order)},
       {"second",
        std::make_shared<Fixed>("second", std::vector<std::string>{"tip", "other"}, &order)}});
  ASSERT_TRUE(c);
  testing::PerceptionRig rig;
  int conflicts = 0;
  for (int k = 0; k < 5; ++k) {
    PerceptionOutput out = rig.idle(**c, 0.1 * k);
    EXPECT_EQ(out.features.at("tip").camera, "first");
    EXPECT_TRUE(out.features.count("other"));
    for (const auto& [type, msg] : out.events) {
      if (type == "perception_conflict") {
        ++conflicts;
        EXPECT_NE(msg.find("'tip'"), std::string::npos) << msg;
        EXPECT_NE(msg.find("'first'"), std::string::npos) << msg;
        EXPECT_NE(msg.find("'second'"), std::string::npos) << msg;
      }
    }
  }
  EXPECT_EQ(conflicts, 1);
}

TEST(CompositePerception, RefusesABadComposition) {
  std::vector<std::string> order;
  auto p = std::make_shared<Fixed>("p", std::vector<std::string>{}, &order);
  auto dup = CompositePerception::create({{"x", p}, {"x", p}});
  ASSERT_FALSE(dup);
  EXPECT_EQ(dup.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(dup.error().message().find("'x' is used twice"), std::string::npos);
  auto null = CompositePerception::create({{"x", p}, {"y", nullptr}});
  ASSERT_FALSE(null);
  EXPECT_NE(null.error().message().find("'y' has no pipeline"), std::string::npos);
  auto unnamed = CompositePerception::create({{"", p}});
  ASSERT_FALSE(unnamed);
  EXPECT_NE(unnamed.error().message().find("part 0 has no name"), std::string::npos);
}

}  // namespace
}  // namespace umanip
