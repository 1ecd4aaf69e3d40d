// SPDX-License-Identifier: GPL-3.0-or-later
// The whole-file config check and the config's sources, through the CLI: a wrong type or an
// out-of-range value anywhere (sim, lab, session) is refused with exit 2 naming its full key,
// before an experiment overrides anything; `config show` prints the effective config, which
// --config takes back unchanged; without --config the system folder and then the user's are
// merged over the built-in default.
#include <filesystem>
#include <fstream>
#include <sstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "app/cli/Cli.h"

namespace umanip {
namespace {

namespace fs = std::filesystem;

struct Result {
  int code;
  std::string out, err;
};

Result cli(const std::vector<std::string>& args, const CliEnvironment& env = {}) {
  std::ostringstream out, err;
  int code = runCli(args, out, err, env);
  return {code, out.str(), err.str()};
}

class ConfigCheckTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir = fs::temp_directory_path() /
          ("umanip-config-" +
           std::string(::testing::UnitTest::GetInstance()->current_test_info()->name()));
    fs::remove_all(dir);
    fs::create_directories(dir);
  }
  void TearDown() override { fs::remove_all(dir); }
  std::string write(const std::string& name, const nlohmann::json& j) {
    fs::create_directories((dir / name).parent_path());
    std::ofstream(dir / name) << j.dump(2);
    return (dir / name).string();
  }
  fs::path dir;
};

TEST_F(ConfigCheckTest, AnExperimentIsRefusedTheConfigSnapshotRefuses) {
  // detect sets its own scene: before the whole-file check it ran on these.
  for (const auto& [patch, key] : std::vector<std::pair<nlohmann::json, std::string>>{
           {{{"sim", {{"scene", {{"sphere_count", -3}}}}}}, "sim.scene.sphere_count=-3"},
           {{{"sim", {{"zoom_focus", {{"zoom", 0}}}}}}, "sim.zoom_focus.zoom=0"},
           {{{"sim", {{"noise", "yes"}}}}, "sim.noise"}}) {
    const std::string f = write("bad.json", patch);
    Result r = cli({"run", "detect", "--config", f});
    EXPECT_EQ(r.code, 2) << r.err;
    EXPECT_NE(r.err.find(key), std::string::npos) << r.err;
    EXPECT_NE(r.err.find(f), std::string::npos) << r.err;  // and the file
    EXPECT_TRUE(r.out.empty());
    Result s =
        cli({"snapshot", "--camera", "fine", "--out", (dir / "x.png").string(), "--config", f});
    EXPECT_EQ(s.code, 2);
    EXPECT_NE(s.err.find(key), std::string::npos) << s.err;
  }
}

TEST_F(ConfigCheckTest, ThePerceptionSectionIsCheckedOnLoadAsTheSessionReadsIt) {
  // The default config has a perception section: it is a known section and passes.
  Result ok = cli({"config", "show"});
  EXPECT_EQ(ok.code, 0) << ok.err;
  EXPECT_TRUE(nlohmann::json::parse(ok.out).contains("perception"));
  for (const auto& [patch, key] : std::vector<std::pair<std::string, std::string>>{
           {R"({"perception": {"gripper": {"min_opening_px": -1}}})",
            "perception.gripper.min_opening_px=-1"},
           {R"({"perception": {"side_tip": {"border": "middle"}}})",
            "perception.side_tip.border=\"middle\""},
           {R"({"perception": {"lens": {}}})", "perception.lens"}}) {
    const std::string f = write("bad.json", nlohmann::json::parse(patch));
    Result r = cli({"run", "detect", "--config", f});
    EXPECT_EQ(r.code, 2) << r.err;
    EXPECT_NE(r.err.find(key), std::string::npos) << r.err;
    EXPECT_TRUE(r.out.empty());
  }
}

