// SPDX-License-Identifier: GPL-3.0-or-later
// `micromanip-cli snapshot`: one rendered frame of the default simulated scene as a PNG and, with
// --truth, the ground truth of that frame as JSON (issue 3). The frame is rendered at the state
// the truth describes (after --set t_s of simulated time), so the two agree exactly.
//   micromanip-cli snapshot --camera coarse|fine|side --out FILE.png [--seed N] [--config FILE]
//                           [--set key=value]... [--truth FILE.json]
#include <charconv>
#include <fstream>
#include <optional>
#include <ostream>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "app/cli/Cli.h"
#include "app/experiments/Experiment.h"
#include "app/session/Config.h"
#include "app/session/Params.h"
#include "devices/sim/SimWorld.h"

namespace umanip {

namespace {

std::vector<ParamSpec> snapshotParams() {
  const double inf = std::numeric_limits<double>::infinity();
  return {
      {"zoom", ParamType::Number, 3.0, 0.75, 11.25, {}, "", "zoom of the top microscope"},
      {"focus_um", ParamType::Number, 35.0, -2000, 8000, {}, "um", "world z in focus (top)"},
      {"light", ParamType::Number, 0.8, 0, 1, {}, "", "backlight intensity"},
      {"noise", ParamType::Bool, true, -inf, inf, {}, "", "shot and read noise"},
      {"tools", ParamType::Bool, true, -inf, inf, {}, "", "draw the probe and the gripper"},
      {"t_s", ParamType::Number, 0.0, 0, 600, {}, "s", "simulated time before the snapshot"},
      {"probe_x_um", ParamType::Number, -350.0, -20000, 20000, {}, "um", "probe tip world x"},
      {"probe_y_um", ParamType::Number, -250.0, -20000, 20000, {}, "um", "probe tip world y"},
      {"probe_z_um", ParamType::Number, 100.0, -100, 10000, {}, "um", "probe tip world z"},
      {"sphere_diameter_um", ParamType::Number, 70.0, 8, 70, {}, "um", "microsphere diameter"},
      {"sphere_count", ParamType::Integer, 12, 0, 500, {}, "", "isolated spheres"},
      {"dust_count", ParamType::Integer, 14, 0, 2000, {}, "", "dust specks"},
      {"cluster_count", ParamType::Integer, 2, 0, 50, {}, "", "touching sphere clusters"},
      {"calibration_glass",
       ParamType::Text,
       "none",
       -inf,
       inf,
       {"none", "squares", "circles"},
       "",
       "lithographic calibration pattern on the sample"},
      {"embryo", ParamType::Bool, false, -inf, inf, {}, "", "a zebrafish embryo in the scene"},
  };
}

int usage(std::ostream& err, const std::string& msg) {
  err << "micromanip-cli snapshot: " << msg << '\n';
  return kExitUsage;
}

}  // namespace

int snapshotCommand(const std::vector<std::string>& args, const CliEnvironment& env,
                    std::ostream& out, std::ostream& err) {
  std::string camera, out_png;
  std::optional<std::string> truth_file, config_file;
  std::uint64_t seed = 1;
  double scale = 1.0;
  std::vector<std::string> sets;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if (a == "--camera" || a == "--out" || a == "--seed" || a == "--set" || a == "--truth" ||
        a == "--config" || a == "--scale") {
      if (i + 1 >= args.size()) {
        return usage(err, a + " needs a value");
      }
      const std::string& v = args[++i];
      if (a == "--camera") {
        camera = v;
      } else if (a == "--out") {
        out_png = v;
      } else if (a == "--truth") {
        truth_file = v;
      } else if (a == "--config") {
        config_file = v;
      } else if (a == "--set") {
        sets.push_back(v);
      } else if (a == "--scale") {
        auto res = std::from_chars(v.data(), v.data() + v.size(), scale);
        if (v.empty() || res.ec != std::errc() || res.ptr != v.data() + v.size() ||
            !(scale > 0.05 && scale <= 1.0)) {
          return usage(err, "--scale " + v + ": expected a number in (0.05, 1]");
        }
      } else {
        auto s = parseSeed(v);
        if (!s) {
          return usage(err, s.error().message());
        }
        seed = *s;
      }
    } else if (a == "--help" || a == "-h") {
      out << "usage: micromanip-cli snapshot --camera coarse|fine|side --out FILE.png [--seed N]\n"
             "       [--config FILE] [--set key=value]... [--truth FILE.json] [--scale F]\n"
             "--scale F writes a thumbnail (F in (0.05, 1]); the truth stays in full-size pixels\n"
             "parameters:\n"
          << describeParams(snapshotParams());
      return kExitRan;
    } else {
      return usage(err, "unexpected argument '" + a + "'");
    }
  }
  if (camera != "coarse" && camera != "fine" && camera != "side") {
    return usage(err, "--camera must be coarse, fine or side (got '" + camera + "')");
  }
  if (out_png.empty()) {
    return usage(err, "--out FILE.png is required");
  }
  Expected<nlohmann::json> config = loadCliConfig(config_file, env);
  if (!config) {
    return usage(err, config.error().message());
  }
  Expected<Params> params = parseParams(snapshotParams(), sets);
  if (!params) {
    return usage(err, params.error().message());
  }
  nlohmann::json cfg = *config;
  nlohmann::json& sim = cfg["sim"];
  if (!sim.is_object()) {
    sim = nlohmann::json::object();
  }
  const Params& p = *params;
  auto setIf = [&](const char* name, const char* pointer, const nlohmann::json& value) {
    if (p.wasSet(name)) {
      sim[nlohmann::json::json_pointer(pointer)] = value;  // only what was set: no null slots
    }
  };
  setIf("zoom", "/zoom_focus/zoom", p.number("zoom"));
  setIf("focus_um", "/zoom_focus/focus_um", p.number("focus_um"));
  setIf("light", "/light/intensity", p.number("light"));
  setIf("noise", "/noise", p.flag("noise"));
  setIf("sphere_diameter_um", "/scene/sphere_diameter_um", p.number("sphere_diameter_um"));
  setIf("sphere_count", "/scene/sphere_count", p.integer("sphere_count"));
  setIf("dust_count", "/scene/dust_count", p.integer("dust_count"));
  setIf("cluster_count", "/scene/cluster_count", p.integer("cluster_count"));
  setIf("calibration_glass", "/scene/calibration_glass", p.text("calibration_glass"));
  setIf("embryo", "/scene/embryo/enabled", p.flag("embryo"));

