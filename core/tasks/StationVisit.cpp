// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/StationVisit.h"

#include <cmath>

#include "devices/api/Checks.h"

namespace umanip {

namespace {

cv::Rect windowAround(const Eigen::Vector2d& c, int half, const cv::Size& size) {
  const cv::Rect r(static_cast<int>(std::lround(c.x())) - half,
                   static_cast<int>(std::lround(c.y())) - half, 2 * half + 1, 2 * half + 1);
  return r & cv::Rect(0, 0, size.width, size.height);
}

}  // namespace

StationVisit::Step StationVisit::step(const TaskContext& ctx, const FeatureLocator& locate) {
  Step s;
  switch (m_phase) {
    case Phase::Approach: {
      if (m_plan.approach_um.empty()) {
        m_phase = Phase::Move;
        return step(ctx, locate);
      }
      if (m_plan.approach_um.size() != m_plan.target_um.size()) {
        s.state = State::Failed;
        s.message = m_plan.what + ": approach_um has " + std::to_string(m_plan.approach_um.size()) +
                    " entries for " + std::to_string(m_plan.target_um.size()) + " axes";
        return s;
      }
      std::vector<double> from = m_plan.target_um;
      for (std::size_t i = 0; i < from.size(); ++i) {
        from[i] -= m_plan.approach_um[i];
      }
      if (!m_approach_sent) {
        if (ctx.check_target) {
          if (Status r = ctx.check_target(m_plan.stage, from); !r) {
            s.state = State::Failed;
            s.message = m_plan.what + " (its approach): " + r.message();
            return s;
          }
        }
        s.commands.push_back({m_plan.stage, StageCommand::Kind::MoveAbsolute, from});
        m_move_started = ctx.now;
        m_approach_sent = true;
        s.message = "approaching " + m_plan.what;
        return s;
      }
      // Once there (the slides pressed towards -approach), on to the target.
      auto pos = ctx.stages.latest(m_plan.stage);
      bool there = pos && pos->size() == from.size();
      for (std::size_t i = 0; there && i < from.size(); ++i) {
        there = std::abs((*pos)[i] - from[i]) <= m_plan.settle_tolerance_um;
      }
      if (!there) {
        if (toSeconds(ctx.now - m_move_started) > m_plan.settle_timeout_s) {
          s.state = State::Failed;
          s.message = "stage '" + m_plan.stage + "' did not reach the approach of " + m_plan.what +
                      " within " + formatNumber(m_plan.settle_timeout_s) + " s";
          return s;
        }
        s.message = "approaching " + m_plan.what;
        return s;
      }
      m_phase = Phase::Move;
      [[fallthrough]];
    }
    case Phase::Move:
      if (ctx.check_target) {
        if (Status r = ctx.check_target(m_plan.stage, m_plan.target_um); !r) {
          s.state = State::Failed;
          s.message = m_plan.what + ": " + r.message();
          return s;
        }
      }
      s.commands.push_back({m_plan.stage, StageCommand::Kind::MoveAbsolute, m_plan.target_um});
      m_move_started = ctx.now;
      m_last_pos.reset();
      m_phase = Phase::Settle;
      s.message = "moving to " + m_plan.what;
      return s;
    case Phase::Settle: {
      auto pos = ctx.stages.latest(m_plan.stage);
      if (!pos || pos->size() != m_plan.target_um.size()) {
        s.message = "waiting for the stage's position";
        return s;
      }
      bool there = true, still = m_last_pos.has_value();
      for (std::size_t i = 0; i < pos->size(); ++i) {
        there = there && std::abs((*pos)[i] - m_plan.target_um[i]) <= m_plan.settle_tolerance_um;
        still =
            still && std::abs((*pos)[i] - (*m_last_pos)[i]) <= 0.25 * m_plan.settle_tolerance_um;
      }
      m_last_pos = pos;
      if (!(there && still)) {
        if (toSeconds(ctx.now - m_move_started) > m_plan.settle_timeout_s) {
          s.state = State::Failed;
          s.message = "stage '" + m_plan.stage + "' did not reach " + m_plan.what + " within " +
                      formatNumber(m_plan.settle_timeout_s) + " s";
          return s;
        }
        s.message = "moving to " + m_plan.what;
        return s;
      }
      if (!m_plan.measure) {
        s.state = State::Done;
        return s;
      }
      m_arrived = ctx.now;
      m_px.clear();
      m_um.clear();
      m_phase = Phase::Measure;
      [[fallthrough]];
    }
    case Phase::Measure: {
      auto it = ctx.frames.find(m_plan.camera);
      const FramePtr frame = it == ctx.frames.end() ? nullptr : it->second;
      // A frame whose exposure began after the stage was seen still at the target, one per sample.
      if (!frame || (m_last_sequence && frame->sequence == *m_last_sequence) ||
          frame->timestamp - fromSeconds(0.5e-6 * frame->exposure_us) < *m_arrived) {
        s.message = "waiting for a frame at " + m_plan.what;
        return s;
      }
      m_last_sequence = frame->sequence;
      Expected<Eigen::Vector2d> found = makeError(ErrorCode::InvalidState, "not searched");
      if (m_plan.predicted_px) {
        const cv::Rect roi =
            windowAround(*m_plan.predicted_px, m_plan.search_half_px, frame->image.size());
        if (!roi.empty()) {
          found = locate(frame->image, roi);
        }
      }
      if (!found) {
        found = locate(frame->image, cv::Rect());
      }
      if (!found) {
        s.state = State::Failed;
        s.message = m_plan.what + ": the feature was not found (" + found.error().message() + ")";
        s.not_found = found.error().code() == ErrorCode::NotSupported;
        return s;
      }
      auto at = ctx.stages.positionAt(m_plan.stage, frame->timestamp);
      m_px.push_back(*found);
      m_um.push_back(at ? *at : m_plan.target_um);
      if (static_cast<int>(m_px.size()) < m_plan.frames) {
        s.message = "measuring " + m_plan.what;
        return s;
      }
      m_image_px = Eigen::Vector2d::Zero();
      m_stage_um.assign(m_um.front().size(), 0.0);
      for (std::size_t k = 0; k < m_px.size(); ++k) {
        m_image_px += m_px[k] / double(m_px.size());
        for (std::size_t i = 0; i < m_stage_um.size() && i < m_um[k].size(); ++i) {
          m_stage_um[i] += m_um[k][i] / double(m_um.size());
        }
      }
      s.state = State::Done;
      s.message = "measured " + m_plan.what;
      return s;
    }
  }
  return s;
}

StillFeatureWait::Step StillFeatureWait::step(const TaskContext& ctx, double elapsed_s) {
  Step s;
  auto pos = ctx.stages.latest(m_stage);
  if (!pos || pos->size() < 3) {
    s.message = "waiting for the position of stage '" + m_stage + "'";
  } else {
    bool still = m_last_pos && m_last_pos->size() == pos->size();
    double moved2 = 0.0;
    for (std::size_t i = 0; still && i < pos->size(); ++i) {
      moved2 += ((*pos)[i] - (*m_last_pos)[i]) * ((*pos)[i] - (*m_last_pos)[i]);
    }
    still = still && std::sqrt(moved2) < m_still_um;
    m_last_pos = *pos;
    if (!still) {
      m_still_since.reset();
    } else if (!m_still_since) {
      m_still_since = ctx.now;
    }
    s.message = "waiting for the probe to stand still";
    auto fit = ctx.perception.features.find(m_feature);
    auto frame = ctx.frames.find(m_camera);
    const double exposure_s =
        frame != ctx.frames.end() && frame->second ? 0.5e-6 * frame->second->exposure_us : 0.0;
    // The raw detection, not the tracked estimate: after the tip was hidden (in contact with a
    // sphere) the track can lag behind and stay there while the probe stands still.
    if (m_still_since && fit != ctx.perception.features.end() && fit->second.detected &&
        fit->second.frame_t_s - exposure_s >= toSeconds(*m_still_since)) {
      auto at = ctx.stages.positionAt(m_stage, fromSeconds(fit->second.frame_t_s));
      if (!at || at->size() < 3) {
        s.state = State::Failed;
        s.message = "no position of stage '" + m_stage + "' at the frame of '" + m_feature + "'";
        return s;
      }
      s.state = State::Ready;
      s.feature = fit->second;
      s.feature.position = fit->second.measured;
      s.stage_um = *at;
      s.message.clear();
      return s;
    }
  }
  if (elapsed_s > m_timeout_s) {
    s.state = State::Failed;
    s.message = "the probe did not stand still, or '" + m_feature + "' was not seen, within " +
                std::to_string(static_cast<int>(std::lround(m_timeout_s))) + " s";
  }
  return s;
}

}  // namespace umanip
