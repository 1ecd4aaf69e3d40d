// SPDX-License-Identifier: GPL-3.0-or-later
// `micromanip-cli run calibrate` end to end (thesis 5.2.1): glass circles and squares recover the
// simulator's camera, a bad parameter ends the run with exit 2 naming it.
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/sim/CliRun.h"

namespace umanip {
namespace {

TEST(CalibrateExperiment, GlassPatternsRecoverTheCamera) {
  for (const char* kind : {"circles", "squares"}) {
    const auto r = testing::runCliCapture(
        {"run", "calibrate", "--set", std::string("pattern=") + kind, "--set", "zoom=2"});
    ASSERT_EQ(r.code, 0) << r.err;
    const auto& j = r.json;
    const auto& m = j["metrics"];
    // Dozens to hundreds of features at 0.01 px (circles) to 0.1 px (square corners) over the
    // whole view fix M to about 1e-5 (PatternSimTest); 1e-4 leaves room for the seed.
    EXPECT_LT(std::abs(m["M_error_pct"].get<double>()), 0.01) << kind;
    EXPECT_LT(std::abs(m["alpha_error_deg"].get<double>()), 0.01) << kind;
    EXPECT_LT(m["heldout_rms_px"].get<double>(), 0.05) << kind;
    EXPECT_LT(m["reprojection_mean_px"].get<double>(), std::string(kind) == "circles" ? 0.03 : 0.15)
        << kind;
    EXPECT_TRUE(j["passed"].get<bool>()) << kind;
  }
}

TEST(CalibrateExperiment, BadParametersEndTheRunWithExit2) {
  for (const auto& [set, key] : {std::pair{"pattern=dots", "pattern"}, std::pair{"grid=3", "grid"},
                                 std::pair{"zoom=20", "zoom"}}) {
    const auto r = testing::runCliCapture({"run", "calibrate", "--set", set});
    EXPECT_EQ(r.code, 2) << set;
    EXPECT_NE(r.err.find(key), std::string::npos) << r.err;
  }
}

}  // namespace
}  // namespace umanip
