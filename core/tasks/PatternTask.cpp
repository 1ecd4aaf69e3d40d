// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/PatternTask.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <sstream>

#include <Eigen/LU>

#include "core/planning/Geometry.h"

namespace umanip {

namespace {

std::string fmt(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

/// The thesis's rule (3.3.1 step 3): the closest sphere-target pair first, then the closest of
/// what is left, and so on.
plan::Assignment closestFirst(const std::vector<Eigen::Vector2d>& spheres,
                              const std::vector<Eigen::Vector2d>& targets) {
  plan::Assignment a;
  a.sphere_for_target.assign(targets.size(), -1);
  std::vector<bool> used(spheres.size(), false);
  for (std::size_t n = 0; n < targets.size(); ++n) {
    double best = std::numeric_limits<double>::infinity();
    int bs = -1;
    int bt = -1;
    for (std::size_t t = 0; t < targets.size(); ++t) {
      if (a.sphere_for_target[t] >= 0) {
        continue;
      }
      for (std::size_t s = 0; s < spheres.size(); ++s) {
        const double d = (spheres[s] - targets[t]).norm();
        if (!used[s] && d < best) {
          best = d;
          bs = static_cast<int>(s);
          bt = static_cast<int>(t);
        }
      }
    }
    a.sphere_for_target[static_cast<std::size_t>(bt)] = bs;
    used[static_cast<std::size_t>(bs)] = true;
    a.total_travel_um += best;
  }
  return a;
}

}  // namespace

Expected<PatternMethod> parsePatternMethod(const std::string& name) {
  if (name == "ours") {
    return PatternMethod::Ours;
  }
  if (name == "thesis") {
    return PatternMethod::Thesis;
  }
  return makeError(ErrorCode::InvalidArgument,
                   "pattern: planner='" + name + "' is not one of ours, thesis");
}

Expected<std::shared_ptr<PatternTask>> PatternTask::create(PatternTaskConfig config) {
  if (config.targets_px.empty()) {
    return makeError(ErrorCode::InvalidArgument, "pattern task: no targets");
  }
  for (std::size_t i = 0; i < config.targets_px.size(); ++i) {
    const PointPx& t = config.targets_px[i];
    if (!std::isfinite(t.u_px) || !std::isfinite(t.v_px)) {
      return makeError(ErrorCode::InvalidArgument,
                       "pattern task: target " + std::to_string(i) + " is not finite");
    }
  }
  const std::pair<const char*, double> positive[] = {
      {"sphere_diameter_um", config.sphere_diameter_um},
      {"tolerance_um", config.tolerance_um},
      {"hold_tolerance_um", config.hold_tolerance_um},
      {"match_radius_um", config.match_radius_um},
      {"travel_v_um_s", config.travel_v_um_s},
      {"timeout_s", config.timeout_s}};
  for (const auto& [name, v] : positive) {
    if (!std::isfinite(v) || v <= 0.0) {
      return makeError(ErrorCode::InvalidArgument, std::string("pattern task: ") + name + "=" +
                                                       fmt(v) + " must be finite and > 0");
    }
  }
  if (config.hold_tolerance_um < config.tolerance_um) {
    return makeError(ErrorCode::InvalidArgument,
                     "pattern task: hold_tolerance_um=" + fmt(config.hold_tolerance_um) +
                         " must be >= tolerance_um=" + fmt(config.tolerance_um));
  }
  if (!std::isfinite(config.tolerance_px) || config.tolerance_px < 0.0) {
    return makeError(ErrorCode::InvalidArgument,
                     "pattern task: tolerance_px=" + fmt(config.tolerance_px) +
                         " must be finite and >= 0 (0: off)");
  }
  if (config.max_repushes < 0 || !std::isfinite(config.lift_um) || config.lift_um < 0.0) {
    return makeError(ErrorCode::InvalidArgument,
                     "pattern task: max_repushes and lift_um must be >= 0");
  }
  // The push settings are checked now (on a dummy sphere and target), not at the first push.
  PushTaskConfig probe = config.push;
  probe.sphere_diameter_um = config.sphere_diameter_um;
  probe.tolerance_um = config.tolerance_um;
  probe.sphere_px = {0.0, 0.0};
  probe.target_px = {1.0, 0.0};
  if (auto p = PushTask::create(probe); !p) {
    return p.error().withContext("pattern task");
  }
  config.push.planner.sphere_radius_um = config.sphere_diameter_um / 2.0;
  if (config.method == PatternMethod::Thesis) {
    // The thesis's method whole: closest sphere first, round obstacles by its rectangle.
    config.push.planner.order = plan::PushOrder::ClosestFirst;
    config.push.planner.detour = plan::Detour::ThesisRectangle;
  }
  return std::shared_ptr<PatternTask>(new PatternTask(std::move(config)));
}

Eigen::Vector2d PatternTask::toStage(const PointPx& p) const {
  return m_view->toStage(p);
}

PointPx PatternTask::toImage(const Eigen::Vector2d& xy_um) const {
  return m_view->toImage(xy_um);
}

bool PatternTask::underProbe(const Eigen::Vector2d& xy_um,
                             const Eigen::Vector2d& probe_xy_um) const {
  // The tip and the body behind it along the probe's axis (its whole length in view): within a
  // diameter and a half of that line the sphere may be under it.
  const double near = 1.5 * m_config.sphere_diameter_um;
  if ((xy_um - probe_xy_um).norm() <= near) {
    return true;
  }
  if (!m_config.push.planner.probe_axis) {
    return false;
  }
  const Eigen::Vector2d back = probe_xy_um - 1e5 * *m_config.push.planner.probe_axis;
  return plan::pointSegmentDistance(xy_um, probe_xy_um, back) <= near;
}

Expected<std::vector<PlannedTarget>> PatternTask::start(const TaskContext& ctx) {
  auto view = ImageStageMap::fromContext(ctx, m_config.camera, m_config.stage, "pattern task");
  if (!view) {
    return view.error();
  }
  m_view = *view;
  auto fit = ctx.perception.features.find(m_config.feature);
  if (fit == ctx.perception.features.end() || !fit->second.valid) {
    return makeError(ErrorCode::InvalidArgument,
                     "pattern task: feature '" + m_config.feature + "' is not tracked");
  }
  if (!ctx.stages.latest(m_config.stage) || ctx.stages.latest(m_config.stage)->size() < 3) {
    return makeError(ErrorCode::InvalidArgument,
                     "pattern task: no x-y-z position for stage '" + m_config.stage + "'");
  }
  if (auto st = ctx.force_stop_uN.find(m_config.force_sensor);
      st != ctx.force_stop_uN.end() && m_config.push.force_limit_uN >= st->second) {
    return makeError(ErrorCode::InvalidArgument,
                     "pattern task: force_limit_uN=" + fmt(m_config.push.force_limit_uN) +
                         " is not below the supervisor's stop threshold (" + fmt(st->second) +
                         " uN)");
  }
  m_start = ctx.now;
  m_phase = Phase::Anchor;
  m_pushes_per_target.assign(m_config.targets_px.size(), 0);
  if (m_config.height_from_side) {
    ContactHeightConfig hc = m_config.height;
    hc.stage = m_config.stage;
    hc.sphere_diameter_um = m_config.sphere_diameter_um;
    if (Status s = checkContactHeightConfig(hc); !s) {
      return makeError(ErrorCode::InvalidArgument, "pattern task: " + s.message());
    }
    // The tip comes straight down: no sphere the top view sees may lie under it.
    auto fr = ctx.frames.find(m_config.camera);
    if (fr != ctx.frames.end() && fr->second) {
      if (auto found = detectSpheresIn(fr->second->image)) {
        const Eigen::Vector2d tip(fit->second.position.u_px, fit->second.position.v_px);
        const Eigen::Matrix2d um_per_px = m_view->xyBlock().inverse();
        for (const vision::Sphere& sp : found->spheres) {
          // Where the side view must look for each sphere, and at what depth (its tilt).
          hc.spheres_xy_um.push_back(um_per_px * (Eigen::Vector2d(sp.u_px, sp.v_px) - tip));
          const double d_um = (Eigen::Vector2d(sp.u_px, sp.v_px) - tip).norm() / m_view->pxPerUm();
          if (d_um < 0.5 * m_config.sphere_diameter_um + m_config.push.planner.probe_radius_um) {
            return makeError(ErrorCode::InvalidArgument,
                             "pattern task: a sphere lies under the probe tip (" +
                                 fmt(std::round(d_um)) +
                                 " um from it in the top view): move the probe clear of the "
                                 "spheres before the z movement brings it down");
          }
        }
      }
    }
    m_height.emplace(hc);
    m_phase = Phase::Height;
  } else if (m_config.explore) {
    m_phase = Phase::Explore;
  }
  return std::vector<PlannedTarget>{};
}

double PatternTask::radiusPx() const {
  return 0.5 * m_config.sphere_diameter_um * m_view->pxPerUm();
}

Expected<vision::SphereDetections> PatternTask::detectSpheresIn(
    const cv::Mat& image, std::optional<double> px_per_um) const {
  vision::SphereDetectorParams dp = m_config.detector;
  dp.expected_radius_px = px_per_um ? 0.5 * m_config.sphere_diameter_um * *px_per_um : radiusPx();
  return vision::detectSpheres(image, dp);
}

Status PatternTask::measure(const TaskContext& ctx, const Eigen::Vector2d& probe_xy_um) {
  auto it = ctx.frames.find(m_config.camera);
  if (it == ctx.frames.end() || !it->second) {
    return makeError(ErrorCode::InvalidArgument,
                     "pattern task: no frame from '" + m_config.camera + "'");
  }
  auto all = detectSpheresIn(it->second->image);
  if (!all) {
    return all.error().withContext("pattern task: detecting spheres");
  }
  std::vector<Eigen::Vector2d> seen;
  for (const vision::Sphere& s : all->spheres) {
    seen.push_back(toStage({s.u_px, s.v_px}));
  }
  // Each mapped sphere takes the nearest detection within match_radius_um, nearest pairs first.
  std::vector<bool> used(seen.size(), false);
  std::vector<bool> matched(m_map.size(), false);
  for (;;) {
    double best = m_config.match_radius_um;
    int bm = -1;
    int bd = -1;
    for (std::size_t m = 0; m < m_map.size(); ++m) {
      for (std::size_t d = 0; d < seen.size(); ++d) {
        const double dist = (m_map[m].xy_um - seen[d]).norm();
        if (!matched[m] && !used[d] && dist <= best) {
          best = dist;
          bm = static_cast<int>(m);
          bd = static_cast<int>(d);
        }
      }
    }
    if (bm < 0) {
      break;
    }
    matched[static_cast<std::size_t>(bm)] = used[static_cast<std::size_t>(bd)] = true;
    m_map[static_cast<std::size_t>(bm)] = {seen[static_cast<std::size_t>(bd)], true, 0};
  }
  // A sphere not seen keeps its last position once (the probe may hide it); twice, it is gone
  // (pushed away by more than match_radius_um: it comes back as a new detection).
  std::vector<MapSphere> next;
  for (std::size_t m = 0; m < m_map.size(); ++m) {
    MapSphere s = m_map[m];
    if (!matched[m]) {
      s.seen = false;
      if (!underProbe(s.xy_um, probe_xy_um)) {
        ++s.unseen;
      }
    }
    if (s.unseen < 2) {
      next.push_back(s);
    }
  }
  for (std::size_t d = 0; d < seen.size(); ++d) {
    if (!used[d]) {
      next.push_back({seen[d], true, 0});
    }
  }
  m_map = std::move(next);
  return {};
}

std::vector<int> PatternTask::holders() const {
  std::vector<int> out(m_targets_um.size(), -1);
  std::vector<bool> taken(m_map.size(), false);
  for (std::size_t t = 0; t < m_targets_um.size(); ++t) {
    double best = m_config.hold_tolerance_um;
    for (std::size_t m = 0; m < m_map.size(); ++m) {
      const double d = (m_map[m].xy_um - m_targets_um[t]).norm();
      if (!taken[m] && d <= best) {
        best = d;
        out[t] = static_cast<int>(m);
      }
    }
    if (out[t] >= 0) {
      taken[static_cast<std::size_t>(out[t])] = true;
    }
  }
  return out;
}

Status PatternTask::planNext(const TaskContext& ctx, const Eigen::Vector3d& p, TaskStep& out) {
  const std::vector<int> held = holders();
  std::vector<bool> holding(m_map.size(), false);
  std::vector<std::size_t> open;
  for (std::size_t t = 0; t < held.size(); ++t) {
    if (held[t] >= 0) {
      holding[static_cast<std::size_t>(held[t])] = true;
    } else {
      open.push_back(t);
    }
  }
  if (open.empty()) {
    // Home: round the spheres back to where the probe started, then up.
    m_phase = Phase::Home;
    std::vector<Eigen::Vector2d> xy;
    for (const MapSphere& s : m_map) {
      xy.push_back(s.xy_um);
    }
    if (m_config.go_home) {
      auto path = plan::planProbePath(m_config.push.planner, xy, p.head<2>(), m_home_xy_um);
      if (path) {
        for (std::size_t i = 1; i < path->points_um.size(); ++i) {
          m_way.push_back({path->points_um[i].x(), path->points_um[i].y(), m_z_push_um});
        }
        m_probe_travel_um += path->length_um;
      } else {
        out.events.push_back({"pattern_home_blocked", path.error().message(), {}});
      }
    }
    const Eigen::Vector2d last =
        m_way.empty() ? Eigen::Vector2d(p.head<2>()) : Eigen::Vector2d(m_way.back().head<2>());
    m_way.push_back({last.x(), last.y(), m_z_push_um + m_config.lift_um});
    for (const Eigen::Vector3d& w : m_way) {
      if (ctx.check_target) {
        if (Status s = ctx.check_target(m_config.stage, {w.x(), w.y(), w.z()}); !s) {
          return s.withContext("pattern task: the way home");
        }
      }
    }
    return {};
  }
  for (std::size_t t : open) {
    if (m_pushes_per_target[t] > m_config.max_repushes) {
      return makeError(ErrorCode::Internal,
                       "target " + std::to_string(t) + " is still not held after " +
                           std::to_string(m_pushes_per_target[t]) +
                           " pushes (max_repushes=" + std::to_string(m_config.max_repushes) + ")");
    }
  }
  std::vector<int> free_idx;
  std::vector<Eigen::Vector2d> free_xy;
  for (std::size_t m = 0; m < m_map.size(); ++m) {
    if (!holding[m]) {
      free_idx.push_back(static_cast<int>(m));
      free_xy.push_back(m_map[m].xy_um);
    }
  }
  if (free_idx.size() < open.size()) {
    return makeError(ErrorCode::InvalidArgument,
                     std::to_string(open.size()) + " target(s) to fill but only " +
                         std::to_string(free_idx.size()) + " free sphere(s) in view (" +
                         std::to_string(m_map.size()) + " spheres, " +
                         std::to_string(m_map.size() - free_idx.size()) + " already placed)");
  }
  std::vector<Eigen::Vector2d> open_xy;
  for (std::size_t t : open) {
    open_xy.push_back(m_targets_um[t]);
  }
  plan::Assignment local;
  if (m_config.method == PatternMethod::Ours) {
    auto a = plan::assignSpheresToTargets(free_xy, open_xy, m_config.sphere_diameter_um);
    if (!a) {
      return a.error().withContext("assigning spheres");
    }
    local = *a;
  } else {
    local = closestFirst(free_xy, open_xy);
  }
  plan::Assignment global;
  for (int s : local.sphere_for_target) {
    global.sphere_for_target.push_back(free_idx[static_cast<std::size_t>(s)]);
  }
  std::vector<Eigen::Vector2d> all_xy;
  for (const MapSphere& s : m_map) {
    all_xy.push_back(s.xy_um);
  }
  auto order = plan::planPattern(m_config.push.planner, all_xy, open_xy, global, p.head<2>());
  if (!order) {
    return order.error().withContext("planning the pattern");
  }
  if (order->steps.empty()) {
    return makeError(ErrorCode::Internal, "the pattern planner returned no push");
  }
  const plan::PatternStep& first = order->steps.front();
  m_push_target = static_cast<int>(open[static_cast<std::size_t>(first.target)]);
  m_push_sphere = first.push.sphere;
  m_planned_path_um = first.push.sphere_path.points_um;

  PushTaskConfig c = m_config.push;
  c.camera = m_config.camera;
  c.stage = m_config.stage;
  c.feature = m_config.feature;
  c.force_sensor = m_config.force_sensor;
  c.sphere_px = toImage(m_map[static_cast<std::size_t>(m_push_sphere)].xy_um);
  c.sphere_known = true;  // hidden by the probe at the push's start: where the map has it
  for (const MapSphere& ms : m_map) {
    c.known_spheres_px.push_back(toImage(ms.xy_um));
  }
  // The target's image point now (the zoom may have changed since the operator clicked it).
  c.target_px = toImage(m_targets_um[static_cast<std::size_t>(m_push_target)]);
  c.sphere_diameter_um = m_config.sphere_diameter_um;
  c.tolerance_um = m_config.tolerance_um;
  c.push_z_um = m_z_push_um;
  c.lift_um = 0.0;  // the next push starts from here; the probe is lifted at home
  auto task = PushTask::create(c);
  if (!task) {
    return task.error();
  }
  m_push = *task;
  m_push_started = false;
  ++m_pushes_per_target[static_cast<std::size_t>(m_push_target)];
  m_phase = Phase::Push;
  out.events.push_back(
      {"pattern_push",
       "sphere " + std::to_string(m_push_sphere) + " to target " + std::to_string(m_push_target),
       {{"target", m_push_target},
        {"attempt", m_pushes_per_target[static_cast<std::size_t>(m_push_target)]},
        {"legs", first.push.legs.size()},
        {"sphere_path_um", first.push.sphere_path.length_um}}});
  return {};
}

void PatternTask::drawOverlays(TaskStep& out) const {
  const double r_px = radiusPx();
  const std::vector<int> held = holders();
  for (std::size_t t = 0; t < m_config.targets_px.size(); ++t) {
    const bool ok = held[t] >= 0;
    out.overlays.push_back(
        {Overlay::Shape::Circle,
         m_config.camera,
         {m_targets_um.size() == m_config.targets_px.size() ? toImage(m_targets_um[t])
                                                            : m_config.targets_px[t]},
         r_px,
         1.5,
         ok ? Rgba{60, 220, 60, 255} : Rgba{255, 140, 0, 255},
         "pattern target " + std::to_string(t + 1)});
  }
  if (!m_outside_coarse_px.empty()) {
    const double r =
        0.5 * m_config.sphere_diameter_um / std::sqrt(std::abs(m_coarse_um_per_px.determinant()));
    for (const PointPx& q : m_outside_coarse_px) {
      out.overlays.push_back({Overlay::Shape::Circle,
                              m_config.coarse_camera,
                              {q},
                              r + 2.0,
                              1.0,
                              Rgba{200, 80, 255, 255},
                              "sphere outside the fine view"});
    }
  }
  if (m_phase == Phase::Push && m_planned_path_um.size() >= 2) {
    Overlay path{Overlay::Shape::Polyline, m_config.camera, {}, 0.0, 1.0,
                 {0, 200, 255, 255},       "pattern path"};
    for (const Eigen::Vector2d& q : m_planned_path_um) {
      path.points.push_back(toImage(q));
    }
    out.overlays.push_back(std::move(path));
  }
}

void PatternTask::beginExplore(const TaskContext& ctx, const Eigen::Vector3d& p, TaskStep& out) {
  m_explored = true;
  m_phase = Phase::Anchor;
  const auto skip = [&](const std::string& why) {
    out.events.push_back({"pattern_explore_skipped", "explore skipped: " + why, {}});
  };
  if (!m_config.push.planner.probe_axis || m_config.push.planner.probe_axis->norm() < 1e-9) {
    skip("the probe's axis is not known, so neither is its way out of the view");
    return;
  }
  auto f = ctx.perception.features.find(m_config.feature);
  auto fr = ctx.frames.find(m_config.camera);
  if (f == ctx.perception.features.end() || !f->second.valid || fr == ctx.frames.end() ||
      !fr->second) {
    skip("the tip is not tracked in camera '" + m_config.camera + "'");
    return;
  }
  // Back along the axis (holder <- tip) until the tip is a sphere's diameter and 10 px out.
  const Eigen::Vector2d a = m_config.push.planner.probe_axis->normalized();
  const Eigen::Vector2d back_px = -(m_view->xyBlock() * a);  // image px per um drawn back
  const Eigen::Vector2d tip(f->second.position.u_px, f->second.position.v_px);
  const Eigen::Vector2d size(fr->second->image.cols, fr->second->image.rows);
  const double margin = m_config.sphere_diameter_um * m_view->pxPerUm() + 10.0;
  double t_exit = std::numeric_limits<double>::infinity();
  for (int k = 0; k < 2; ++k) {
    if (back_px(k) > 1e-9) {
      t_exit = std::min(t_exit, (size(k) - 1.0 + margin - tip(k)) / back_px(k));
    } else if (back_px(k) < -1e-9) {
      t_exit = std::min(t_exit, (tip(k) + margin) / -back_px(k));
    }
  }
  if (!std::isfinite(t_exit) || t_exit <= 0.0) {
    skip("the probe's axis does not lead out of the view");
    return;
  }
  // Over the spheres' tops: from the z movement's height, else from a tip as low as the glass.
  const double lift = m_config.sphere_diameter_um -
                      (m_height_result ? m_height_result->height_um : 0.0) +
                      m_config.explore_clear_um;
  const Eigen::Vector3d up = p + Eigen::Vector3d(0.0, 0.0, lift);
  const Eigen::Vector3d away = up - t_exit * Eigen::Vector3d(a.x(), a.y(), 0.0);
  for (const Eigen::Vector3d& w : {up, away}) {
    if (ctx.check_target) {
      if (Status st = ctx.check_target(m_config.stage, {w.x(), w.y(), w.z()}); !st) {
        skip("the way out of the view leaves the soft limits: " + st.message());
        return;
      }
    }
  }
  m_way = {up, away};
  m_way_back = {up, p};
  m_explore_step = ExploreStep::Out;
  m_phase = Phase::Explore;
  out.events.push_back({"pattern_explore",
                        "the probe out of the view: " + fmt(std::round(t_exit)) +
                            " um back along its axis, " + fmt(std::round(lift)) + " um up",
                        {{"back_um", t_exit}, {"lift_um", lift}}});
}

void PatternTask::measureCoarse(const TaskContext& ctx, TaskStep& out) {
  if (m_config.coarse_camera.empty()) {
    return;
  }
  const auto skip = [&](const std::string& why) {
    out.events.push_back(
        {"pattern_coarse_skipped", "the coarse view is not in the map: " + why, {}});
  };
  auto fr = ctx.frames.find(m_config.coarse_camera);
  if (fr == ctx.frames.end() || !fr->second) {
    skip("no frame from camera '" + m_config.coarse_camera + "'");
    return;
  }
  auto view = ImageStageMap::fromContext(ctx, m_config.coarse_camera, m_config.stage, "pattern");
  if (!view) {
    skip(view.error().message());
    return;
  }
  auto found = detectSpheresIn(fr->second->image, view->pxPerUm());
  if (!found) {
    skip(found.error().message());
    return;
  }
  m_coarse_um_per_px = view->xyBlock().inverse();
  for (const vision::Sphere& sp : found->spheres) {
    m_coarse_px.push_back({sp.u_px, sp.v_px});
  }
  out.events.push_back({"pattern_coarse",
                        std::to_string(m_coarse_px.size()) + " spheres in the coarse view",
                        {{"spheres", m_coarse_px.size()}}});
}

void PatternTask::registerCoarse(const TaskContext& ctx, TaskStep& out) {
  if (m_coarse_px.empty() || m_map.empty()) {
    return;
  }
  // The coarse spheres in stage um up to a translation t, found by votes: every pair (mapped,
  // coarse) proposes one; the one that most pairs agree with, refined by their mean. Agreement
  // within two coarse pixels (the coarse view's centres are good to a fraction of one).
  std::vector<Eigen::Vector2d> c;
  for (const PointPx& q : m_coarse_px) {
    c.push_back(m_coarse_um_per_px * Eigen::Vector2d(q.u_px, q.v_px));
  }
  const double tol = std::max(5.0, 2.0 * std::sqrt(std::abs(m_coarse_um_per_px.determinant())));
  // The map's spheres in cells of tol: a match is looked up in the 3 x 3 cells round a point.
  const auto cellOf = [tol](const Eigen::Vector2d& p) {
    return std::pair<long, long>{static_cast<long>(std::floor(p.x() / tol)),
                                 static_cast<long>(std::floor(p.y() / tol))};
  };
  std::map<std::pair<long, long>, std::vector<int>> cells;
  for (std::size_t i = 0; i < m_map.size(); ++i) {
    cells[cellOf(m_map[i].xy_um)].push_back(static_cast<int>(i));
  }
  const auto matchesOf = [&](const Eigen::Vector2d& t, std::vector<int>* pair_of) {
    int n = 0;
    for (std::size_t j = 0; j < c.size(); ++j) {
      const Eigen::Vector2d p = c[j] + t;
      const auto [cx, cy] = cellOf(p);
      int best = -1;
      double bd = tol;
      for (long dx = -1; dx <= 1; ++dx) {
        for (long dy = -1; dy <= 1; ++dy) {
          auto it = cells.find({cx + dx, cy + dy});
          if (it == cells.end()) {
            continue;
          }
          for (int i : it->second) {
            const double d = (m_map[static_cast<std::size_t>(i)].xy_um - p).norm();
            if (d <= bd) {
              bd = d;
              best = i;
            }
          }
        }
      }
      if (pair_of) {
        (*pair_of)[j] = best;
      }
      n += best >= 0 ? 1 : 0;
    }
    return n;
  };
  // Proposals from at most 20 of the map's spheres (spread over it) against every coarse one:
  // 20 n^2 cell lookups for n coarse spheres, a few milliseconds at 500.
  int best_n = 0;
  Eigen::Vector2d best_t = Eigen::Vector2d::Zero();
  const std::size_t stride = std::max<std::size_t>(1, (m_map.size() + 19) / 20);
  for (std::size_t i = 0; i < m_map.size(); i += stride) {
    for (const Eigen::Vector2d& cj : c) {
      const Eigen::Vector2d t = m_map[i].xy_um - cj;
      if (const int k = matchesOf(t, nullptr); k > best_n) {
        best_n = k;
        best_t = t;
      }
    }
  }
  // Two pairs fix a translation only by chance among scattered spheres: three, or all of a
  // smaller map.
  if (best_n < std::min<int>(3, static_cast<int>(m_map.size()))) {
    out.events.push_back({"pattern_coarse_skipped",
                          "the coarse view's spheres do not register on the map (" +
                              std::to_string(best_n) + " agree)",
                          {}});
    return;
  }
  std::vector<int> pair_of(c.size(), -1);
  matchesOf(best_t, &pair_of);
  Eigen::Vector2d sum = Eigen::Vector2d::Zero();
  for (std::size_t j = 0; j < c.size(); ++j) {
    if (pair_of[j] >= 0) {
      sum += m_map[static_cast<std::size_t>(pair_of[j])].xy_um - c[j];
    }
  }
  const Eigen::Vector2d t = sum / best_n;
  m_coarse_matched = best_n;
  // Outside: not on the map and its centre outside the camera's image.
  auto fr = ctx.frames.find(m_config.camera);
  if (fr == ctx.frames.end() || !fr->second) {
    return;
  }
  const double w = fr->second->image.cols, h = fr->second->image.rows;
  for (std::size_t j = 0; j < c.size(); ++j) {
    const Eigen::Vector2d xy = c[j] + t;
    const PointPx q = toImage(xy);
    const bool in_view = q.u_px >= 0.0 && q.v_px >= 0.0 && q.u_px <= w - 1 && q.v_px <= h - 1;
    if (pair_of[j] < 0 && !in_view) {
      m_outside_um.push_back(xy);
      m_outside_coarse_px.push_back(m_coarse_px[j]);
    }
  }
  out.events.push_back({"pattern_global_map",
                        std::to_string(m_outside_um.size()) +
                            " spheres outside the view (the coarse view, registered on " +
                            std::to_string(best_n) + " of the map's)",
                        {{"outside", m_outside_um.size()}, {"matched", best_n}}});
}

bool PatternTask::followWay(const TaskContext& ctx, const Eigen::Vector3d& p, double v_max,
                            TaskStep& out) {
  while (!m_way.empty() && (m_way.front() - p).norm() <= m_config.push.waypoint_tolerance_um) {
    m_way.pop_front();
  }
  if (m_way.empty()) {
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, {0.0, 0.0, 0.0}});
    return true;
  }
  const Eigen::Vector3d d = m_way.front() - p;
  // As a push's waypoints: the cruise speed until the stage can still brake, then the gain.
  const double dist = d.norm();
  const double v = std::min({v_max, std::sqrt(2.0 * m_config.push.brake_um_s2 * dist),
                             m_config.push.gain_per_s * dist}) *
                   ctx.velocity_scale;
  const Eigen::Vector3d vel = d / dist * v;
  out.commands.push_back(
      {m_config.stage, StageCommand::Kind::Velocity, {vel.x(), vel.y(), vel.z()}});
  return false;
}

