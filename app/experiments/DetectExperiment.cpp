// SPDX-License-Identifier: GPL-3.0-or-later
// Experiment "detect" (issue 4): core/vision's detectors measured against the simulator's ground
// truth. Over N random simulated scenes on the fine top camera (zoom Z, spheres of D um, noise):
// sphere centres/radii, recall and precision of single spheres (clusters and dust must be
// rejected), the probe tip in the top view, the probe tip in the side view by template matching
// (template cut at the home position), and the sphere tracker on a sequence with the sample stage
// moving at a commanded velocity. Metrics: center_rmse_px, center_max_px, radius_rmse_px, recall,
// precision, tip_rmse_px, tip_max_px, side_tip_rmse_px, track_rmse_px, frames. The sphere matching
// rule (what counts as an isolated sphere) is spelled out at the matching code below. The top-view
// tip is scored against the tip the camera sees (the silhouette's end, SimWorld::probeTipApex);
// ground_truth.tip_vs_lower_edge_rmse_px gives the same detections against the lower face's tip
// (probe_tip.u_px/v_px), which is up to 0.17 px away at 4x. The tip is placed at random, so its
// end sometimes lies on a jaw of the gripper (about 1 frame in 100 at 1x): the end is hidden
// then (the apex on the gripper's image), and the detector must refuse it
// (ground_truth.tip_hidden_refused) or find it within the goal; a tip reported elsewhere counts in
// tip_max_px as any other.
#include <algorithm>
#include <cmath>
#include <numbers>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "app/experiments/ErrorAccum.h"
#include "app/experiments/Experiment.h"
#include "core/vision/Probe.h"
#include "core/vision/Spheres.h"
#include "core/vision/Tracking.h"
#include "devices/api/Checks.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

void registerDetectExperiment(ExperimentRegistry& registry);

