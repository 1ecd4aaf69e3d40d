// SPDX-License-Identifier: GPL-3.0-or-later
// `micromanip-cli run calibrate` end to end (thesis 5.2.1): glass circles and squares recover the
// simulator's camera, a bad parameter ends the run with exit 2 naming it.
#include <sstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "app/cli/Cli.h"

namespace umanip {
namespace {

nlohmann::json run(const std::vector<std::string>& args, int& code, std::string& err) {
  std::ostringstream out, e;
  code = runCli(args, out, e);
  err = e.str();
  return code == 0 ? nlohmann::json::parse(out.str()) : nlohmann::json();
}

TEST(CalibrateExperiment, GlassPatternsRecoverTheCamera) {
  for (const char* kind : {"circles", "squares"}) {
    int code = 0;
    std::string err;
    auto j = run({"run", "calibrate", "--set", std::string("pattern=") + kind, "--set", "zoom=2"},
                 code, err);
    ASSERT_EQ(code, 0) << err;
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
  int code = 0;
  std::string err;
  run({"run", "calibrate", "--set", "pattern=dots"}, code, err);
  EXPECT_EQ(code, 2);
  EXPECT_NE(err.find("pattern"), std::string::npos) << err;
  run({"run", "calibrate", "--set", "grid=3"}, code, err);
  EXPECT_EQ(code, 2);
  EXPECT_NE(err.find("grid"), std::string::npos) << err;
  run({"run", "calibrate", "--set", "zoom=20"}, code, err);
  EXPECT_EQ(code, 2);
  EXPECT_NE(err.find("zoom"), std::string::npos) << err;
}

}  // namespace
}  // namespace umanip