void PatternTask::accumulateTime(const TaskContext& ctx) {
  if (m_phase == Phase::Height) {
    m_height_s += ctx.period_s;
  } else if (m_phase == Phase::Explore) {
    m_explore_s += ctx.period_s;
  } else if (m_phase == Phase::Home) {
    m_time.lift_s += ctx.period_s;
  } else if (m_phase != Phase::Push) {
    m_own_measure_s += ctx.period_s;
  }
}

TaskStep PatternTask::step(const TaskContext& ctx) {
  TaskStep out;
  const std::vector<double> zero(3, 0.0);
  const auto stop = [&](TaskPhase phase, std::string msg) {
    out.phase = phase;
    out.message = std::move(msg);
    m_status = out.message;
    out.commands.clear();
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    return out;
  };
  const double t = toSeconds(ctx.now - m_start);
  if (t > m_config.timeout_s) {
    return stop(TaskPhase::Failed, "pattern not made within " + fmt(m_config.timeout_s) + " s");
  }
  if (auto f = ctx.forces.find(m_config.force_sensor); f != ctx.forces.end()) {
    for (const ForceSample& s : f->second) {
      m_max_force_uN = std::max(m_max_force_uN, std::abs(s.force_uN));
    }
  }
  if (m_max_force_uN > m_config.push.force_limit_uN) {
    return stop(TaskPhase::Failed, "force " + fmt(m_max_force_uN) + " uN above force_limit_uN=" +
                                       fmt(m_config.push.force_limit_uN));
  }
  auto pos = ctx.stages.latest(m_config.stage);
  if (!pos || pos->size() < 3) {
    out.message = "waiting for the stage's position";
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    return out;
  }
  const Eigen::Vector3d p((*pos)[0], (*pos)[1], (*pos)[2]);
  accumulateTime(ctx);
  const std::size_t n = m_config.targets_px.size();
  // The engine's Jacobian now (a zoom change): the map, the targets and the plan stay in stage um;
  // the image is read again through the new mapping once the zoom is still and it is in.
  if (m_phase == Phase::Height) {
    ContactHeightSeek::Step h = m_height->step(ctx);
    out.commands = std::move(h.commands);
    out.overlays = std::move(h.overlays);
    out.telemetry = std::move(h.telemetry);
    out.message = h.message;
    if (h.state == ContactHeightSeek::State::Failed) {
      out.phase = TaskPhase::Failed;
      m_status = out.message;
      return out;
    }
    if (h.state == ContactHeightSeek::State::Done) {
      m_height_result = m_height->result();
      out.events.push_back({"pattern_height", h.message, m_height_result->json()});
      m_phase = m_config.explore ? Phase::Explore : Phase::Anchor;
    }
    return out;
  }
  if (m_phase == Phase::Explore) {
    if (!m_explored) {
      beginExplore(ctx, p, out);
      if (m_phase != Phase::Explore) {
        out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
        return out;
      }
    }
    double v_max = m_config.explore_v_um_s;
    if (auto lim = ctx.velocity_limits_um_s.find(m_config.stage);
        lim != ctx.velocity_limits_um_s.end()) {
      for (std::size_t k = 0; k < std::min<std::size_t>(3, lim->second.size()); ++k) {
        v_max = std::min(v_max, lim->second[k]);
      }
    }
    if (m_explore_step == ExploreStep::Out) {
      out.message = "exploring: the probe out of the view";
      if (followWay(ctx, p, v_max, out)) {
        m_explore_step = ExploreStep::Measure;
        m_measure_after = ctx.now + fromSeconds(3.0 * ctx.period_s);
      }
      return out;
    }
    if (m_explore_step == ExploreStep::Measure) {
      out.message = "exploring: measuring the whole view";
      out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
      auto it = ctx.frames.find(m_config.camera);
      if (it != ctx.frames.end() && it->second && it->second->timestamp >= m_measure_after) {
        auto all = detectSpheresIn(it->second->image);
        if (!all) {
          return stop(TaskPhase::Failed, "exploring: detecting spheres: " + all.error().message());
        }
        for (const vision::Sphere& sp : all->spheres) {
          m_explored_px.push_back({sp.u_px, sp.v_px});
        }
        measureCoarse(ctx, out);
        out.events.push_back(
            {"pattern_explored",
             std::to_string(m_explored_px.size()) + " spheres in the view with the probe out of it",
             {{"spheres", m_explored_px.size()}}});
        m_way.assign(m_way_back.begin(), m_way_back.end());
        m_explore_step = ExploreStep::Back;
      }
      return out;
    }
    out.message = "exploring: the probe back";
    if (followWay(ctx, p, v_max, out)) {
      m_phase = Phase::Anchor;
    }
    return out;
  }
  if (m_phase != Phase::Anchor && m_view->follow(ctx)) {
    if (m_workspace_from_view) {
      m_config.push.planner.workspace_um = m_view->viewBox(radiusPx() + 2.0);
    }
    m_measure_after = std::max(m_measure_after, ctx.now);
  }
  if (m_phase != Phase::Anchor && m_phase != Phase::Push && m_phase != Phase::Home &&
      !m_view->current(ctx)) {
    out.message = "pattern: " + m_view->staleReason(ctx);
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    return out;
  }
  if (m_phase == Phase::Anchor && ctx.optics && ctx.optics->zoom_moving) {
    out.message = "waiting for the zoom to stop";
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    return out;
  }
  if (m_phase == Phase::Anchor) {
    // Its timeout counts from when the anchor began (after the z movement and the exploration).
    if (!m_anchor_t0_s) {
      m_anchor_t0_s = t;
    }
    const StillFeatureWait::Step w = m_still.step(ctx, t - *m_anchor_t0_s);
    out.message = w.message;
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    if (w.state == StillFeatureWait::State::Failed) {
      return stop(TaskPhase::Failed, w.message);
    }
    if (w.state != StillFeatureWait::State::Ready) {
      return out;
    }
    m_z_push_um = p.z();
    m_view->anchor(ctx, {w.feature.position.u_px, w.feature.position.v_px},
                   {w.stage_um[0], w.stage_um[1], w.stage_um[2]}, m_z_push_um);
    m_home_xy_um = {w.stage_um[0], w.stage_um[1]};
    m_workspace_from_view = !m_config.push.planner.workspace_um;
    if (m_workspace_from_view) {
      // The spheres' centres and the probe's points stay in view, each sphere whole.
      m_config.push.planner.workspace_um = m_view->viewBox(radiusPx() + 2.0);
    }
    if (m_config.tolerance_px > 0.0) {
      m_config.tolerance_um =
          std::min(m_config.tolerance_um, m_config.tolerance_px / m_view->pxPerUm());
    }
    for (const PointPx& q : m_config.targets_px) {
      m_targets_um.push_back(toStage(q));
    }
    // Targets that two spheres cannot both fill are refused before anything moves.
    for (std::size_t i = 0; i < n; ++i) {
      for (std::size_t j = i + 1; j < n; ++j) {
        const double d = (m_targets_um[i] - m_targets_um[j]).norm();
        if (d < m_config.sphere_diameter_um) {
          return stop(TaskPhase::Failed, "targets " + std::to_string(i + 1) + " and " +
                                             std::to_string(j + 1) + " are " + fmt(d) +
                                             " um apart, less than a sphere diameter (" +
                                             fmt(m_config.sphere_diameter_um) + " um)");
        }
      }
    }
    // The exploration's spheres first: those the probe hides now keep their place.
    for (const PointPx& q : m_explored_px) {
      m_map.push_back({toStage(q), false, 0});
    }
    if (Status s = measure(ctx, p.head<2>()); !s) {
      return stop(TaskPhase::Failed, s.message());
    }
    registerCoarse(ctx, out);
    if (m_map.size() < n) {
      std::string more;
      if (!m_outside_um.empty()) {
        more = "; the coarse view sees " + std::to_string(m_outside_um.size()) +
               " more outside it: bring them into the view with the sample stage";
      }
      return stop(TaskPhase::Failed, "too few spheres: the pattern needs " + std::to_string(n) +
                                         ", " + std::to_string(m_map.size()) +
                                         " free sphere(s) are in view" + more);
    }
    out.events.push_back(
        {"pattern_map",
         std::to_string(m_map.size()) + " spheres in view for " + std::to_string(n) + " targets",
         {{"spheres", m_map.size()}, {"targets", n}}});
    m_phase = Phase::Plan;
    out.message = "mapped " + std::to_string(m_map.size()) + " spheres";
    drawOverlays(out);
    return out;
  }
  std::size_t held_n = 0;
  for (int h : holders()) {
    held_n += h >= 0 ? 1 : 0;
  }
  out.progress = static_cast<double>(held_n) / static_cast<double>(n);
  out.telemetry["placed"] = static_cast<double>(held_n);
  out.telemetry["target"] = m_phase == Phase::Push ? m_push_target : -1.0;
  if (m_phase == Phase::Plan) {
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    if (Status s = planNext(ctx, p, out); !s) {
      return stop(TaskPhase::Failed, s.message() + " (" + std::to_string(held_n) + " of " +
                                         std::to_string(n) + " placed, left in place)");
    }
    out.message = m_phase == Phase::Home ? "pattern made: going home"
                                         : "sphere " + std::to_string(m_push_sphere) +
                                               " to target " + std::to_string(m_push_target + 1);
    drawOverlays(out);
    return out;
  }
  if (m_phase == Phase::Push) {
    if (!m_push_started) {
      auto r = m_push->start(ctx);
      if (!r) {
        return stop(TaskPhase::Failed,
                    "target " + std::to_string(m_push_target + 1) + ": " + r.error().message());
      }
      m_push_started = true;
      out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
      out.message = "pushing sphere " + std::to_string(m_push_sphere) + " to target " +
                    std::to_string(m_push_target + 1);
      drawOverlays(out);
      return out;
    }
    TaskStep s = m_push->step(ctx);
    out.commands = std::move(s.commands);
    out.telemetry.insert(s.telemetry.begin(), s.telemetry.end());
    out.events = std::move(s.events);
    for (Overlay& o : s.overlays) {
      out.overlays.push_back(std::move(o));
    }
    out.message = "target " + std::to_string(m_push_target + 1) + " of " + std::to_string(n) +
                  ": " + s.message;
    out.progress = (static_cast<double>(held_n) + s.progress) / static_cast<double>(n);
    if (s.phase != TaskPhase::Running) {
      const PushTask::TimeSplit& ts = m_push->timeSplit();
      m_time.approach_s += ts.approach_s;
      m_time.push_s += ts.push_s;
      m_time.measure_s += ts.measure_s;
      m_pushes += m_push->pushes();
      m_line_corrections += m_push->lineCorrections();
      m_probe_travel_um += m_push->probeTravelUm();
      m_max_force_uN = std::max(m_max_force_uN, m_push->maxForceUN());
    }
    if (s.phase == TaskPhase::Failed || s.phase == TaskPhase::Cancelled) {
      return stop(TaskPhase::Failed, "target " + std::to_string(m_push_target + 1) + ": " +
                                         s.message + " (" + std::to_string(held_n) + " of " +
                                         std::to_string(n) + " placed, left in place)");
    }
    if (s.phase == TaskPhase::Succeeded) {
      m_map[static_cast<std::size_t>(m_push_sphere)].xy_um = toStage(m_push->spherePx());
      m_push.reset();
      m_phase = Phase::Verify;
      // The probe has stood still since the push's own measurement: the next frame will do.
      m_measure_after = ctx.now;
      out.commands.clear();
      out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    }
    drawOverlays(out);
    return out;
  }
  if (m_phase == Phase::Verify) {
    out.commands.push_back({m_config.stage, StageCommand::Kind::Velocity, zero});
    out.message = "measuring the pattern";
    auto it = ctx.frames.find(m_config.camera);
    if (it != ctx.frames.end() && it->second && it->second->timestamp >= m_measure_after) {
      if (Status s = measure(ctx, p.head<2>()); !s) {
        return stop(TaskPhase::Failed, s.message());
      }
      m_phase = Phase::Plan;
    }
    drawOverlays(out);
    return out;
  }
  if (m_phase == Phase::Home) {
    drawOverlays(out);
    out.message = "pattern made: going home";
    if (followWay(ctx, p, m_config.travel_v_um_s, out)) {
      m_phase = Phase::Done;
      out.progress = 1.0;
      return stop(TaskPhase::Succeeded, "pattern of " + std::to_string(n) + " made with " +
                                            std::to_string(m_pushes) + " pushes");
    }
    return out;
  }
  return stop(TaskPhase::Succeeded, m_status);
}