namespace {

using sim::SimWorld;

using Accum = ErrorAccum;

nlohmann::json simConfig(const nlohmann::json& config, double zoom, double sphere_um,
                         double noise_dn) {
  nlohmann::json s = config.contains("sim") ? config["sim"] : nlohmann::json::object();
  s["zoom_focus"]["zoom"] = zoom;
  s["zoom_focus"]["focus_um"] = 0.5 * sphere_um;  // the operator focuses on the spheres
  s["scene"]["sphere_diameter_um"] = sphere_um;
  s["scene"]["sphere_count"] = 20;
  s["noise"] = noise_dn > 0.0;
  if (noise_dn > 0.0) {
    s["cameras"]["fine"]["read_noise_dn"] = noise_dn;
    s["cameras"]["side"]["read_noise_dn"] = noise_dn;
  }
  return s;
}

Expected<ExperimentOutcome> runDetect(ExperimentContext& ctx) {
  const int frames = static_cast<int>(ctx.params.integer("frames"));
  const double zoom = ctx.params.number("zoom");
  const double sphere_um = ctx.params.number("sphere_um");
  const double noise_dn = ctx.params.number("noise_dn");
  const nlohmann::json simcfg = simConfig(ctx.config, zoom, sphere_um, noise_dn);
  const std::string cam = "fine";

  Accum centre;
  Accum radius;
  Accum tip;
  Accum tip_vs_edge;
  Accum side_tip;
  Accum track;
  int isolated_truth = 0;
  int isolated_found = 0;
  int detections = 0;
  int true_detections = 0;
  int false_cluster = 0;
  int false_other = 0;
  struct {
    int cluster = 0, border = 0, near_sphere = 0, tool = 0, dust = 0;
  } excluded;
  nlohmann::json missed = nlohmann::json::array();
  int tip_failures = 0;
  int tip_hidden = 0;          // frames whose visible apex lies on the gripper's image
  int tip_hidden_refused = 0;  // of those, refused by the detector (not a failure)
  int side_failures = 0;
  int frames_done = 0;
  nlohmann::json truth_frames = nlohmann::json::array();
  std::mt19937_64 rng(ctx.seed);

  for (int f = 0; f < frames; ++f) {
    auto world_or = SimWorld::create(simcfg, ctx.seed + static_cast<std::uint64_t>(f) * 7919U);
    if (!world_or) {
      return world_or.error().withContext("detect: sim config");
    }
    SimWorld& w = **world_or;
    const sim::CameraTruth ct = w.cameraTruth(cam);
    const double r_exp = 0.5 * sphere_um / ct.um_per_px;

    // ---- spheres -------------------------------------------------------------------------------
    // The probe is parked at the image's right edge so it does not hide spheres.
    // The tip is placed where no sphere lies under or against its end (the accuracy case).
    std::uniform_real_distribution<double> uu(0.2, 0.8);
    const double clear_um = simcfg.value("/probe/taper_um"_json_pointer, 60.0) +
                            simcfg.value("/probe/width_um"_json_pointer, 40.0);
    // Dust is not in the truth, but its image is: the pixels that change when it is removed, in
    // a twin world of the same seed (clearDust cannot be undone). A speck against the tip's end
    // extends the probe's silhouette, and the detector then reports the speck's far end (once in
    // 100 frames at 2x: 28 px): contact is another case, as for the spheres.
    // The gripper's image likewise: the twin's tools drawn with its probe out of the view (far
    // back along the probe's azimuth), against no tools.
    cv::Mat dust_img;
    cv::Mat gripper_img;
    {
      auto twin = SimWorld::create(simcfg, ctx.seed + static_cast<std::uint64_t>(f) * 7919U);
      if (!twin) {
        return twin.error().withContext("detect: sim config");
      }
      const double az =
          simcfg.value("/probe/azimuth_deg"_json_pointer, 200.0) * std::numbers::pi / 180.0;
      const double out_um = std::hypot(ct.width, ct.height) * ct.um_per_px;
      const bool probe_out = static_cast<bool>(
          (*twin)->placeProbeTipUm({out_um * std::cos(az), out_um * std::sin(az), 5.0}));
      const cv::Mat gripper_only = (*twin)->renderNow(cam, false);
      (*twin)->setToolsVisible(false);
      const cv::Mat with_dust = (*twin)->renderNow(cam, false);
      if (probe_out) {
        cv::absdiff(gripper_only, with_dust, gripper_img);
      }
      (*twin)->clearDust();
      cv::absdiff(with_dust, (*twin)->renderNow(cam, false), dust_img);
    }
    const std::vector<sim::SphereTruth> truth_spheres = w.spheres();
    const double clear_px = clear_um / ct.um_per_px;
    for (int tries = 0; tries < 200; ++tries) {
      const double tip_u = uu(rng) * ct.width, tip_v = uu(rng) * ct.height;
      auto tip_world = w.worldAtPixel(cam, tip_u, tip_v, 5.0);
      if (!tip_world) {
        continue;
      }
      bool clear = true;
      for (const auto& s : truth_spheres) {
        clear = clear && std::hypot(s.x_um - tip_world->x(), s.y_um - tip_world->y()) >
                             0.5 * s.diameter_um + clear_um;
      }
      const cv::Rect near_tip =
          cv::Rect(static_cast<int>(tip_u - clear_px), static_cast<int>(tip_v - clear_px),
                   static_cast<int>(2 * clear_px) + 1, static_cast<int>(2 * clear_px) + 1) &
          cv::Rect(0, 0, dust_img.cols, dust_img.rows);
      double dust_max = 0.0;
      cv::minMaxLoc(dust_img(near_tip), nullptr, &dust_max);
      clear = clear && dust_max <= 2.0;
      if (clear || tries == 199) {
        (void)w.placeProbeTipUm(*tip_world);
        break;
      }
    }
    const cv::Mat img = w.renderNow(cam, noise_dn > 0.0);
    const nlohmann::json truth = w.truthJson(cam);
    vision::SphereDetectorParams dp;
    dp.expected_radius_px = r_exp;
    auto det = vision::detectSpheres(img, dp);
    if (!det) {
      return det.error().withContext("detect: frame " + std::to_string(f));
    }
    // What touches what, from noise-free renders of the same scene with and without the tools
    // (and the dust image above): a pixel that changes by more than 2 DN belongs to that object.
    const cv::Mat with_tools = w.renderNow(cam, false);
    (void)w.setToolsVisible(false);
    const cv::Mat no_tools = w.renderNow(cam, false);
    (void)w.setToolsVisible(true);
    cv::Mat tool_mask;
    cv::absdiff(with_tools, no_tools, tool_mask);
    const cv::Mat& dust_mask = dust_img;
    auto touches = [](const cv::Mat& mask, double u, double v, double r) {
      const cv::Rect box =
          cv::Rect(static_cast<int>(std::floor(u - r)), static_cast<int>(std::floor(v - r)),
                   static_cast<int>(2 * r) + 2, static_cast<int>(2 * r) + 2) &
          cv::Rect(0, 0, mask.cols, mask.rows);
      for (int y = box.y; y < box.y + box.height; ++y) {
        for (int x = box.x; x < box.x + box.width; ++x) {
          if (mask.at<std::uint8_t>(y, x) > 2 && std::hypot(x - u, y - v) <= r) {
            return true;
          }
        }
      }
      return false;
    };

    // The matching rule. A truth sphere is SCORED (an "isolated sphere" the detector must find)
    // when it is not in a cluster, its image (disc of 1.15 r, the halo, + 3 px of blur) lies
    // inside the frame, reaches no tool and no dust speck, and its rim is at least 3 px from any
    // other sphere's rim. An
    // isolated sphere that fails one of these is UNSCORED: finding it or not counts neither
    // way. A detection within r_exp / 2 of a scored sphere is a true positive; within r_exp / 2
    // of an unscored isolated sphere it is not counted; any other detection (a cluster half,
    // dust, something on a tool) is a false positive.
    const auto& ts = truth["spheres"];
    enum class Kind { Scored, Unscored, Cluster };
    std::vector<Kind> kinds;
    for (const auto& t : ts) {
      const double tu = t["u_px"];
      const double tv = t["v_px"];
      const double tr = t["radius_px"];
      const double reach = 1.15 * tr + 3.0;
      if (t["in_cluster"].get<bool>()) {
        kinds.push_back(Kind::Cluster);
        ++excluded.cluster;
        continue;
      }
      bool near_sphere = false;
      for (const auto& o : ts) {
        if (o["id"] != t["id"]) {
          const double d = std::hypot(o["u_px"].get<double>() - tu, o["v_px"].get<double>() - tv);
          near_sphere = near_sphere || d < tr + o["radius_px"].get<double>() + 3.0;
        }
      }
      const bool inside =
          tu > reach && tv > reach && tu < ct.width - 1 - reach && tv < ct.height - 1 - reach;
      Kind k = Kind::Unscored;
      if (!inside) {
        ++excluded.border;
      } else if (near_sphere) {
        ++excluded.near_sphere;
      } else if (touches(tool_mask, tu, tv, reach)) {
        ++excluded.tool;
      } else if (touches(dust_mask, tu, tv, reach)) {
        ++excluded.dust;
      } else {
        k = Kind::Scored;
      }
      kinds.push_back(k);
    }
    for (std::size_t j = 0; j < det->spheres.size(); ++j) {
      const auto& s = det->spheres[j];
      double bd = 1e9;
      std::size_t bi = 0;
      for (std::size_t i = 0; i < ts.size(); ++i) {
        const double d =
            std::hypot(s.u_px - ts[i]["u_px"].get<double>(), s.v_px - ts[i]["v_px"].get<double>());
        if (d < bd) {
          bd = d;
          bi = i;
        }
      }
      const bool hit = bd < 0.5 * r_exp;
      if (hit && kinds[bi] == Kind::Unscored) {
        continue;
      }
      ++detections;
      if (hit && kinds[bi] == Kind::Scored) {
        ++true_detections;
      } else if (hit) {
        ++false_cluster;
      } else {
        ++false_other;
      }
    }
    for (std::size_t i = 0; i < ts.size(); ++i) {
      if (kinds[i] != Kind::Scored) {
        continue;
      }
      const auto& t = ts[i];
      ++isolated_truth;
      double bd = 1e9;
      std::size_t bj = 0;
      for (std::size_t j = 0; j < det->spheres.size(); ++j) {
        const double d = std::hypot(det->spheres[j].u_px - t["u_px"].get<double>(),
                                    det->spheres[j].v_px - t["v_px"].get<double>());
        if (d < bd) {
          bd = d;
          bj = j;
        }
      }
      if (bd < 0.5 * r_exp) {
        ++isolated_found;
        centre.add(bd);
        radius.add(std::abs(det->spheres[bj].radius_px - t["radius_px"].get<double>()));
      } else {
        missed.push_back({{"frame", f}, {"id", t["id"]}, {"u_px", t["u_px"]}, {"v_px", t["v_px"]}});
      }
    }

    // ---- probe tip, top view
    // ---------------------------------------------------------------------
    vision::ProbeTopParams pp;
    pp.axis_angle_rad = w.probeAxisImageAngle(cam).value_or(0.0);
    const double width_px = simcfg.value("/probe/width_um"_json_pointer, 40.0) / ct.um_per_px;
    pp.min_width_px = 0.7 * width_px;
    pp.max_width_px = 1.3 * width_px;
    const double tu = truth["probe_tip"]["apex_u_px"];
    const double tv = truth["probe_tip"]["apex_v_px"];
    // The tracker's ROI: around the tip's predicted position (here: truth + up to 10 px error).
    std::uniform_real_distribution<double> jitter(-10.0, 10.0);
    const int half = static_cast<int>(std::max(60.0, 2.5 * width_px));
    const cv::Rect roi = cv::Rect(static_cast<int>(tu + jitter(rng)) - half,
                                  static_cast<int>(tv + jitter(rng)) - half, 2 * half, 2 * half) &
                         cv::Rect(0, 0, img.cols, img.rows);
    auto t_top = vision::detectProbeTipTop(img, pp, roi);
    // The end is hidden when the visible apex lies on the gripper's image (its 2-DN outline
    // reaches a few blur sigmas beyond the half level, where two outlines merge).
    double gripper_px = 1e9;
    if (!gripper_img.empty()) {
      for (int y = roi.y; y < roi.y + roi.height; ++y) {
        for (int x = roi.x; x < roi.x + roi.width; ++x) {
          if (gripper_img.at<std::uint8_t>(y, x) > 2) {
            gripper_px = std::min(gripper_px, std::hypot(x - tu, y - tv));
          }
        }
      }
    }
    const bool hidden = gripper_px <= 1.0;
    tip_hidden += hidden ? 1 : 0;
    nlohmann::json tip_found = nullptr;
    nlohmann::json side_found = nullptr;
    if (t_top) {
      tip_found = {{"u_px", t_top->u_px},
                   {"v_px", t_top->v_px},
                   {"error_px", std::hypot(t_top->u_px - tu, t_top->v_px - tv)}};
      tip.add(std::hypot(t_top->u_px - tu, t_top->v_px - tv));
      tip_vs_edge.add(std::hypot(t_top->u_px - truth["probe_tip"]["u_px"].get<double>(),
                                 t_top->v_px - truth["probe_tip"]["v_px"].get<double>()));
    } else if (hidden) {
      ++tip_hidden_refused;
    } else {
      ++tip_failures;
    }

    // ---- probe tip, side view (template at the home position) -----------------------------------
    // Home: the tip well above the glass (the horizon and the spheres on it are not part of the
    // probe). The template holds the probe's end: a stretch of the probe behind the tip and some
    // background beyond it, so that it is unique along the probe. Home and the moved position keep
    // that patch clear of the spheres' tops (10 um at the lowest move; a sphere inside the patch
    // biased the match by 8 px) and inside the side view's middle half (the fine view at 1x is
    // wider than the side view: a tip at its edge cut the patch and gave 16 px).
    {
      const Eigen::Vector3d top_tip = w.probeTipUm();
      const double side_axis = w.probeAxisImageAngle("side").value_or(0.0);
      const sim::CameraTruth side_ct = w.cameraTruth("side");
      const double below_um = (60.0 * std::abs(std::sin(side_axis)) + 13.0) * side_ct.um_per_px;
      const double home_z = std::max(150.0, sphere_um + below_um + 50.0);
      Eigen::Vector3d home(top_tip.x(), top_tip.y(), home_z);
      {
        auto a = w.projectUnbounded("side", home);
        auto b = w.projectUnbounded("side", home + Eigen::Vector3d(100.0, 0.0, 0.0));
        const double du_dx = a && b ? (b->u_px - a->u_px) / 100.0 : 0.0;
        if (a && std::abs(du_dx) > 1e-9 &&
            (a->u_px < 0.25 * side_ct.width || a->u_px > 0.75 * side_ct.width)) {
          std::uniform_real_distribution<double> uside(0.3, 0.7);
          home.x() += (uside(rng) * side_ct.width - a->u_px) / du_dx;
        }
      }
      const bool placed = static_cast<bool>(w.placeProbeTipUm(home));
      const cv::Mat side_home = w.renderNow("side", noise_dn > 0.0);
      auto hp = w.project("side", w.probeTipUm());
      std::uniform_real_distribution<double> dmove(-80.0, 80.0);
      std::uniform_real_distribution<double> dlift(-40.0, 60.0);
      const Eigen::Vector3d moved = w.probeTipUm() + Eigen::Vector3d(dmove(rng), 0.0, dlift(rng));
      if (placed && hp && w.placeProbeTipUm(moved)) {
        const cv::Mat side_img = w.renderNow("side", noise_dn > 0.0);
        auto mp = w.project("side", w.probeTipUm());
        // Bounding box of the tip + 20 px beyond it and 60 px back along the probe, plus 12 px.
        const double au = std::cos(side_axis);
        const double av = std::sin(side_axis);
        const double u0 = std::min(hp->u_px + 20.0 * au, hp->u_px - 60.0 * au) - 12.0;
        const double u1 = std::max(hp->u_px + 20.0 * au, hp->u_px - 60.0 * au) + 12.0;
        const double v0 = std::min(hp->v_px + 20.0 * av, hp->v_px - 60.0 * av) - 12.0;
        const double v1 = std::max(hp->v_px + 20.0 * av, hp->v_px - 60.0 * av) + 12.0;
        const cv::Rect patch = cv::Rect(static_cast<int>(u0), static_cast<int>(v0),
                                        static_cast<int>(u1 - u0), static_cast<int>(v1 - v0)) &
                               cv::Rect(0, 0, side_home.cols, side_home.rows);
        auto tmpl = vision::makeProbeTemplate(side_home, patch, hp->u_px, hp->v_px);
        auto m = tmpl ? vision::matchProbeTemplate(side_img, *tmpl)
                      : Expected<vision::TemplateMatch>(tmpl.error());
        if (m && mp) {
          side_tip.add(std::hypot(m->tip_u_px - mp->u_px, m->tip_v_px - mp->v_px));
          side_found = {{"u_px", m->tip_u_px},
                        {"v_px", m->tip_v_px},
                        {"truth_u_px", mp->u_px},
                        {"truth_v_px", mp->v_px},
                        {"error_px", std::hypot(m->tip_u_px - mp->u_px, m->tip_v_px - mp->v_px)}};
        } else {
          ++side_failures;
        }
      } else {
        ++side_failures;
      }
    }
    truth_frames.push_back({{"frame", f},
                            {"seed", ctx.seed + static_cast<std::uint64_t>(f) * 7919U},
                            {"spheres", ts.size()},
                            {"probe_tip", truth["probe_tip"]},
                            {"tip_detected", tip_found},
                            {"tip_gripper_px", gripper_px < 1e9 ? nlohmann::json(gripper_px)
                                                                : nlohmann::json(nullptr)},
                            {"tip_hidden", hidden},
                            {"side_tip_detected", side_found},
                            {"M", ct.M}});
    ++frames_done;
    if (ctx.progress) {
      ctx.progress(0.8 * (f + 1) / frames, "frame " + std::to_string(f + 1));
    }
  }

  // ---- tracking on a moving sequence
  // --------------------------------------------------------------
  {
    auto world_or = SimWorld::create(simcfg, ctx.seed + 1000003U);
    if (!world_or) {
      return world_or.error();
    }
    SimWorld& w = **world_or;
    (void)w.setToolsVisible(false);
    const sim::CameraTruth ct = w.cameraTruth(cam);
    vision::SphereDetectorParams dp;
    dp.expected_radius_px = 0.5 * sphere_um / ct.um_per_px;
    vision::TrackerConfig tc;
    tc.motion = vision::ImageMotion::fromScale(1.0 / ct.um_per_px);  // the residual is learnt
    vision::SphereTracker tracker(dp, tc);
    const double dt = 1.0 / 30.0;
    const Eigen::Vector3d v_um_s(150.0, -90.0, 0.0);
    std::vector<double> p0 = w.stageTruthUm("sample");
    const int n_track = std::max(10, frames);
    for (int k = 0; k < n_track; ++k) {
      std::vector<double> p = p0;
      p[0] += v_um_s.x() * dt * k;
      p[1] += v_um_s.y() * dt * k;
      if (!w.placeStageUm("sample", p)) {
        break;
      }
      const cv::Mat img = w.renderNow(cam, noise_dn > 0.0);
      auto tracks = tracker.step(img, dt, k == 0 ? Eigen::Vector3d::Zero() : v_um_s);
      if (!tracks) {
        return tracks.error().withContext("detect: tracking frame " + std::to_string(k));
      }
      if (k < 3) {
        continue;  // let the filter settle
      }
      const nlohmann::json truth = w.truthJson(cam);
      for (const auto& t : *tracks) {
        if (!t.detected) {
          continue;
        }
        double bd = 1e9;
        for (const auto& s : truth["spheres"]) {
          bd = std::min(
              bd, std::hypot(t.u_px - s["u_px"].get<double>(), t.v_px - s["v_px"].get<double>()));
        }
        if (bd < dp.expected_radius_px) {
          track.add(bd);
        }
      }
    }
  }

  ExperimentOutcome out;
  const double recall = isolated_truth > 0 ? double(isolated_found) / isolated_truth : 0.0;
  const double precision = detections > 0 ? double(true_detections) / detections : 0.0;
  out.metrics = {{"center_rmse_px", centre.rmse()}, {"center_max_px", centre.max},
                 {"radius_rmse_px", radius.rmse()}, {"recall", recall},
                 {"precision", precision},          {"tip_rmse_px", tip.rmse()},
                 {"tip_max_px", tip.max},           {"side_tip_rmse_px", side_tip.rmse()},
                 {"track_rmse_px", track.rmse()},   {"frames", frames_done}};
  out.ground_truth = {{"isolated_spheres", isolated_truth},
                      {"detections", detections},
                      {"false_on_cluster", false_cluster},
                      {"false_other", false_other},
                      {"cluster_members", excluded.cluster},
                      {"unscored_border", excluded.border},
                      {"unscored_near_sphere", excluded.near_sphere},
                      {"unscored_touching_tool", excluded.tool},
                      {"unscored_touching_dust", excluded.dust},
                      {"missed", missed},
                      {"tip_failures", tip_failures},
                      {"tip_hidden", tip_hidden},
                      {"tip_hidden_refused", tip_hidden_refused},
                      {"tip_vs_lower_edge_rmse_px", tip_vs_edge.rmse()},
                      {"side_tip_failures", side_failures},
                      {"track_samples", track.n},
                      {"zoom", zoom},
                      {"sphere_um", sphere_um},
                      {"noise_dn", noise_dn},
                      {"frames", truth_frames}};
  out.passed = centre.n > 0 && centre.rmse() <= 0.1 && recall >= 0.99 && precision >= 0.99 &&
               tip.n > 0 && tip.rmse() <= 0.2 && tip_failures == 0;
  return out;
}

/// Refuses up front a sphere the detector cannot see at the zoom: its image radius (from the fine
/// camera's configured pixel and magnification per zoom) below the detector's floor.
Status validateDetect(const Params& p, const nlohmann::json& config) {
  const nlohmann::json fine =
      config.value("/sim/cameras/fine"_json_pointer, nlohmann::json::object());
  const double pixel_um = fine.value("pixel_um", 4.65);
  const double m = fine.value("magnification_per_zoom", 1.2) * p.number("zoom");
  const double r_px = 0.5 * p.number("sphere_um") * m / pixel_um;
  if (Status s = vision::checkSphereRadiusFloor(r_px); !s) {
    return makeError(s.code(), "sphere_um=" + formatNumber(p.number("sphere_um")) + " at zoom=" +
                                   formatNumber(p.number("zoom")) + ": " + s.message());
  }
  return {};
}

}  // namespace

void registerDetectExperiment(ExperimentRegistry& registry) {
  Experiment e;
  e.name = "detect";
  e.summary = "vision vs simulator truth: sphere centres, recall/precision, probe tip, tracking";
  e.params = {
      {"frames", ParamType::Integer, 20, 1, 2000, {}, "", "random scenes (and tracking frames)"},
      {"zoom", ParamType::Number, 2.0, 0.75, 11.25, {}, "", "fine camera zoom (M = 1.2 zoom)"},
      {"sphere_um", ParamType::Number, 40.0, 8.0, 70.0, {}, "um", "sphere diameter"},
      {"noise_dn",
       ParamType::Number,
       1.0,
       0.0,
       20.0,
       {},
       "DN",
       "camera read noise (shot noise on too); 0 turns all noise off"},
  };
  e.validate = validateDetect;
  e.run = runDetect;
  (void)registry.add(std::move(e));
}

}  // namespace umanip
