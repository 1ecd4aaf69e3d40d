// SPDX-License-Identifier: GPL-3.0-or-later
// The lab engineer's commands without hardware: `devices` finds the PI controller a GCS peer plays
// on 127.0.0.1 (and sends it *IDN? only), reports one that does not answer on stderr, and prints
// JSON with --json; a lab force sensor with the Comedi driver is built by the one factory (`check`
// exits 3 naming lab.force.<role> when its board cannot be opened); and a camera lost while an
// experiment's bench is being set up ends with exit 3 naming the camera.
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

struct Result {
  int code;
  std::string out, err;
};
Result cli(const std::vector<std::string>& args) {
  std::ostringstream out, err;
  int code = runCli(args, out, err);
  return {code, out.str(), err.str()};
}

std::string writeTemp(const std::string& name, const nlohmann::json& j) {
  const fs::path p = fs::temp_directory_path() / name;
  std::ofstream(p) << j.dump(2);
  return p.string();
}

TEST(HardwareCommandsTest, DevicesFindsAControllerByIdnAndSendsNothingElse) {
  pigcs::test::GcsPeer peer;
  int dead_port;
  {
    pigcs::test::GcsPeer gone;
    dead_port = gone.port();
  }
  const std::string at = "127.0.0.1:" + std::to_string(peer.port());
  const std::string dead = "127.0.0.1:" + std::to_string(dead_port);
  Result r = cli({"devices", "--no-cameras", "--no-probe-serial", "--probe-tcp", at, "--probe-tcp",
                  dead, "--timeout-ms", "300"});
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("pi      tcp:" + at + "  (c)2026 MicroManip test peer, C-884.DB"),
            std::string::npos)
      << r.out;
  EXPECT_EQ(r.out.find(dead), std::string::npos) << r.out;  // not a controller: not listed
  EXPECT_NE(r.err.find("no controller answered *IDN? on tcp:" + dead), std::string::npos) << r.err;
  EXPECT_EQ(peer.log(), std::vector<std::string>{"*IDN?"});  // no motion, no servo, no ERR?

  Result j = cli({"devices", "--json", "--no-cameras", "--no-probe-serial", "--probe-tcp", at});
  ASSERT_EQ(j.code, 0) << j.err;
  auto doc = nlohmann::json::parse(j.out);
  ASSERT_EQ(doc["pi_controllers"].size(), 1u);
  EXPECT_EQ(doc["pi_controllers"][0]["where"], "tcp:" + at);
  EXPECT_TRUE(doc["serial_ports"].is_array());
  EXPECT_TRUE(doc["cameras"].empty());

  EXPECT_EQ(cli({"devices", "--probe-tcp", "127.0.0.1:notaport"}).code, 2);
  EXPECT_EQ(cli({"devices", "--timeout-ms", "5"}).code, 2);
}

TEST(HardwareCommandsTest, ALabForceSensorIsBuiltByTheFactoryAndItsBoardNamed) {
  const nlohmann::json cfg = {{"workstation", {{"backend", "lab"}}},
                              {"lab",
                               {{"force",
                                 {{"probe",
                                   {{"driver", "comedi"},
                                    {"device", "/dev/umanip-no-such-comedi"},
                                    {"channel", 0},
                                    {"uN_per_volt", 400.0}}}}}}}};
  Result r = cli({"check", "--config", writeTemp("umanip_force_lab.json", cfg)});
  EXPECT_EQ(r.code, 3) << r.err;
  EXPECT_NE(r.err.find("lab.force.probe"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("/dev/umanip-no-such-comedi"), std::string::npos) << r.err;
}

TEST(HardwareCommandsTest, ACameraLostDuringSetUpIsExitThreeNamingIt) {
  const nlohmann::json lost = {
      {"sim", {{"faults", {{"cameras", {{"fine", {{"disconnect_at_s", 0.0}}}}}}}}}};
  Result r = cli({"run", "servo-step", "--config", writeTemp("umanip_lost_camera.json", lost)});
  EXPECT_EQ(r.code, 3) << r.err;
  EXPECT_NE(r.err.find("camera 'fine'"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("disconnected"), std::string::npos) << r.err;
  EXPECT_TRUE(r.out.empty());
}

}  // namespace
}  // namespace umanip
