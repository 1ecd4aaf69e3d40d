// SPDX-License-Identifier: GPL-3.0-or-later
// The embryo compression (thesis 5.2.3) on the simulated workstation in lockstep: the engine's
// CompressTask recovers the simulator's true k1 and k2; a cancel mid-run brings the probe back to
// its start; no contact within the travel limit fails with the reason; a max force at the safety
// stop is refused.
//
// Sim time: the thesis's 5 um/s to 1000 uN takes ~65 s of simulated time (2000 ticks); these
// tests press at 20 um/s to 600 uN (x ~ 90 um, ~11 s), which keeps each run under a second.
// The speed only changes the damping term's share (b x' = 24 uN instead of 6); k1 and k2 are
// identified from the same shape of curve.
//
// Tolerances, from the sensor noise and the two things the standard errors do not hold:
//   5 standard errors of the fit (the residual is the per-tick force noise, ~0.3 uN / sqrt(33));
//   + the change of the estimate when the indentation's origin moves by one sensor sample of travel
//     (speed / 1 kHz: the change-point refinement of the contact instant resolves about that);
//   + the change when the force moves by the baseline's uncertainty (raw noise / sqrt(samples)),
//     times 3: the drift correction takes two baselines, a constant offset goes into k2 most.
// The two changes are measured by refitting the task's own rows (est::fitMembrane), perturbed.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>

#include "app/experiments/EmbryoExperiment.h"
#include "app/experiments/Experiment.h"
#include "app/session/Config.h"
#include "app/session/Params.h"
#include "core/estimation/MembraneModel.h"
#include "devices/sim/SimWorld.h"
#include "tests/sim/CliRun.h"
#include "tests/sim/IdealOptics.h"

