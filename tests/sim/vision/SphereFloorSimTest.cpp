// SPDX-License-Identifier: GPL-3.0-or-later
// Small spheres (issue 17) on the default simulated plant (its optics on): above the detector's
// floor they are found, below it the detector and the detect experiment refuse up front with the
// reason instead of returning a fraction of them.
#include <cmath>
#include <string>

#include <gtest/gtest.h>

#include "core/vision/Spheres.h"
#include "devices/sim/SimWorld.h"
#include "tests/sim/CliRun.h"

namespace umanip {
namespace {

nlohmann::json plant(double zoom, double sphere_um) {
  return {{"zoom_focus", {{"zoom", zoom}, {"focus_um", 0.5 * sphere_um}}},
          {"scene", {{"sphere_diameter_um", sphere_um}, {"sphere_count", 20}}}};
}

struct Recall {
  int scored = 0, found = 0, detections = 0, on_sphere = 0;
};

/// Isolated spheres (not in a cluster, halo + 3 px inside the frame, rims 3 px apart) found within
/// half a radius; detections on any sphere.
Recall recallAt(double zoom, double sphere_um, int frames) {
  Recall out;
  for (int f = 0; f < frames; ++f) {
    auto w = sim::SimWorld::create(plant(zoom, sphere_um), 500 + static_cast<std::uint64_t>(f));
    EXPECT_TRUE(w) << w.error().toString();
    if (!w) {
      return out;
    }
    (*w)->setToolsVisible(false);
    const cv::Mat img = (*w)->renderNow("fine", true);
    const auto ct = (*w)->cameraTruth("fine");
    vision::SphereDetectorParams p;
    p.expected_radius_px = 0.5 * sphere_um / ct.um_per_px;
    auto det = vision::detectSpheres(img, p);
    EXPECT_TRUE(det) << det.error().toString();
    if (!det) {
      return out;
    }
    const nlohmann::json ts = (*w)->truthJson("fine")["spheres"];
    for (const auto& d : det->spheres) {
      ++out.detections;
      for (const auto& t : ts) {
        if (std::hypot(d.u_px - t["u_px"].get<double>(), d.v_px - t["v_px"].get<double>()) <
            0.5 * t["radius_px"].get<double>()) {
          ++out.on_sphere;
          break;
        }
      }
    }
    for (const auto& t : ts) {
      const double u = t["u_px"], v = t["v_px"], r = t["radius_px"];
      const double reach = 1.15 * r + 3.0;
      bool scored = !t["in_cluster"].get<bool>() && u > reach && v > reach &&
                    u < ct.width - 1 - reach && v < ct.height - 1 - reach;
      for (const auto& o : ts) {
        const double d = std::hypot(o["u_px"].get<double>() - u, o["v_px"].get<double>() - v);
        scored = scored && !(d > 0.0 && d < r + o["radius_px"].get<double>() + 3.0);
      }
      if (!scored) {
        continue;
      }
      ++out.scored;
      for (const auto& d : det->spheres) {
        if (std::hypot(d.u_px - u, d.v_px - v) < 0.5 * r) {
          ++out.found;
          break;
        }
      }
    }
  }
  return out;
}

TEST(SphereFloorSim, SmallSpheresAboveTheFloorAreFoundOnTheDefaultPlant) {
  // 25 um at 0.75x: 2.4 px, just above the floor; 16 um at 2x: 4.1 px, where the lens-effect test
  // used to reject most of them as dust (recall 0.01). Measured: 1.00 and 0.99 over 6 frames.
  struct Case {
    double zoom, sphere_um;
  };
  for (const Case c : {Case{0.75, 25.0}, Case{2.0, 16.0}}) {
    const Recall r = recallAt(c.zoom, c.sphere_um, 6);
    ASSERT_GT(r.scored, 60) << "zoom " << c.zoom;
    EXPECT_GE(double(r.found) / r.scored, 0.97)
        << "zoom " << c.zoom << " " << c.sphere_um << " um: " << r.found << " of " << r.scored;
    EXPECT_GE(double(r.on_sphere) / r.detections, 0.98)
        << "zoom " << c.zoom << " " << c.sphere_um << " um: " << r.on_sphere << " of "
        << r.detections;
  }
}

TEST(SphereFloorSim, BelowTheFloorTheDetectorRefusesWithTheReason) {
  // 16 um at 0.75x: 1.55 px (recall was 0.55 there, without a word).
  auto w = sim::SimWorld::create(plant(0.75, 16.0), 500);
  ASSERT_TRUE(w) << w.error().toString();
  const cv::Mat img = (*w)->renderNow("fine", true);
  const double r = 0.5 * 16.0 / (*w)->cameraTruth("fine").um_per_px;
  ASSERT_LT(r, vision::kSphereRadiusFloorPx);
  vision::SphereDetectorParams p;
  p.expected_radius_px = r;
  auto det = vision::detectSpheres(img, p);
  ASSERT_FALSE(det);
  EXPECT_EQ(det.error().code(), ErrorCode::OutOfRange);
  EXPECT_NE(det.error().message().find("below the detector's floor of 2.4 px at this zoom"),
            std::string::npos)
      << det.error().message();
  EXPECT_NE(det.error().message().find("spheres of 1.55 px radius"), std::string::npos)
      << det.error().message();
  // At the floor it detects.
  p.expected_radius_px = vision::kSphereRadiusFloorPx;
  EXPECT_TRUE(vision::detectSpheres(img, p));
}

TEST(SphereFloorSim, TheDetectExperimentRefusesSpheresBelowTheFloorUpFront) {
  const auto run = testing::runCliCapture(
      {"run", "detect", "--set", "zoom=0.75", "--set", "sphere_um=16", "--set", "frames=1"});
  EXPECT_EQ(run.code, 2) << run.err;
  EXPECT_NE(run.err.find("below the detector's floor"), std::string::npos) << run.err;
  EXPECT_NE(run.err.find("sphere_um=16 at zoom=0.75"), std::string::npos) << run.err;
}

}  // namespace
}  // namespace umanip
