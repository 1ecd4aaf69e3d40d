// SPDX-License-Identifier: GPL-3.0-or-later
#include <algorithm>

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
  // Quadratic (Lagrange) interpolation through the two records around t and the nearer of their
  // outer neighbours: an accelerating or braking stage moves on a parabola between ticks, and a
  // straight line between two ticks 33 ms apart misses it by a * dt^2 / 8 (1.4 um at 10 mm/s^2),
  // which paired frames exposed during a move with the wrong encoder position. Two records only:
  // linear.
  std::size_t i = 1;
  while (i < q.size() && q[i].t < t) {
    ++i;
  }
  std::size_t a = i - 1, b = i, c = i;
  const bool before = i >= 2, after = i + 1 < q.size();
  if (before && (!after || t - q[i - 2].t <= q[i + 1].t - t)) {
    a = i - 2, b = i - 1, c = i;
  } else if (after) {
    a = i - 1, b = i, c = i + 1;
  }
  // Records much closer together than their span (two ticks a few ns apart) make the parabola's
  // weights huge and turn the encoders' noise into millimetres: linear between the two around t.
  if (a != b) {
    const double gap = std::min(toSeconds(q[b].t - q[a].t), toSeconds(q[c].t - q[b].t));
    if (gap < 1e-3 * toSeconds(q[c].t - q[a].t)) {
      a = b = c = i;
    }
  }
  std::vector<double> p = q[i - 1].p;
  if (a == b) {  // two records
    const double f = toSeconds(t - q[i - 1].t) / toSeconds(q[i].t - q[i - 1].t);
    for (std::size_t k = 0; k < p.size() && k < q[i].p.size(); ++k) {
      p[k] += f * (q[i].p[k] - p[k]);
    }
    return p;
  }
  const double x = toSeconds(t - q[a].t), xb = toSeconds(q[b].t - q[a].t),
               xc = toSeconds(q[c].t - q[a].t);
  const double la = (x - xb) * (x - xc) / (xb * xc);
  const double lb = x * (x - xc) / (xb * (xb - xc));
  const double lc = x * (x - xb) / (xc * (xc - xb));
  for (std::size_t k = 0; k < p.size(); ++k) {
    if (k < q[a].p.size() && k < q[b].p.size() && k < q[c].p.size()) {
      p[k] = la * q[a].p[k] + lb * q[b].p[k] + lc * q[c].p[k];
    }
  }
  return p;
}

std::optional<std::vector<double>> slideOffsetNow(const FeatureState& f, const StageHistory& h,
                                                  const std::string& stage) {
  if (f.play_um.empty() || f.play_um.size() != f.slide_offset_um.size()) {
    return std::nullopt;
  }
  auto now = h.latest(stage);
  auto then = h.positionAt(stage, fromSeconds(f.frame_t_s));
  if (!now || !then || now->size() < f.play_um.size() || then->size() < f.play_um.size()) {
    return std::nullopt;
  }
  std::vector<double> off(f.play_um.size());
  for (std::size_t i = 0; i < off.size(); ++i) {
    const double h2 = 0.5 * f.play_um[i];
    off[i] = std::clamp((*then)[i] + f.slide_offset_um[i] - (*now)[i], -h2, h2);
  }
  return off;
}

}  // namespace umanip
