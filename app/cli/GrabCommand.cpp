// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip-cli grab --camera ID --frames N --out DIR [--config FILE]: N frames from a GenICam
// camera saved with their metadata, and what the stream did meanwhile.
//   ID           a camera role of the config's lab section (its settings are used), or an Aravis
//                device id ("Vendor-Serial", an IP address)
//   --format     png (default) or tiff: both keep Mono16's 16 bits
//   --metadata   json (default: frame-NNNNNN.json beside each image) or csv (one frames.csv)
//   --pixel-format Mono8|Mono16, --exposure-us US, --frame-rate-hz HZ, --interfaces LIST: for a
//                device id (a role takes its config's)
//   --timeout-s  bound on the whole acquisition (default: 10 s + 3 frame periods per frame)
// Prints one JSON object: frames saved (with their files), the measured frame rate (from the
// frames' timestamps), frames dropped (sequence gaps and mailbox replacements), incomplete frames,
// and the GigE Vision resend statistics. Frames are kept in memory until the stream stops, so
// writing files never makes the grab drop frames. Exit 0, 2 bad usage or config, 3 the camera
// failed or fell silent (the message names it).
#include <chrono>
#include <filesystem>
#include <fstream>
#include <ostream>
#include <string>
#include <thread>
#include <vector>

#include <opencv2/imgcodecs.hpp>

#include "app/cli/Cli.h"
#include "app/session/ExitCodes.h"
#include "devices/api/Checks.h"
#ifdef UMANIP_WITH_ARAVIS
#include "devices/aravis/AravisCamera.h"
#endif

