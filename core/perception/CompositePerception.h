// SPDX-License-Identifier: GPL-3.0-or-later
// Several perception pipelines as the engine's one Perception: each tick they run in the order
// given, each into its own output, and the outputs are merged (features by name, overlays and
// events in order). A feature name is owned by the first pipeline that publishes it; a later one
// publishing the same name is a bug in the composition (two pipelines configured with one feature
// name): its value is dropped and the conflict is reported as an event once per name. The wall time
// each part takes is kept for diagnostics (it never changes what is perceived).
// Engine thread only (perceive, timing).
#pragma once

#include <memory>
#include <set>
#include <string>
#include <vector>

#include "core/perception/Perception.h"

namespace umanip {

class CompositePerception final : public Perception {
 public:
  struct Part {
    std::string name;  ///< "probe_tip", "spheres": names the part in events and timing
    std::shared_ptr<Perception> pipeline;
  };
  struct PartTiming {
    std::string name;
    double last_s = 0.0;
    double max_s = 0.0;
    double total_s = 0.0;
    std::uint64_t ticks = 0;
  };

  /// Refuses an empty part name, a duplicate one or a null pipeline (InvalidArgument naming it).
  static Expected<std::unique_ptr<CompositePerception>> create(std::vector<Part> parts);

  void perceive(const PerceptionInput& in, PerceptionOutput& out) override;

  const std::vector<PartTiming>& timing() const noexcept { return m_timing; }
  std::size_t size() const noexcept { return m_parts.size(); }

 private:
  explicit CompositePerception(std::vector<Part> parts);

  std::vector<Part> m_parts;
  std::vector<PartTiming> m_timing;
  std::set<std::string> m_reported;  ///< feature names whose conflict was reported
};

}  // namespace umanip
