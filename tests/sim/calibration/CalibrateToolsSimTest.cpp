// SPDX-License-Identifier: GPL-3.0-or-later
// `micromanip-cli run calibrate --set pattern=virtual --set camera=... --set tool=...` (issue 14):
// every camera and tool is calibrated to its own stage frame and recovers the simulator's camera
// (M, the rotation about the optical axis) at several zooms and camera poses; the run folder holds
// correspondences.csv with each point's role. Truth is the simulator's.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <unistd.h>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/sim/CliRun.h"

namespace umanip {
namespace {

struct Case {
  std::string camera, tool;
  double zoom;
  std::string pose;  ///< "" or a sim.cameras.<camera> patch of angles
};

std::string name(const Case& c) {
  return c.camera + "/" + c.tool + " at " + std::to_string(c.zoom) + "x" +
         (c.pose.empty() ? "" : " posed " + c.pose);
}

/// The run's JSON and its folder.
testing::CliRun run(const Case& c, const std::filesystem::path& out) {
  std::vector<std::string> args = {"run",   "calibrate",
                                   "--set", "pattern=virtual",
                                   "--set", "camera=" + c.camera,
                                   "--set", "tool=" + c.tool,
                                   "--set", "zoom=" + std::to_string(c.zoom),
                                   "--set", "frames_per_point=1",
                                   "--out", out.string()};
  if (!c.pose.empty()) {
    const std::filesystem::path cfg = out.string() + "-config.json";
    std::ofstream(cfg)
        << nlohmann::json{{"sim", {{"cameras", {{c.camera, nlohmann::json::parse(c.pose)}}}}}}
               .dump();
    args.push_back("--config");
    args.push_back(cfg.string());
  }
  return testing::runCliCapture(args);
}

void check(const Case& c) {
  const std::filesystem::path out =
      std::filesystem::temp_directory_path() /
      ("umanip-calib-tools-" + std::to_string(::getpid()) + "-" + c.camera + "-" + c.tool + "-" +
       std::to_string(static_cast<int>(c.zoom * 100)) + (c.pose.empty() ? "" : "-posed"));
  std::filesystem::remove_all(out);
  const auto r = run(c, out);
  ASSERT_EQ(r.code, 0) << name(c) << ": " << r.err;
  const auto& m = r.json["metrics"];
  // The tool's feature is located to about 0.05 px (the probe's tip; the gripper's opening and a
  // sphere's centre to a similar fraction of a pixel) over a grid spanning 60 % of the view, i.e.
  // about 600 px: M to 1e-4 per point, 2e-3 with room for the bootstrap-laid grid and the seed.
  EXPECT_LT(std::abs(m["M_error_pct"].get<double>()), 0.2) << name(c);
  EXPECT_LT(std::abs(m["alpha_error_deg"].get<double>()), 0.2) << name(c);
  // The top views' probe truth is its visible apex; the gripper's, a sphere's and the side
  // template's a point of the tool seen with a constant image offset (heldout_centred_rms_px
  // removes it).
  const bool apex = c.tool == "probe" && c.camera != "side";
  EXPECT_LT(m[apex ? "heldout_rms_px" : "heldout_centred_rms_px"].get<double>(), 0.25) << name(c);
  EXPECT_LT(m["heldout_task_rms_px"].get<double>(), 0.25) << name(c);
  EXPECT_LT(m["jacobian_error_pct"].get<double>(), 0.3) << name(c);
  EXPECT_EQ(r.json["ground_truth"]["tool"], c.tool);
  // correspondences.csv: a header, every grid point and held-out point with its role.
  std::ifstream csv(out / "correspondences.csv");
  ASSERT_TRUE(csv) << name(c);
  std::string line;
  std::getline(csv, line);
  EXPECT_EQ(line, "x_um,y_um,z_um,u_px,v_px,role");
  int used = 0, held = 0, outlier = 0, missed = 0;
  while (std::getline(csv, line)) {
    const std::string role = line.substr(line.rfind(',') + 1);
    used += role == "used";
    held += role == "heldout";
    outlier += role == "outlier";
    missed += role == "missed";
  }
  // A grid point whose tip is hidden (on a gripper jaw in the coarse view) is missed, not fitted.
  EXPECT_EQ(used + outlier + missed, 25) << name(c);
  EXPECT_EQ(missed, m["missed"].get<int>()) << name(c);
  EXPECT_LE(outlier + missed, 5) << name(c);  // the outlier rule's fifth of the grid
  EXPECT_EQ(held, 4) << name(c);
  EXPECT_EQ(outlier, m["dropped"].get<int>()) << name(c);
  std::filesystem::remove_all(out);
  std::filesystem::remove(out.string() + "-config.json");
}

#ifdef UMANIP_CALIBRATE_SWEEP
// The sweep (label slow): more zooms and camera poses.
TEST(CalibrateToolsSweep, TheProbeCalibratesTheFineCameraAtSeveralZoomsAndPoses) {
  check({"fine", "probe", 1.0, ""});
  check({"fine", "probe", 6.0, ""});
  check({"fine", "probe", 2.0, R"({"alpha_deg": -7.5, "beta_deg": 1.8, "gamma_deg": 1.1})"});
}

TEST(CalibrateToolsSweep, TheSideCameraAtAnotherPose) {
  check({"side", "probe", 1.0, R"({"alpha_deg": 177.0, "gamma_deg": -88.5})"});
}

TEST(CalibrateToolsSweep, TheGripperAndTheSampleStageAtAnotherZoom) {
  check({"fine", "gripper", 4.0, ""});
  check({"coarse", "sample", 3.0, ""});
}
#else
TEST(CalibrateTools, TheProbeCalibratesTheFineCameraAtAnotherPose) {
  check({"fine", "probe", 3.0, R"({"alpha_deg": -7.5, "beta_deg": 1.8, "gamma_deg": 1.1})"});
}

TEST(CalibrateTools, TheProbeCalibratesTheCoarseCamera) {
  check({"coarse", "probe", 3.0, ""});
}

TEST(CalibrateTools, TheProbeCalibratesTheSideCameraInTheXZPlane) {
  check({"side", "probe", 1.0, ""});
}

TEST(CalibrateTools, TheGripperCalibratesTheFineCamera) {
  check({"fine", "gripper", 2.0, ""});
}

TEST(CalibrateTools, TheSampleStageCalibratesTheFineCameraBySphere) {
  check({"fine", "sample", 2.0, ""});
}

TEST(CalibrateTools, ACombinationThatCannotWorkIsRefusedWithTheReason) {
  for (const auto& [set, words] :
       {std::pair{std::vector<std::string>{"camera=side", "tool=sample"}, "looks along y"},
        std::pair{std::vector<std::string>{"camera=coarse", "tool=gripper"}, "detected in camera"},
        std::pair{std::vector<std::string>{"tool=sample", "layers=2"}, "no z axis"},
        std::pair{std::vector<std::string>{"pattern=circles", "camera=side"}, "edge-on"}}) {
    std::vector<std::string> args = {"run", "calibrate"};
    for (const auto& s : set) {
      args.push_back("--set");
      args.push_back(s);
    }
    const auto r = testing::runCliCapture(args);
    EXPECT_EQ(r.code, 2) << set[0] << " " << set[1] << ": " << r.err;
    EXPECT_NE(r.err.find(words), std::string::npos) << r.err;
  }
}

#endif

}  // namespace
}  // namespace umanip
