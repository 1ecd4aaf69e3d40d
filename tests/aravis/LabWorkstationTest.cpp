// SPDX-License-Identifier: GPL-3.0-or-later
// A "lab" workstation from a config file, end to end through `micromanip-cli check`: a GenICam
// camera (Aravis's in-process fake camera) and a PI stage (the GCS peer on loopback) are
// configured, activated, reported and shut down; a dead controller is an exit 3 naming the role.
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "app/cli/Cli.h"
#include "tests/pigcs/GcsPeer.h"

namespace umanip {
namespace {

namespace fs = std::filesystem;

nlohmann::json labConfig(int port) {
  return {{"workstation", {{"name", "Lab test"}, {"backend", "lab"}}},
          {"lab",
           {{"cameras",
             {{"fine",
               {{"driver", "aravis"},
                {"device_id", "Fake_1"},
                {"pixel_um", 4.65},
                {"enable_fake_interface", true},
                {"interfaces", {"Fake"}}}}}},
            {"stages",
             {{"probe",
               {{"driver", "pigcs"},
                {"transport", "tcp"},
                {"host", "127.0.0.1"},
                {"port", port},
                {"timeout_ms", 300},
                {"axes",
                 {{{"name", "x"}, {"id", "1"}},
                  {{"name", "y"}, {"id", "2"}},
                  {{"name", "z"}, {"id", "3"}}}}}}}}}}};
}

int check(const nlohmann::json& config, std::string& out, std::string& err) {
  fs::path p = fs::temp_directory_path() / "umanip_lab_config.json";
  {
    std::ofstream f(p);
    f << config.dump(2);
  }
  std::ostringstream o, e;
  int code = runCli({"check", "--config", p.string()}, o, e);
  out = o.str();
  err = e.str();
  fs::remove(p);
  return code;
}

TEST(LabWorkstationTest, CheckConnectsEveryDevice) {
  pigcs::test::GcsPeer peer;
  std::string out, err;
  ASSERT_EQ(check(labConfig(peer.port()), out, err), 0) << err << out;
  auto j = nlohmann::json::parse(out);
  EXPECT_EQ(j["backend"], "lab");
  EXPECT_EQ(j["ok"], true);
  ASSERT_EQ(j["devices"].size(), 2u);
  EXPECT_EQ(j["devices"][0]["role"], "fine");
  EXPECT_EQ(j["devices"][0]["streaming"], true);
  EXPECT_EQ(j["devices"][1]["role"], "probe");
  EXPECT_DOUBLE_EQ(j["devices"][1]["axes"][0]["max"].get<double>(), 15000.0);
  EXPECT_NEAR(j["devices"][1]["position"][0].get<double>(), 7500.0, 1e-6);
  // Activated (servo on), then shut down again (servo off) by check.
  auto log = peer.log();
  EXPECT_NE(std::find(log.begin(), log.end(), "SVO 1 1 2 1 3 1"), log.end());
  EXPECT_NE(std::find(log.begin(), log.end(), "SVO 1 0 2 0 3 0"), log.end());
  EXPECT_FALSE(peer.axis("1").servo);
}

TEST(LabWorkstationTest, DeadControllerIsADeviceErrorNamingTheRole) {
  int port;
  {
    pigcs::test::GcsPeer gone;
    port = gone.port();
  }
  std::string out, err;
  EXPECT_EQ(check(labConfig(port), out, err), 3) << err;
  EXPECT_NE(err.find("lab.stages.probe"), std::string::npos) << err;
  EXPECT_EQ(nlohmann::json::parse(out)["ok"], false);
}

TEST(LabWorkstationTest, UnknownDriverIsABadConfig) {
  nlohmann::json c = labConfig(1);
  c["lab"]["stages"]["probe"]["driver"] = "smaract";
  std::string out, err;
  EXPECT_EQ(check(c, out, err), 2);
  EXPECT_NE(err.find("lab.stages.probe.driver=\"smaract\""), std::string::npos) << err;
}

}  // namespace
}  // namespace umanip