namespace umanip {
namespace {

nlohmann::json defaultConfig() {
  // The default workstation config (the simulated one), with a probe force sensor free of its own
  // nonlinearity and hysteresis: with fastOptions' (4.40) embryo, these tests recover known
  // parameters within the sensor's noise. The default sensor and embryo: the shipped
  // workstation's test below.
  return {{"sim", {{"force", {{"probe", {{"nonlinearity_fs", 0.0}, {"hysteresis_fs", 0.0}}}}}}}};
}

EmbryoRigOptions fastOptions() {
  EmbryoRigOptions o;
  // (4.40) itself (k1 5.9, k2 4e-5, b 1.2, m 0; no relaxation, set or Hertz onset): these tests
  // recover known parameters; the default embryo, which is not (4.40), has its own test.
  o.embryo = sim::EmbryoSpec::modelOnly();
  o.gap_um = 10.0;
  o.task.speed_um_s = 20.0;
  o.task.max_force_uN = 600.0;
  o.task.max_approach_um = 60.0;
  // The encoders' travel as it is: these tests recover known parameters against the sensor's
  // noise on a stage without play; the play model's own error (0.4 um learnt where there is no
  // play, on the grid tick) is not what they test.
  o.learn_play = false;
  return o;
}

/// Refits the task's rows with x shifted by dx and the force by df; returns (k1, k2).
std::pair<double, double> refit(const std::vector<CompressSample>& rows, double rate_hz, double dx,
                                double df) {
  std::vector<double> f, x;
  std::vector<bool> use;
  for (const CompressSample& r : rows) {
    f.push_back(r.force_uN + df);
    x.push_back(r.x_um + dx);
    use.push_back(r.used);
  }
  auto fit = est::fitMembrane(f, x, rate_hz, use);
  EXPECT_TRUE(fit) << fit.error().toString();
  if (!fit) {
    return {NAN, NAN};
  }
  return {fit->params.k1_uN_per_um, fit->params.k2_uN_per_um3};
}

/// k2_meaning: the largest tolerance on k2, as a fraction of it, that still means something.
void compressionRecoversK1AndK2(const nlohmann::json& config, bool learn_play,
                                double k2_meaning = 0.15) {
  EmbryoRigOptions o = fastOptions();
  o.learn_play = learn_play;
  auto run = runEmbryoCompression(config, 1, o);
  ASSERT_TRUE(run) << run.error().toString();
  ASSERT_EQ(run->phase, TaskPhase::Succeeded) << run->message;
  const nlohmann::json& r = run->result;
  ASSERT_TRUE(r["params"]["k1_uN_per_um"].is_number()) << r.dump();
  const double k1 = r["params"]["k1_uN_per_um"].get<double>();
  const double k2 = r["params"]["k2_uN_per_um3"].get<double>();
  const double se1 = r["se"]["k1_uN_per_um"].get<double>();
  const double se2 = r["se"]["k2_uN_per_um3"].get<double>();
  // Under constant speed m is not observable: reported as null with the reason.
  EXPECT_TRUE(r["params"]["m_uN_s2_per_um"].is_null());
  EXPECT_FALSE(r["notes"].empty());

  const double rate = 30.0;  // the tick (fine camera frame rate)
  const double dx = o.task.speed_um_s / 1000.0;
  const double sigma_raw = r["baseline_sigma_uN"].get<double>();
  const double df = 3.0 * sigma_raw / std::sqrt(o.task.baseline_s * 1000.0);
  const auto [k1x, k2x] = refit(run->samples, rate, dx, 0.0);
  const auto [k1f, k2f] = refit(run->samples, rate, 0.0, df);
  const auto [k10, k20] = refit(run->samples, rate, 0.0, 0.0);
  const double tol1 = 5.0 * se1 + std::abs(k1x - k10) + std::abs(k1f - k10);
  const double tol2 = 5.0 * se2 + std::abs(k2x - k20) + std::abs(k2f - k20);
  std::printf("k1 %.6g (se %.3g, dx %.3g, df %.3g)  k2 %.6g (se %.3g, dx %.3g, df %.3g)\n", k1, se1,
              std::abs(k1x - k10), std::abs(k1f - k10), k2, se2, std::abs(k2x - k20),
              std::abs(k2f - k20));
  EXPECT_NEAR(k1, o.embryo.k1_uN_per_um, tol1) << r.dump();
  EXPECT_NEAR(k2, o.embryo.k2_uN_per_um3, tol2) << r.dump();
  // And the tolerances are tight enough to mean something.
  EXPECT_LT(tol1, 0.01 * o.embryo.k1_uN_per_um);
  // (k2: 15 %; the let-go rows below widen its standard error.)
  EXPECT_LT(tol2, k2_meaning * o.embryo.k2_uN_per_um3);
  // The model reconstructs the measured force to about the per-tick noise, but for the rows where
  // the membrane, which pushes and never pulls, lets go of the retreating probe (b x' + k1 x < 0:
  // x < b v / k1, (b / k1) rate rows): (4.40) predicts a pull there and misses by up to b v, an
  // rms over the fit's n rows of about b v sqrt(n_go / (3 n)). The fit still takes those rows (x
  // is positive): dropping them is left for the next round (it changes both methods' numbers).
  const double bv = o.embryo.b_uN_s_per_um * o.task.speed_um_s;
  const double n_go = o.embryo.b_uN_s_per_um / o.embryo.k1_uN_per_um * rate;
  const double n_fit = r["fit_samples"].get<double>();
  EXPECT_LT(r["force_rms_uN"].get<double>(), 0.5 + 1.5 * bv * std::sqrt(n_go / (3.0 * n_fit)));
  EXPECT_GE(r["max_force_uN"].get<double>(), 0.9 * o.task.max_force_uN);
  if (learn_play) {
    // The task's own strokes taught the fusion the play (the configured backlash of each axis the
    // push moves, within the fusion's 0.5 um: its error where there is no play at all), and the
    // indentation was taken through it.
    EXPECT_TRUE(r.value("play_learnt", false)) << r.dump();
    EXPECT_EQ(r.value("play_source", ""), "probe_tip") << r.dump();
    // (The config here patches the default, whose 2 um SimMechanics pins.)
    const double play =
        config["sim"].value("stage_defaults", nlohmann::json::object()).value("backlash_um", 2.0);
    ASSERT_GE(run->play_um.size(), 2u) << r.dump();
    for (int i = 0; i < 2; ++i) {
      EXPECT_NEAR(run->play_um[i], play, 0.5) << "axis " << i;
    }
  }
  // Back at the start.
  ASSERT_EQ(run->end_um.size(), run->start_um.size());
  for (std::size_t i = 0; i < run->start_um.size(); ++i) {
    EXPECT_NEAR(run->end_um[i], run->start_um[i], o.task.return_tolerance_um);
  }
}

// On a stage without its mechanics (no play to learn): the recovery against the sensor's noise
// alone. The shipped plant, with the 2 um backlash, is the next test.
TEST(EmbryoSim, CompressionRecoversK1AndK2WithinTheNoise) {
  nlohmann::json c = defaultConfig();
  c["sim"] = umanip::testing::withIdealMechanics(c["sim"]);
  compressionRecoversK1AndK2(c, false);
}

// With the 2 um backlash the encoders run back through the play at the reversal: the indentation
// is taken through the play the probe tip's fusion learnt in the fine view (learn_play).
// The k2 tolerance's own bound is wider there: the lead-screw error and the vibration, which (4.40)
// does not hold, widen k2's standard error by ~40 % (1.35e-6 against 0.98e-6 on seed 1).
TEST(EmbryoSim, CompressionRecoversK1AndK2WithinTheNoiseOnTheShippedPlant) {
  compressionRecoversK1AndK2(defaultConfig(), true, 0.2);
}

TEST(EmbryoSim, CancelMidRunReturnsTheStageToItsStart) {
  EmbryoRigOptions o = fastOptions();
  // Baseline 0.5 s, 10 um of approach at 20 um/s (0.5 s): cancelled 1 s into the compression.
  o.cancel_after_s = 2.0;
  auto run = runEmbryoCompression(defaultConfig(), 2, o);
  ASSERT_TRUE(run) << run.error().toString();
  EXPECT_EQ(run->phase, TaskPhase::Cancelled) << run->message;
  EXPECT_TRUE(run->result.value("cancelled", false));
  EXPECT_GT(run->result["max_indentation_um"].get<double>(), 5.0);  // it was pressing
  ASSERT_EQ(run->end_um.size(), run->start_um.size());
  for (std::size_t i = 0; i < run->start_um.size(); ++i) {
    EXPECT_NEAR(run->end_um[i], run->start_um[i], o.task.return_tolerance_um);
  }
}

TEST(EmbryoSim, NoContactWithinTheTravelLimitFailsWithTheReason) {
  EmbryoRigOptions o = fastOptions();
  o.embryo_offset_um = 200.0;  // the membrane is 210 um away; the limit is 60 um
  auto run = runEmbryoCompression(defaultConfig(), 3, o);
  ASSERT_TRUE(run) << run.error().toString();
  EXPECT_EQ(run->phase, TaskPhase::Failed);
  EXPECT_NE(run->message.find("no contact within max_approach_um=60"), std::string::npos)
      << run->message;
}

TEST(EmbryoSim, AMaxForceAtTheSafetyStopIsRefused) {
  EmbryoRigOptions o = fastOptions();
  o.task.max_force_uN = 1600.0;  // the rig's stop: 80 % of the 2000 uN range
  auto run = runEmbryoCompression(defaultConfig(), 4, o);
  ASSERT_TRUE(run) << run.error().toString();
  EXPECT_EQ(run->phase, TaskPhase::Failed);
  EXPECT_NE(run->message.find("not below the safety stop"), std::string::npos) << run->message;
}

// The experiment's embryo is the config's sim.scene.embryo: its parameters are the truth it scores
// against, and its gripper penetration changes what the encoders see (so the metrics).
TEST(EmbryoSim, TheExperimentBuildsItsEmbryoFromTheConfig) {
  const auto dir = std::filesystem::temp_directory_path() / "umanip-embryo-config-test";
  std::filesystem::create_directories(dir);
  auto runWith = [&](bool penetration) {
    const auto file = dir / (penetration ? "pen.json" : "plain.json");
    std::ofstream(file) << nlohmann::json{{"sim",
                                           {{"scene",
                                             {{"embryo",
                                               {{"k1_uN_per_um", 8.0},
                                                {"relax_k_uN_per_um", 0.0},
                                                {"set_fraction", 0.0},
                                                {"chorion_modulus_MPa", 0.0},
                                                {"gripper_penetration", penetration},
                                                {"penetration_rate_per_s", 0.5}}}}}}}}
                               .dump();
    return testing::runCliCapture({"run", "embryo-compress", "--config", file.string(), "--seed",
                                   "5", "--set", "speed_um_s=20", "--set", "max_force_uN=600",
                                   "--set", "gap_um=10"});
  };
  const auto plain = runWith(false);
  ASSERT_EQ(plain.code, 0) << plain.err;
  EXPECT_EQ(plain.json["ground_truth"]["k1_uN_per_um"].get<double>(), 8.0);
  EXPECT_FALSE(plain.json["ground_truth"]["gripper_penetration"].get<bool>());
  const double k1 = plain.json["metrics"]["k1_uN_per_um"].get<double>();
  const double se = plain.json["ground_truth"]["fit"]["se"]["k1_uN_per_um"].get<double>();
  EXPECT_NEAR(k1, 8.0, 0.01 * 8.0) << plain.out;
  const auto pen = runWith(true);
  ASSERT_EQ(pen.code, 0) << pen.err;
  EXPECT_TRUE(pen.json["ground_truth"]["gripper_penetration"].get<bool>());
  // The membrane that does not recover: the encoder's x over-states the indentation by up to
  // 25 um, which the full fit cannot explain: its k1 moves by far more than its uncertainty.
  const double k1p = pen.json["metrics"]["k1_uN_per_um"].get<double>();
  EXPECT_GT(std::abs(k1p - k1), 20.0 * se) << pen.out;
  EXPECT_GT(pen.json["metrics"]["force_error_pct"].get<double>(),
            plain.json["metrics"]["force_error_pct"].get<double>());
  std::filesystem::remove_all(dir);
}

// Force-safe control: the live model's one-period-ahead prediction shapes the speed, so the true
// membrane force stays within the force noise of the limit (3 sigma of the 0.3 uN sensor noise),
// while reaching it; without it the probe reverses only after a sample passed the limit.
TEST(EmbryoSim, ForceSafeControlKeepsTheTrueForceWithinTheNoiseOfTheLimit) {
  const double noise_uN = 0.3;  // sim.force.probe.noise_uN of the default config
  EmbryoRigOptions o = fastOptions();
  o.task.force_safe = true;
  auto on = runEmbryoCompression(defaultConfig(), 6, o);
  ASSERT_TRUE(on) << on.error().toString();
  ASSERT_EQ(on->phase, TaskPhase::Succeeded) << on->message;
  EXPECT_EQ(on->result["stopped_by"], "force_safe") << on->result.dump();
  const double over_on = on->true_peak_force_uN - o.task.max_force_uN;
  o.task.force_safe = false;
  auto off = runEmbryoCompression(defaultConfig(), 6, o);
  ASSERT_TRUE(off) << off.error().toString();
  ASSERT_EQ(off->phase, TaskPhase::Succeeded) << off->message;
  const double over_off = off->true_peak_force_uN - o.task.max_force_uN;
  std::printf("true peak - limit: force-safe on %.3f uN, off %.3f uN\n", over_on, over_off);
  EXPECT_LE(over_on, 3.0 * noise_uN);
  EXPECT_GT(over_on, -10.0 * noise_uN) << "force-safe must still press to the limit";
  EXPECT_GT(over_off, over_on);
}

// A true mass m != 0 (1e-4 uN s^2/um, ~70 times the 1.4 mg of water in a 1.4 mm egg): the run
// completes without a safety trip (the simulated force no longer spikes), and the true peak stays
// within the force-safe margin plus the largest inertial force the stage can make, m times its
// rated acceleration (stage_defaults.acceleration_um_s2, 1e4 um/s^2: the servo lag keeps x''
// below it).
TEST(EmbryoSim, AMassiveMembraneCompressesWithoutASafetyTrip) {
  EmbryoRigOptions o = fastOptions();
  o.embryo.m_uN_s2_per_um = 1e-4;
  auto run = runEmbryoCompression(defaultConfig(), 7, o);
  ASSERT_TRUE(run) << run.error().toString();
  ASSERT_EQ(run->phase, TaskPhase::Succeeded) << run->message;
  EXPECT_LT(run->true_peak_force_uN, o.task.max_force_uN + 1.0 + o.embryo.m_uN_s2_per_um * 1e4);
}

// The shipped embryo workstation (resources/configs/embryo.sim.json): it loads, its scene has the
// embryo in the gripper with the probe aligned on the embryo's centre at its equator, and the
// experiment runs on it.
TEST(EmbryoSim, TheShippedEmbryoWorkstationLoadsAndCompresses) {
  const std::string file = std::string(UMANIP_SOURCE_DIR) + "/resources/configs/embryo.sim.json";
  auto config = loadWorkstationConfig(file);
  ASSERT_TRUE(config) << config.error().toString();
  auto world = sim::SimWorld::create((*config)["sim"], 1);
  ASSERT_TRUE(world) << world.error().toString();
  auto embryo = sim::sceneEmbryoFromConfig((*config)["sim"]);
  ASSERT_TRUE(embryo) << embryo.error().toString();
  ASSERT_TRUE(embryo->enabled);
  const sim::EmbryoSpec& e = embryo->spec;
  const double R = 0.5 * e.diameter_um;
  // In the gripper: the opening's centre at the embryo's centre, the jaws on the chorion.
  const Eigen::Vector3d g = (*world)->gripperCentreUm();
  EXPECT_NEAR(std::hypot(g.x() - e.x_um, g.y() - e.y_um), 0.0, 1.0);
  EXPECT_NEAR(g.z(), R, 1.0);
  EXPECT_NEAR((*world)->gripperOpeningUm(), e.diameter_um, 1.0);
  // The probe's tip at the equator, on the line through the centre along the probe's own
  // horizontal direction, clear of the membrane (untouched: no force).
  const Eigen::Vector3d tip = (*world)->probeTipUm();
  EXPECT_NEAR(tip.z(), R, 1.0);
  const std::vector<double> axis = probeSensingAxis(*config);
  const Eigen::Vector2d u = Eigen::Vector2d(axis[0], axis[1]).normalized();
  const Eigen::Vector2d d = Eigen::Vector2d(e.x_um, e.y_um) - tip.head<2>();
  EXPECT_NEAR(u.x() * d.y() - u.y() * d.x(), 0.0, 1.0) << "off the push line";
  EXPECT_GT(d.norm(), R + 3.0);
  EXPECT_EQ((*world)->contact().embryo_force_uN, 0.0);
  const auto r =
      testing::runCliCapture({"run", "embryo-compress", "--config", file, "--seed", "8", "--set",
                              "speed_um_s=20", "--set", "max_force_uN=600", "--set", "gap_um=10"});
  ASSERT_EQ(r.code, 0) << r.err;
  // Its embryo is not (4.40) (issue 11 item 4): relaxation, a permanent set and a Hertz onset, all
  // on, and the sensor's own error. (4.40) alone (the thesis's method) carries a model error; ours
  // fits the set that follows the largest indentation (x* = x - s max x) and the onset's constant
  // beside it, so its s is the simulator's set_fraction and its k1 the spec's, within what the
  // sensor's nonlinearity and hysteresis and the onset's curvature leave (s 0.0986 for 0.1, k1
  // -2.0 % measured; bounds 0.02 and 5 %). Without the set, k1 was 23 % low (5 um/s).
  const auto& gt = r.json["ground_truth"];
  EXPECT_GT(gt["relax_k_uN_per_um"].get<double>(), 0.0);
  EXPECT_GT(gt["set_fraction"].get<double>(), 0.0);
  EXPECT_GT(gt["chorion_modulus_MPa"].get<double>(), 0.0);
  const auto& m = r.json["metrics"];
  EXPECT_LT(m["force_error_pct"].get<double>(), 0.5 * m["thesis_force_error_pct"].get<double>())
      << r.out;
  EXPECT_GT(m["thesis_force_error_pct"].get<double>(), 0.5) << "the plant is not (4.40)";
  EXPECT_NEAR(gt["fit"]["set_fraction"].get<double>(), e.set_fraction, 0.02) << r.out;
  const double k1 = m["k1_uN_per_um"].get<double>();
  EXPECT_NEAR(k1, e.k1_uN_per_um, 0.05 * e.k1_uN_per_um) << r.out;
}

}  // namespace
}  // namespace umanip