  auto clock = std::make_shared<ManualClock>();
  auto ws = sim::makeSimWorkstation(cfg, seed, clock);
  if (!ws) {
    return usage(err, ws.error().message());
  }
  auto& world = *ws->world;
  world.setToolsVisible(p.flag("tools"));
  if (p.wasSet("probe_x_um") || p.wasSet("probe_y_um") || p.wasSet("probe_z_um")) {
    Eigen::Vector3d tip = world.probeTipUm();
    if (p.wasSet("probe_x_um")) {
      tip.x() = p.number("probe_x_um");
    }
    if (p.wasSet("probe_y_um")) {
      tip.y() = p.number("probe_y_um");
    }
    if (p.wasSet("probe_z_um")) {
      tip.z() = p.number("probe_z_um");
    }
    if (Status s = world.placeProbeTipUm(tip); !s) {
      return usage(err, s.message());
    }
  }
  if (p.number("t_s") > 0) {
    (void)clock->advanceSeconds(p.number("t_s"));
    if (Status s = ws->devices.advanceTo(clock->now()); !s) {
      err << "micromanip-cli snapshot: " << s.toString() << '\n';
      return exitCodeFor(s);
    }
  }
  cv::Mat img = world.renderNow(camera, p.flag("noise"));
  nlohmann::json truth = world.truthJson(camera);
  (void)ws->devices.shutdownAll();
  if (scale != 1.0) {  // a thumbnail (README); the truth stays in full-resolution pixels
    cv::Mat small;
    cv::resize(img, small, cv::Size(), scale, scale, cv::INTER_AREA);
    img = small;
  }
  try {
    if (!cv::imwrite(out_png, img)) {
      return usage(err, "cannot write " + out_png);
    }
  } catch (const cv::Exception& e) {
    return usage(err, "cannot write " + out_png + ": " + e.what());
  }
  if (truth_file) {
    std::ofstream f(*truth_file);
    f << truth.dump(2) << '\n';
    if (!f) {
      return usage(err, "cannot write " + *truth_file);
    }
  }
  out << nlohmann::json{{"camera", camera},   {"out", out_png},
                        {"seed", seed},       {"width", img.cols},
                        {"height", img.rows}, {"spheres_in_image", truth["spheres"].size()}}
             .dump()
      << '\n';
  return kExitRan;
}

}  // namespace umanip
