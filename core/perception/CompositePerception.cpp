// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/perception/CompositePerception.h"

#include <chrono>
#include <map>

namespace umanip {

Expected<std::unique_ptr<CompositePerception>> CompositePerception::create(
    std::vector<Part> parts) {
  std::set<std::string> names;
  for (std::size_t i = 0; i < parts.size(); ++i) {
    const Part& p = parts[i];
    if (p.name.empty()) {
      return makeError(ErrorCode::InvalidArgument,
                       "composite perception: part " + std::to_string(i) + " has no name");
    }
    if (!p.pipeline) {
      return makeError(ErrorCode::InvalidArgument,
                       "composite perception: part '" + p.name + "' has no pipeline");
    }
    if (!names.insert(p.name).second) {
      return makeError(ErrorCode::InvalidArgument,
                       "composite perception: part name '" + p.name + "' is used twice");
    }
  }
  return std::unique_ptr<CompositePerception>(new CompositePerception(std::move(parts)));
}

CompositePerception::CompositePerception(std::vector<Part> parts) : m_parts(std::move(parts)) {
  for (const Part& p : m_parts) {
    m_timing.push_back({p.name});
  }
}

void CompositePerception::perceive(const PerceptionInput& in, PerceptionOutput& out) {
  std::map<std::string, const std::string*> owner;  // feature -> the part that published it
  for (const auto& [name, f] : out.features) {
    (void)f;
    owner.emplace(name, nullptr);  // already in `out`: not ours to replace
  }
  for (std::size_t i = 0; i < m_parts.size(); ++i) {
    const Part& p = m_parts[i];
    PerceptionOutput part_out;
    const auto t0 = std::chrono::steady_clock::now();
    p.pipeline->perceive(in, part_out);
    const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    PartTiming& t = m_timing[i];
    t.last_s = dt;
    t.max_s = std::max(t.max_s, dt);
    t.total_s += dt;
    ++t.ticks;
    for (auto& [name, f] : part_out.features) {
      auto [it, fresh] = owner.emplace(name, &p.name);
      if (!fresh) {
        if (m_reported.insert(name).second) {
          out.events.emplace_back("perception_conflict",
                                  "feature '" + name + "' is published by '" +
                                      (it->second ? *it->second : "the caller") + "' and by '" +
                                      p.name +
                                      "'; the second is dropped (configure distinct names)");
        }
        continue;
      }
      out.features.emplace(name, std::move(f));
    }
    out.overlays.insert(out.overlays.end(), std::make_move_iterator(part_out.overlays.begin()),
                        std::make_move_iterator(part_out.overlays.end()));
    out.events.insert(out.events.end(), std::make_move_iterator(part_out.events.begin()),
                      std::make_move_iterator(part_out.events.end()));
  }
}

}  // namespace umanip
