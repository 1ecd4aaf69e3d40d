// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/perception/Perception.h"

namespace umanip {

void StageHistory::record(const std::string& stage, Timestamp t, std::vector<double> position_um) {
  auto& q = m_entries[stage];
  q.push_back({t, std::move(position_um)});
  while (q.size() > m_capacity) {
    q.pop_front();
  }
}

std::optional<std::vector<double>> StageHistory::latest(const std::string& stage) const {
  auto it = m_entries.find(stage);
  if (it == m_entries.end() || it->second.empty()) {
    return std::nullopt;
  }
  return it->second.back().p;
}

std::optional<std::vector<double>> StageHistory::positionAt(const std::string& stage,
                                                            Timestamp t) const {
  auto it = m_entries.find(stage);
  if (it == m_entries.end() || it->second.empty()) {
    return std::nullopt;
  }
  const auto& q = it->second;
  if (t <= q.front().t) {
    return q.front().p;
  }
  if (t >= q.back().t) {
    return q.back().p;
  }
  for (std::size_t i = 1; i < q.size(); ++i) {
    if (q[i].t >= t) {
      const double a = toSeconds(t - q[i - 1].t) / toSeconds(q[i].t - q[i - 1].t);
      std::vector<double> p = q[i - 1].p;
      for (std::size_t k = 0; k < p.size() && k < q[i].p.size(); ++k) {
        p[k] += a * (q[i].p[k] - p[k]);
      }
      return p;
    }
  }
  return q.back().p;
}

}  // namespace umanip
