// SPDX-License-Identifier: GPL-3.0-or-later
// Autofocus (thesis 3.1.4) on simulator frames: the Fibonacci search over the focus drive finds
// the simulator's true best focus within a fraction of the depth of field, and the three focus
// measures peak at the truth on a sweep (normalized variance unimodal, cf. fig. 3.8).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "app/experiments/AutofocusExperiment.h"
#include "app/session/Config.h"
#include "core/vision/Autofocus.h"
#include "tests/sim/IdealOptics.h"

namespace umanip {
namespace {

struct Case {
  double zoom;
  const char* target;
  double start_offset_um;
  double range_um;
};

TEST(AutofocusSim, FibonacciSearchFindsTheTrueFocusAtTwoZooms) {
  const nlohmann::json config = defaultWorkstationConfig();
  // The sphere over the thesis's 1750 um range; the glass (slow to render out of focus) over 500.
  for (const Case& c : {Case{1.0, "sphere", 520.0, 1750.0}, Case{4.0, "sphere", -610.0, 1750.0},
                        Case{4.0, "glass", 150.0, 500.0}}) {
    AutofocusRigOptions opt;
    opt.zoom = c.zoom;
    opt.target = c.target;
    opt.start_offset_um = c.start_offset_um;
    auto rig = AutofocusRig::create(config, 11, opt);
    ASSERT_TRUE(rig) << rig.error().toString();
    AutofocusRig& r = **rig;
    const double dof = r.dofUm();
    const double range = c.range_um;
    // The truth lies inside the searched range (the start is 0.3-0.35 range away).
    const double a = r.startFocusUm() - 0.5 * range;
    const double b = r.startFocusUm() + 0.5 * range;
    ASSERT_GT(r.trueFocusUm(), a + 0.1 * range);
    ASSERT_LT(r.trueFocusUm(), b - 0.1 * range);
    auto found =
        vision::fibonacciMaximize([&r](double f) { return r.measureAt(f); }, a, b, 0.25 * dof);
    ASSERT_TRUE(found) << found.error().toString();
    const double err = std::abs(found->best_x - r.trueFocusUm());
    // The search's bound is one step (<= DOF/4); half a depth of field leaves room for the noise
    // of the measure near its flat top and keeps the object inside the in-focus zone.
    EXPECT_LE(err, 0.5 * dof) << "zoom " << c.zoom << " " << c.target << ": found " << found->best_x
                              << " truth " << r.trueFocusUm() << " dof " << dof;
    auto probe = vision::FibonacciSearch::create(a, b, 0.25 * dof);
    ASSERT_TRUE(probe);
    EXPECT_EQ(found->evaluations, probe->plannedEvaluations());
    EXPECT_EQ(r.measurements(), found->evaluations);
    EXPECT_GT(r.elapsedS(), 0.0);
    EXPECT_GT(r.framesExposed(), found->evaluations);
  }
}

TEST(AutofocusSim, TheEnginesTaskFindsTheTrueFocusAndParksTheDriveThere) {
  // What the experiment and the GUI run: AutofocusTask in the engine, one tick at a time.
  AutofocusRigOptions opt;
  opt.zoom = 4.0;
  opt.start_offset_um = -430.0;
  auto rig = AutofocusRig::create(defaultWorkstationConfig(), 11, opt);
  ASSERT_TRUE(rig) << rig.error().toString();
  AutofocusRig& r = **rig;
  const double dof = r.dofUm();
  AutofocusConfig ac = r.taskConfig(1750.0, 0.25 * dof);
  ac.sweep = false;  // the thesis's search
  auto res = r.runTask(ac);
  ASSERT_TRUE(res) << res.error().toString();
  const double found = (*res)["best_focus_um"].get<double>();
  EXPECT_LE(std::abs(found - r.trueFocusUm()), 0.5 * dof)
      << "found " << found << " truth " << r.trueFocusUm() << " dof " << dof;
  EXPECT_NEAR(r.world().focusNowUm(), found, 0.25 * ac.resolution_um);
  auto planned = vision::FibonacciSearch::create(ac.min_um, ac.max_um, ac.resolution_um);
  ASSERT_TRUE(planned);
  EXPECT_EQ((*res)["evaluations"].get<int>(), planned->plannedEvaluations());
  EXPECT_GT(r.framesExposed(), (*res)["evaluations"].get<int>());
}

TEST(AutofocusSim, ACoarseScanFirstFindsFocusAtFullZoomOverTheThesissRange) {
  // At 11.25x the 1750 um range is 170 depths of field of flat, noisy tail: a scan every 20
  // depths of field keeps a point where the measure still rises, and the search runs between
  // that point's neighbours.
  for (std::uint64_t seed : {3U, 17U, 23758U}) {
    AutofocusRigOptions opt;
    opt.zoom = 11.25;
    opt.start_offset_um = seed % 2 == 0 ? 610.0 : -540.0;
    auto rig = AutofocusRig::create(defaultWorkstationConfig(), seed, opt);
    ASSERT_TRUE(rig) << rig.error().toString();
    AutofocusRig& r = **rig;
    const double dof = r.dofUm();
    AutofocusConfig ac = r.taskConfig(1750.0, 0.25 * dof, 20.0 * dof);
    ac.sweep = false;  // the thesis's search, with the scan
    auto res = r.runTask(ac);
    ASSERT_TRUE(res) << res.error().toString();
    const double found = (*res)["best_focus_um"].get<double>();
    EXPECT_LE(std::abs(found - r.trueFocusUm()), 0.5 * dof)
        << "seed " << seed << " found " << found << " truth " << r.trueFocusUm() << " dof " << dof;
    const int scan = static_cast<int>(std::ceil(1750.0 / ac.coarse_step_um)) + 1;
    EXPECT_EQ((*res)["coarse_scan_points"].get<int>(), scan);
    EXPECT_EQ((*res)["evaluations"].get<int>(), static_cast<int>((*res)["history"].size()));
  }
}

TEST(AutofocusSim, TheSweepFindsFocusWithinATenthOfTheDepthOfField) {
  // Issue 17: measure while the drive sweeps, then refine on the peak's flanks. The worst starts:
  // 0.4 of the thesis's 1750 um range from the focus on either side (the experiment's limit), so
  // the peak lies behind the first leg's way or at the far end of the second.
  for (double zoom : {0.75, 1.0, 2.0, 4.0, 8.0, 11.25}) {
    for (double offset : {-700.0, 700.0}) {
      AutofocusRigOptions opt;
      opt.zoom = zoom;
      opt.start_offset_um = offset;
      auto rig = AutofocusRig::create(defaultWorkstationConfig(), 29, opt);
      ASSERT_TRUE(rig) << rig.error().toString();
      AutofocusRig& r = **rig;
      const double dof = r.dofUm();
      const AutofocusConfig ac = r.taskConfig(1750.0, 0.25 * dof);
      ASSERT_TRUE(ac.sweep);
      auto res = r.runTask(ac);
      ASSERT_TRUE(res) << "zoom " << zoom << " offset " << offset << ": " << res.error().toString();
      const double found = (*res)["best_focus_um"].get<double>();
      // Issue 17's goal, a tenth of the depth of field, at every zoom. At 0.75x the range is
      // barely one depth of field and this start leaves the focus 175 um from an end of it, on a
      // top flat to the noise: the Gaussian on the samples above 30 % of the rise (0.066 here).
      // At 8x and 11.25x no still pair is measured (refine_pairs 0): the sweep's own frames,
      // 33 um apart on a peak ~30 um wide, centre it by their twin levels.
      const double tolerance_dof = 0.1;
      EXPECT_EQ((*res)["sweep"]["refine_pairs"].get<int>(), 0);
      EXPECT_LE(std::abs(found - r.trueFocusUm()), tolerance_dof * dof)
          << "zoom " << zoom << " offset " << offset << " found " << found << " truth "
          << r.trueFocusUm() << " dof " << dof;
      EXPECT_NEAR(r.world().focusNowUm(), found, 0.25 * ac.resolution_um);  // parked there
      EXPECT_EQ((*res)["method"], "sweep");
      // The time, simulated and so deterministic, against the drive (1000 um/s, the config's;
      // it moves at that speed at once). With the focus on the first leg's way the sweep stops
      // once the peak is found or its open flank runs into the range's end: issue 17's goal, one
      // traverse plus 0.5 s (before, a peak 175 um from the end swept the whole range back and
      // took 4.5 s at 2x). With the focus behind, the way to the end, back to the focus and a
      // tenth of the range beyond it, plus 1 s for the frames and the pairs on a narrow peak.
      const double speed = 1000.0;
      const double first_leg = (*res)["sweep"]["first_leg_um"].get<double>() - r.startFocusUm();
      const double to_focus = r.trueFocusUm() - r.startFocusUm();
      const double t = (*res)["time_s"].get<double>();
      if (first_leg * to_focus > 0.0) {
        EXPECT_LE(t, 1750.0 / speed + 0.5) << "zoom " << zoom << " offset " << offset;
      } else {
        EXPECT_LE(t, (2.0 * std::abs(first_leg) + std::abs(to_focus) + 175.0) / speed + 1.0)
            << "zoom " << zoom << " offset " << offset;
      }
      std::printf("sweep zoom %.2f start %+.0f um: error %.3f dof (%.2f um), %.2f s, %d frames\n",
                  zoom, offset, std::abs(found - r.trueFocusUm()) / dof,
                  std::abs(found - r.trueFocusUm()), (*res)["time_s"].get<double>(),
                  (*res)["evaluations"].get<int>());
      EXPECT_EQ((*res)["evaluations"].get<int>(), static_cast<int>((*res)["history"].size()));
      if (std::getenv("AF_DUMP")) {  // AF_DUMP=1: every sample, to see where the time went
        for (const auto& h : (*res)["history"]) {
          std::printf("    %.1f %.5f\n", h[0].get<double>() - r.startFocusUm(), h[1].get<double>());
        }
      }
      for (const auto& e : (*res)["sweep"]["events"]) {
        std::printf("  %.3f s at %.1f um: %s\n", e["t_s"].get<double>(),
                    e["focus_um"].get<double>() - r.startFocusUm(),
                    e["event"].get<std::string>().c_str());
      }
    }
  }
}

TEST(AutofocusSim, TheSweepRefusesAnEmptyFieldWithTheReason) {
  // Nothing in the window (the bare glass surface): no peak stands out of the measure's noise,
  // and the task says so instead of parking the drive on a noise maximum.
  for (double zoom : {1.0, 11.25}) {
    AutofocusRigOptions opt;
    opt.zoom = zoom;
    opt.target = "empty";
    opt.start_offset_um = 120.0;
    auto rig = AutofocusRig::create(defaultWorkstationConfig(), 31, opt);
    ASSERT_TRUE(rig) << rig.error().toString();
    auto res = (*rig)->runTask((*rig)->taskConfig(1750.0, 0.25 * (*rig)->dofUm()));
    ASSERT_FALSE(res) << "zoom " << zoom << ": focused on " << (*res)["best_focus_um"];
    std::printf("empty field, zoom %.2f: %s\n", zoom, res.error().message().c_str());
    EXPECT_NE(res.error().message().find("no focus peak"), std::string::npos)
        << res.error().message();
  }
}

TEST(AutofocusSim, TruthMatchesTheSimulatorsDepth) {
  // The rig's truth (SimWorld::focusForUm) against the depth the simulator reports for the
  // sphere: focus* = focus_now + depth / r33, r33 = cos(beta) cos(gamma).
  AutofocusRigOptions opt;
  opt.zoom = 4.0;
  opt.target = "sphere";
  opt.start_offset_um = 200.0;
  // The identity holds for a slide where its encoders put it: the sample stage's vibration and
  // lead-screw error move the sphere by tens of pm off the pose the rig's truth starts from.
  nlohmann::json cfg = defaultWorkstationConfig();
  cfg["sim"] = umanip::testing::withIdealMechanics(cfg["sim"]);
  auto rig = AutofocusRig::create(cfg, 3, opt);
  ASSERT_TRUE(rig) << rig.error().toString();
  sim::SimWorld& w = (*rig)->world();
  const nlohmann::json truth = w.truthJson("fine");
  ASSERT_EQ(truth["spheres"].size(), 1U);
  const sim::CameraTruth ct = w.cameraTruth("fine");
  const double r33 = std::cos(ct.beta_deg * M_PI / 180.0) * std::cos(ct.gamma_deg * M_PI / 180.0);
  const double expected = w.focusNowUm() + truth["spheres"][0]["depth_um"].get<double>() / r33;
  EXPECT_NEAR((*rig)->trueFocusUm(), expected, 1e-6);
  EXPECT_NEAR((*rig)->trueFocusUm(), 20.0, 1.0);  // the equator of a 40 um sphere, tilt aside
}

TEST(AutofocusSim, MeasuresPeakAtTheTruthOnASweep) {
  AutofocusRigOptions opt;
  opt.zoom = 4.0;
  opt.target = "sphere";
  opt.start_offset_um = -875.0;
  auto rig = AutofocusRig::create(defaultWorkstationConfig(), 5, opt);
  ASSERT_TRUE(rig) << rig.error().toString();
  AutofocusRig& r = **rig;
  const double dof = r.dofUm();
  const double step = 0.25 * dof;
  const vision::FocusMeasure measures[] = {vision::FocusMeasure::NormalizedVariance,
                                           vision::FocusMeasure::Tenengrad,
                                           vision::FocusMeasure::EnergyOfLaplacian};
  std::vector<double> z;
  std::vector<std::vector<double>> values(3);
  // +-875 um around the truth (the thesis's 1750 um): steps of DOF/4 within 3 DOF, 5 times
  // coarser beyond, symmetric about the truth.
  std::vector<double> offsets;
  for (double d = 3.0 * dof + 5.0 * step; d <= 875.0; d += 5.0 * step) {
    offsets.push_back(d);
    offsets.push_back(-d);
  }
  for (int k = -12; k <= 12; ++k) {
    offsets.push_back(k * step);
  }
  std::sort(offsets.begin(), offsets.end());
  for (double d : offsets) {
    z.push_back(r.trueFocusUm() + d);
    auto v = r.measureAt(z.back());
    ASSERT_TRUE(v) << v.error().toString();
    for (int m = 0; m < 3; ++m) {
      auto mv = vision::focusMeasure(r.lastFrame()->image, measures[m], r.roi());
      ASSERT_TRUE(mv) << mv.error().toString();
      values[static_cast<std::size_t>(m)].push_back(*mv);
    }
    EXPECT_DOUBLE_EQ(values[0].back(), *v);
  }
  for (int m = 0; m < 3; ++m) {
    const auto& v = values[static_cast<std::size_t>(m)];
    const auto peak = std::max_element(v.begin(), v.end()) - v.begin();
    // Within the depth of field the blur hardly changes (the simulator's defocus grows as d^2 / DOF
    // there), so the peak's place is up to the noise: half a depth of field, as for the search.
    EXPECT_LE(std::abs(z[static_cast<std::size_t>(peak)] - r.trueFocusUm()), 0.5 * dof)
        << "measure " << m;
    const double lo = *std::min_element(v.begin(), v.end());
    const double range = v[static_cast<std::size_t>(peak)] - lo;
    EXPECT_GT(range, 0.0);
    if (m == 0) {
      // Normalized variance is unimodal: it falls away from the peak on both sides, up to the
      // noise (2 % of its range).
      const double tol = 0.02 * range;
      for (std::size_t i = static_cast<std::size_t>(peak) + 1; i < v.size(); ++i) {
        EXPECT_LE(v[i], v[i - 1] + tol) << "above the peak at " << z[i];
      }
      for (std::size_t i = static_cast<std::size_t>(peak); i > 0; --i) {
        EXPECT_LE(v[i - 1], v[i] + tol) << "below the peak at " << z[i - 1];
      }
    }
  }
}

}  // namespace
}  // namespace umanip