nlohmann::json PatternTask::result() const {
  nlohmann::json targets = nlohmann::json::array();
  const std::vector<int> held = m_targets_um.empty() ? std::vector<int>{} : holders();
  for (std::size_t t = 0; t < m_targets_um.size(); ++t) {
    nlohmann::json j = {{"target_um", {m_targets_um[t].x(), m_targets_um[t].y()}},
                        {"pushes", m_pushes_per_target.empty() ? 0 : m_pushes_per_target[t]},
                        {"held", held[t] >= 0}};
    if (held[t] >= 0) {
      j["measured_error_um"] =
          (m_map[static_cast<std::size_t>(held[t])].xy_um - m_targets_um[t]).norm();
    }
    targets.push_back(std::move(j));
  }
  int repushes = 0;
  for (int k : m_pushes_per_target) {
    repushes += std::max(0, k - 1);
  }
  nlohmann::json r = {{"targets", targets},
                      {"spheres_mapped", m_map.size()},
                      {"pushes", m_pushes},
                      {"repushes", repushes},
                      {"line_corrections", m_line_corrections},
                      {"max_force_uN", m_max_force_uN},
                      {"probe_travel_um", m_probe_travel_um},
                      {"time_approach_s", m_time.approach_s},
                      {"time_push_s", m_time.push_s},
                      {"time_measure_s", m_time.measure_s + m_own_measure_s},
                      {"time_home_s", m_time.lift_s},
                      {"time_height_s", m_height_s},
                      {"time_explore_s", m_explore_s},
                      {"tolerance_um", m_config.tolerance_um},
                      {"spheres_outside_view", m_outside_um.size()},
                      {"coarse_matched", m_coarse_matched},
                      {"status", m_status}};
  if (m_height_result) {
    r["height"] = m_height_result->json();
  }
  return r;
}

}  // namespace umanip