namespace umanip {

namespace fs = std::filesystem;

namespace {

int usage(std::ostream& err, const std::string& msg) {
  err << "micromanip-cli grab: " << msg << '\n';
  return kExitUsage;
}

bool parseNumber(const std::string& s, double& v) {
  try {
    std::size_t used = 0;
    v = std::stod(s, &used);
    return used == s.size() && std::isfinite(v);
  } catch (const std::exception&) {
    return false;
  }
}

std::string frameName(std::size_t i) {
  char b[32];
  std::snprintf(b, sizeof b, "frame-%06zu", i);
  return b;
}

}  // namespace

int grabCommand(const std::vector<std::string>& args, const CliEnvironment& env, std::ostream& out,
                std::ostream& err) {
  std::string camera_id, out_dir, format = "png", metadata = "json";
  std::optional<std::string> config_file, pixel_format, interfaces;
  std::optional<double> exposure_us, rate_hz, timeout_s;
  long frames = 0;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if (a == "--help" || a == "-h") {
      out << "usage: micromanip-cli grab --camera ID --frames N --out DIR [--config FILE]\n"
             "       [--format png|tiff] [--metadata json|csv] [--pixel-format Mono8|Mono16]\n"
             "       [--exposure-us US] [--frame-rate-hz HZ] [--interfaces LIST] [--timeout-s S]\n";
      return kExitRan;
    }
    if (i + 1 >= args.size()) {
      return usage(
          err, a.rfind("--", 0) == 0 ? a + " needs a value" : "unexpected argument '" + a + "'");
    }
    const std::string& v = args[++i];
    double x = 0.0;
    if (a == "--camera") {
      camera_id = v;
    } else if (a == "--out") {
      out_dir = v;
    } else if (a == "--config") {
      config_file = v;
    } else if (a == "--format") {
      if (v != "png" && v != "tiff") {
        return usage(err, "--format " + v + ": expected png or tiff");
      }
      format = v;
    } else if (a == "--metadata") {
      if (v != "json" && v != "csv") {
        return usage(err, "--metadata " + v + ": expected json or csv");
      }
      metadata = v;
    } else if (a == "--pixel-format") {
      pixel_format = v;
    } else if (a == "--interfaces") {
      interfaces = v;
    } else if (a == "--frames") {
      if (!parseNumber(v, x) || x < 1 || x > 100000 || x != std::floor(x)) {
        return usage(err, "--frames " + v + ": expected an integer in [1, 100000]");
      }
      frames = static_cast<long>(x);
    } else if (a == "--exposure-us" || a == "--frame-rate-hz" || a == "--timeout-s") {
      if (!parseNumber(v, x) || x <= 0) {
        return usage(err, a + " " + v + ": expected a positive number");
      }
      (a == "--exposure-us" ? exposure_us : a == "--frame-rate-hz" ? rate_hz : timeout_s) = x;
    } else {
      return usage(err, "unexpected argument '" + a + "'");
    }
  }
  if (camera_id.empty() || frames == 0 || out_dir.empty()) {
    return usage(err, "--camera ID, --frames N and --out DIR are required");
  }
  auto config = loadCliConfig(config_file, env);
  if (!config) {
    return usage(err, config.error().message());
  }
#ifndef UMANIP_WITH_ARAVIS
  return usage(err, "this build has no Aravis (GenICam cameras): nothing to grab from");
#else
  // The camera's config: the role's, or one made for a device id.
  nlohmann::json cam_cfg;
  std::string label = camera_id;
  const nlohmann::json* role = nullptr;
  if (auto p = nlohmann::json::json_pointer("/lab/cameras/" + camera_id); config->contains(p)) {
    role = &config->at(p);
  }
  if (role) {
    if (role->value("driver", std::string()) != "aravis") {
      return usage(err, "lab.cameras." + camera_id + " is not an Aravis camera");
    }
    cam_cfg = *role;
    cam_cfg.erase("driver");
    if (pixel_format || exposure_us || rate_hz || interfaces) {
      return usage(err, camera_id +
                            " is a role of the config: its settings come from "
                            "lab.cameras." +
                            camera_id + " (edit them there)");
    }
  } else {
    if (config->contains(nlohmann::json::json_pointer("/sim/cameras/" + camera_id))) {
      return usage(err,
                   camera_id + " is a simulated camera: micromanip-cli snapshot saves its frames");
    }
    // grab does not use the cell size; the driver requires one.
    cam_cfg = {{"device_id", camera_id}, {"pixel_um", 1.0}};
    if (pixel_format) {
      cam_cfg["pixel_format"] = *pixel_format;
    }
    if (exposure_us) {
      cam_cfg["exposure_us"] = *exposure_us;
    }
    if (rate_hz) {
      cam_cfg["frame_rate_hz"] = *rate_hz;
    }
    if (interfaces) {
      nlohmann::json list = nlohmann::json::array();
      std::size_t start = 0;
      while (start <= interfaces->size()) {
        const auto c = interfaces->find(',', start);
        list.push_back(interfaces->substr(start, c == std::string::npos ? c : c - start));
        if (c == std::string::npos) {
          break;
        }
        start = c + 1;
      }
      cam_cfg["interfaces"] = list;
      for (const auto& n : list) {
        if (n == "Fake") {
          cam_cfg["enable_fake_interface"] = true;
        }
      }
    }
  }
  std::error_code ec;
  fs::create_directories(out_dir, ec);
  if (ec || !fs::is_directory(out_dir)) {
    return usage(err, "--out " + out_dir + ": cannot create the folder" +
                          (ec ? " (" + ec.message() + ")" : std::string()));
  }