TEST_F(ConfigCheckTest, TheLabAndSessionSectionsAreCheckedByType) {
  const nlohmann::json lab = {{"workstation", {{"backend", "lab"}}},
                              {"lab",
                               {{"stages",
                                 {{"probe",
                                   {{"driver", "pigcs"},
                                    {"host", "127.0.0.1"},
                                    {"axes", {{{"name", "x"}, {"id", "1"}}}}}}}}}}};
  struct Case {
    nlohmann::json patch;
    std::string key;
  };
  for (const Case& c : std::vector<Case>{
           {{{"lab", {{"stages", {{"probe", {{"timeout_ms", "2000"}}}}}}}},
            "lab.stages.probe.timeout_ms=2000: expected an integer"},
           {{{"lab", {{"stages", {{"probe", {{"port", 70000}}}}}}}}, "lab.stages.probe.port=70000"},
           {{{"lab", {{"stages", {{"probe", {{"axes", {{{"name", "x"}}}}}}}}}}},
            "lab.stages.probe.axes[0].id is required"},
           {{{"lab", {{"stages", {{"probe", {{"speed", 3}}}}}}}},
            "lab.stages.probe.speed is not a known key"},
           {{{"lab", {{"force", {{"probe", {{"driver", "comedi"}, {"uN_per_volt", 400}}}}}}}},
            "lab.force.probe.channel is required"},
           {{{"lab",
              {{"force",
                {{"probe", {{"driver", "comedi"}, {"channel", 0}, {"uN_per_volt", 0}}}}}}}},
            "lab.force.probe.uN_per_volt=0"},
           {{{"lab", {{"cameras", {{"fine", {{"driver", "firewire"}}}}}}}},
            "lab.cameras.fine.driver=\"firewire\" is not available"},
           {{{"session", {{"retract_um", "far"}}}}, "session.retract_um=\"far\""},
           {{{"workstation", {{"backend", "hybrid"}}}}, "workstation.backend=hybrid"},
           {{{"camera", {{"fine", 1}}}}, "camera is not a known section"}}) {
    nlohmann::json cfg = lab;
    cfg.merge_patch(c.patch);
    Result r = cli({"check", "--config", write("lab.json", cfg)});
    EXPECT_EQ(r.code, 2) << c.patch.dump() << ": " << r.err;
    EXPECT_NE(r.err.find(c.key), std::string::npos) << r.err;
  }
}

TEST_F(ConfigCheckTest, ConfigShowPrintsWhatConfigTakesBackUnchanged) {
  for (const nlohmann::json& patch :
       {nlohmann::json::object(),
        nlohmann::json{{"sim", {{"noise", false}}}, {"session", {{"retract_um", 35}}}}}) {
    Result a = cli({"config", "show", "--config", write("in.json", patch)});
    ASSERT_EQ(a.code, 0) << a.err;
    const nlohmann::json shown = nlohmann::json::parse(a.out);
    if (!patch.empty()) {
      EXPECT_EQ(shown["sim"]["noise"], false);
      EXPECT_EQ(shown["session"]["retract_um"], 35);
    }
    const std::string back = (dir / "shown.json").string();
    std::ofstream(back) << a.out;
    Result b = cli({"config", "show", "--config", back});
    ASSERT_EQ(b.code, 0) << b.err;
    EXPECT_EQ(b.out, a.out);  // byte for byte
    // And the program runs on it: the round-tripped config is a valid one.
    Result c = cli({"check", "--config", back});
    EXPECT_EQ(c.code, 0) << c.err;
  }
  Result bad = cli({"config", "show", "--config", write("b.json", {{"sim", {{"fps", 1}}}})});
  EXPECT_EQ(bad.code, 2);
  EXPECT_NE(bad.err.find("sim.fps is not a known key"), std::string::npos) << bad.err;
  EXPECT_EQ(cli({"config"}).code, 2);
}

TEST_F(ConfigCheckTest, WithoutConfigTheSystemThenTheUserFileAreMerged) {
  CliEnvironment env{{dir / "etc", dir / "home"}};
  Result none = cli({"config", "show"}, env);  // neither exists: the built-in default
  ASSERT_EQ(none.code, 0) << none.err;
  EXPECT_EQ(nlohmann::json::parse(none.out)["workstation"]["name"], "Simulated workstation");
  write("etc/workstation.json",
        {{"workstation", {{"name", "Lab 2"}}}, {"sim", {{"noise", false}}}});
  write("home/workstation.json", {{"sim", {{"noise", true}, {"light", {{"intensity", 0.5}}}}}});
  Result r = cli({"config", "show"}, env);
  ASSERT_EQ(r.code, 0) << r.err;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["workstation"]["name"], "Lab 2");  // from the system file
  EXPECT_EQ(j["sim"]["noise"], true);            // the user's file wins
  EXPECT_DOUBLE_EQ(j["sim"]["light"]["intensity"].get<double>(), 0.5);
  const auto etc = r.err.find((dir / "etc" / "workstation.json").string());
  const auto home = r.err.find((dir / "home" / "workstation.json").string());
  EXPECT_NE(etc, std::string::npos) << r.err;
  EXPECT_NE(home, std::string::npos) << r.err;
  EXPECT_LT(etc, home);
  // --config replaces the search.
  Result given =
      cli({"config", "show", "--config", write("given.json", nlohmann::json::object())}, env);
  EXPECT_EQ(nlohmann::json::parse(given.out)["workstation"]["name"], "Simulated workstation");
  // A bad installed file is refused naming it, for every command.
  write("home/workstation.json", {{"sim", {{"light", {{"intensity", 2}}}}}});
  Result bad = cli({"run", "detect"}, env);
  EXPECT_EQ(bad.code, 2);
  EXPECT_NE(bad.err.find("sim.light.intensity=2"), std::string::npos) << bad.err;
  EXPECT_NE(bad.err.find((dir / "home" / "workstation.json").string()), std::string::npos);
}

}  // namespace
}  // namespace umanip