namespace umanip {
namespace {

// Deformation from vision (5.2.3): the contact point and the body tracked by Lucas-Kanade in the
// fine camera. The bound on its error against the simulator's true indentation: the Jacobian's
// scale, measured by the session's bootstrap (about 1 % of the indentation), plus the tracker's
// noise (0.25 px of the fine camera at the rig's zoom: the rendering's read and shot noise on a
// 21 px window, median of the points).
EmbryoRigOptions visionOptions() {
  EmbryoRigOptions o = fastOptions();
  o.task.max_force_uN = 250.0;  // ~45 um: the frames are 480 x 360 and rendered, ~10 s a run
  o.task.vision_camera = "fine";
  o.task.deformation = "vision";
  o.learn_play = true;  // and the encoders through the play model, for comparison
  return o;
}

double rmsAgainstTruth(const EmbryoRun& run, double CompressSample::*field) {
  double se = 0.0;
  int n = 0;
  for (std::size_t i = 0; i < run.samples.size(); ++i) {
    // An indentation is not negative: a gap (the probe off the membrane) counts as 0.
    const CompressSample& r = run.samples[i];
    const double x = std::max(0.0, r.*field), t = run.true_x_um[i];
    if (!r.held && std::isfinite(r.*field) && std::isfinite(t) && (x > 0.0 || t > 0.0)) {
      se += std::pow(x - t, 2);
      ++n;
    }
  }
  return n > 0 ? std::sqrt(se / n) : NAN;
}

void visionMeasuresTheIndentation(const nlohmann::json& config) {
  const EmbryoRigOptions o = visionOptions();
  auto run = runEmbryoCompression(config, 1, o);
  ASSERT_TRUE(run) << run.error().toString();
  ASSERT_EQ(run->phase, TaskPhase::Succeeded) << run->message << run->result.dump();
  EXPECT_EQ(run->result["deformation_used"], "vision") << run->result.dump();
  const double um_per_px = run->result["vision_um_per_px"].get<double>();
  const double bound = 0.01 * run->result["max_indentation_um"].get<double>() + 0.25 * um_per_px;
  const double ev = rmsAgainstTruth(*run, &CompressSample::x_vision_um);
  const double ee = rmsAgainstTruth(*run, &CompressSample::x_encoder_um);
  std::printf("vision rms %.3g um, encoders rms %.3g um, bound %.3g um (%.3g um/px)\n", ev, ee,
              bound, um_per_px);
  EXPECT_LT(ev, bound);
  EXPECT_LT(run->result["vision_vs_encoders_rms_um"].get<double>(), bound + ee);
  // The fit on the vision's indentation still finds the membrane.
  EXPECT_NEAR(run->result["params"]["k1_uN_per_um"].get<double>(), o.embryo.k1_uN_per_um,
              0.05 * o.embryo.k1_uN_per_um);
}

TEST(EmbryoSim, VisionMeasuresTheIndentationAsTheEncodersDoOnAFirmlyHeldEmbryo) {
  visionMeasuresTheIndentation(defaultConfig());
}

TEST(EmbryoSim, VisionSeesTheBodyGiveWayInTheGripperThatTheEncodersCannot) {
  EmbryoRigOptions o = visionOptions();
  o.embryo.gripper_penetration = true;
  o.embryo.penetration_max_um = 25.0;  // thesis 5.2: a 25 um offset
  o.embryo.penetration_rate_per_s = 0.4;
  auto run = runEmbryoCompression(defaultConfig(), 2, o);
  ASSERT_TRUE(run) << run.error().toString();
  ASSERT_EQ(run->phase, TaskPhase::Succeeded) << run->message << run->result.dump();
  EXPECT_EQ(run->result["deformation_used"], "vision")
      << run->result.value("vision_error", "") << " " << run->result["vision_rows"] << " of "
      << run->samples.size();
  const double um_per_px = run->result["vision_um_per_px"].get<double>();
  const double bound = 0.01 * run->result["max_indentation_um"].get<double>() + 0.25 * um_per_px;
  const double ev = rmsAgainstTruth(*run, &CompressSample::x_vision_um);
  const double ee = rmsAgainstTruth(*run, &CompressSample::x_encoder_um);
  std::printf("penetration: vision rms %.3g um, encoders rms %.3g um, bound %.3g um\n", ev, ee,
              bound);
  EXPECT_LT(ev, bound);
  EXPECT_GT(ee, 5.0 * bound);  // the encoders count the body's motion as indentation
}

}  // namespace
}  // namespace umanip