  auto clock = std::make_shared<SteadyClock>();
  aravis::AravisCamera cam(label, clock);
  auto device_fail = [&](const Status& s) {
    err << "micromanip-cli grab: " << s.toString() << '\n';
    (void)cam.shutdown();
    const int code = exitCodeFor(s);
    return code == kExitUsage ? kExitUsage : kExitDevice;
  };
  if (Status s = cam.configure(cam_cfg); !s) {
    return device_fail(s);
  }
  if (Status s = cam.activate(); !s) {
    return device_fail(s);
  }
  if (Status s = cam.startStream(); !s) {
    return device_fail(s);
  }
  const double period_s = 1.0 / std::max(cam.frameRateHz(), 1e-3);
  const double limit_s = timeout_s.value_or(10.0 + 3.0 * period_s * static_cast<double>(frames));
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(limit_s);
  std::vector<FramePtr> got;
  got.reserve(static_cast<std::size_t>(frames));
  while (static_cast<long>(got.size()) < frames) {
    if (FramePtr f = cam.latestFrame()) {
      got.push_back(std::move(f));
      continue;
    }
    if (!cam.isActive()) {
      return device_fail(cam.lastError().ok()
                             ? makeError(ErrorCode::NotConnected, "camera '" + label + "' stopped")
                             : cam.lastError());
    }
    if (std::chrono::steady_clock::now() > deadline) {
      return device_fail(
          makeError(ErrorCode::Timeout, "camera '" + label + "': " + std::to_string(got.size()) +
                                            " of " + std::to_string(frames) + " frames in " +
                                            formatNumber(limit_s) + " s"));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  const StreamStats stats = cam.streamStats();
  (void)cam.stopStream();
  (void)cam.shutdown();

  // The files: images, then their metadata.
  nlohmann::json files = nlohmann::json::array();
  std::ofstream csv;
  if (metadata == "csv") {
    csv.open(fs::path(out_dir) / "frames.csv");
    csv << "file,sequence,timestamp_s,exposure_us,gain,width,height,format\n";
  }
  for (std::size_t i = 0; i < got.size(); ++i) {
    const Frame& f = *got[i];
    const std::string name = frameName(i + 1) + (format == "png" ? ".png" : ".tiff");
    const fs::path path = fs::path(out_dir) / name;
    bool written = false;
    try {
      written = cv::imwrite(path.string(), f.image);
    } catch (const cv::Exception& e) {
      return usage(err, "cannot write " + path.string() + ": " + e.what());
    }
    if (!written) {
      return usage(err, "cannot write " + path.string());
    }
    nlohmann::json meta = {{"file", name},
                           {"sequence", f.sequence},
                           {"timestamp_s", toSeconds(f.timestamp)},
                           {"exposure_us", f.exposure_us},
                           {"gain", f.gain_db},
                           {"width", f.image.cols},
                           {"height", f.image.rows},
                           {"format", std::string(pixelFormatName(f.format))}};
    if (metadata == "csv") {
      csv << name << ',' << f.sequence << ',' << formatNumber(toSeconds(f.timestamp)) << ','
          << formatNumber(f.exposure_us) << ',' << formatNumber(f.gain_db) << ',' << f.image.cols
          << ',' << f.image.rows << ',' << pixelFormatName(f.format) << '\n';
    } else {
      std::ofstream m(fs::path(out_dir) / (frameName(i + 1) + ".json"));
      m << meta.dump(2) << '\n';
      if (!m) {
        return usage(err, "cannot write the metadata of " + name);
      }
    }
    files.push_back(name);
  }
  if (metadata == "csv" && !csv) {
    return usage(err, "cannot write " + (fs::path(out_dir) / "frames.csv").string());
  }
  double rate = 0.0;
  if (got.size() >= 2) {
    const double span = toSeconds(got.back()->timestamp - got.front()->timestamp);
    rate = span > 0 ? static_cast<double>(got.size() - 1) / span : 0.0;
  }
  const std::uint64_t gaps = got.back()->sequence - got.front()->sequence + 1 - got.size();
  out << nlohmann::json{{"camera", label},
                        {"device_id", cam_cfg.value("device_id", std::string())},
                        {"frames", got.size()},
                        {"out", out_dir},
                        {"files", files},
                        {"metadata", metadata == "csv" ? "frames.csv" : "frame-NNNNNN.json"},
                        {"frame_rate_hz", rate},
                        {"frames_missed_between_first_and_last", gaps},
                        {"dropped", stats.dropped},
                        {"incomplete", stats.failures},
                        {"resend_requests", stats.resend_requests},
                        {"resent_packets", stats.resent_packets},
                        {"missing_packets", stats.missing_packets}}
             .dump(2)
      << '\n';
  return kExitRan;
#endif
}

}  // namespace umanip
