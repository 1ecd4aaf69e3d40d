// SPDX-License-Identifier: GPL-3.0-or-later
// The headless contract: commands, exit codes, messages that name the problem, the run folder.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "app/cli/Cli.h"
#include "app/cli/Sweep.h"
#include "app/experiments/Experiment.h"

namespace umanip {
namespace {

namespace fs = std::filesystem;

ExperimentRegistry testRegistry() {
  ExperimentRegistry r;
  Experiment square;
  square.name = "square";
  square.summary = "squares x";
  square.params = {{"x", ParamType::Number, 2.0, -10, 10, {}, "", "the number"},
                   {"fail",
                    ParamType::Text,
                    "none",
                    -INFINITY,
                    INFINITY,
                    {"none", "device", "safety", "throw"},
                    "",
                    ""}};
  square.validate = [](const Params& p, const nlohmann::json&) -> Status {
    if (p.number("x") == 7) {
      return makeError(ErrorCode::InvalidArgument, "--set x=7: seven is not allowed");
    }
    return {};
  };
  square.run = [](ExperimentContext& ctx) -> Expected<ExperimentOutcome> {
    const std::string& f = ctx.params.text("fail");
    if (f == "device") {
      return makeError(ErrorCode::HardwareFault, "stage stalled");
    }
    if (f == "safety") {
      return makeError(ErrorCode::SafetyStop, "force above stop threshold");
    }
    if (f == "throw") {
      throw std::runtime_error("boom");
    }
    ctx.progress(1.0, "done");
    double x = ctx.params.number("x");
    ExperimentOutcome o;
    o.metrics["square"] = x * x;
    o.ground_truth["x"] = x;
    o.passed = true;
    return o;
  };
  EXPECT_TRUE(r.add(square).ok());
  EXPECT_EQ(r.add(square).code(), ErrorCode::InvalidArgument);
  return r;
}

struct Result {
  int code;
  std::string out, err;
};
Result run(const std::vector<std::string>& args) {
  static const ExperimentRegistry reg = testRegistry();
  std::ostringstream out, err;
  int code = runCli(reg, args, out, err);
  return {code, out.str(), err.str()};
}

TEST(CliTest, VersionAndList) {
  Result v = run({"--version"});
  EXPECT_EQ(v.code, 0);
  EXPECT_EQ(v.out.rfind("micromanip-cli ", 0), 0u);
  Result l = run({"list"});
  EXPECT_EQ(l.code, 0);
  EXPECT_EQ(l.out, "square\n");
}

TEST(CliTest, RunPrintsOneJsonObject) {
  Result r = run({"run", "square", "--set", "x=3", "--seed", "9"});
  ASSERT_EQ(r.code, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["experiment"], "square");
  EXPECT_EQ(j["seed"], 9);
  EXPECT_DOUBLE_EQ(j["metrics"]["square"].get<double>(), 9.0);
  EXPECT_DOUBLE_EQ(j["ground_truth"]["x"].get<double>(), 3.0);
  EXPECT_EQ(j["passed"], true);
  Result c = run({"run", "square", "--json"});
  ASSERT_EQ(c.code, 0);
  EXPECT_EQ(std::count(c.out.begin(), c.out.end(), '\n'), 1);
}

TEST(CliTest, DefaultExperimentWhenNoneNamed) {
  Result r = run({"run"});
  EXPECT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.err.find("running the default 'square'"), std::string::npos);
}

TEST(CliTest, BadUsageExitsTwoAndNamesTheProblem) {
  struct Case {
    std::vector<std::string> args;
    std::string needle;
  };
  for (const Case& c : std::vector<Case>{
           {{"run", "nope"}, "unknown experiment 'nope'"},
           {{"run", "square", "--set", "y=1"}, "unknown key 'y'"},
           {{"run", "square", "--set", "x=11"}, "--set x=11: out of range"},
           {{"run", "square", "--set", "x=one"}, "--set x=one"},
           {{"run", "square", "--set", "x=7"}, "seven is not allowed"},
           {{"run", "square", "--seed", "-1"}, "--seed -1"},
           {{"run", "square", "--set"}, "--set needs a value"},
           {{"run", "square", "--bogus"}, "unknown option '--bogus'"},
           {{"frobnicate"}, "unknown command 'frobnicate'"},
           {{"run", "square", "--config", "/nonexistent/ws.json"}, "/nonexistent/ws.json"},
       }) {
    Result r = run(c.args);
    EXPECT_EQ(r.code, 2) << c.needle;
    EXPECT_NE(r.err.find(c.needle), std::string::npos) << "stderr: " << r.err;
    EXPECT_TRUE(r.out.empty());
  }
}

TEST(CliTest, MalformedConfigNamesFileAndLine) {
  fs::path p = fs::temp_directory_path() / "umanip_cli_bad_config.json";
  {
    std::ofstream f(p);
    f << "{\n  \"workstation\": {\n    \"name\": \"x\",,\n  }\n}\n";
  }
  Result r = run({"run", "square", "--config", p.string()});
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find(p.string() + ":3:"), std::string::npos) << r.err;
  fs::remove(p);
}

TEST(CliTest, FailuresMapToContractExitCodes) {
  EXPECT_EQ(run({"run", "square", "--set", "fail=device"}).code, 3);
  EXPECT_EQ(run({"run", "square", "--set", "fail=safety"}).code, 4);
  Result t = run({"run", "square", "--set", "fail=throw"});
  EXPECT_EQ(t.code, 1);
  EXPECT_NE(t.err.find("boom"), std::string::npos);
}

TEST(CliTest, OutWritesACompleteRunFolder) {
  fs::path dir = fs::temp_directory_path() / "umanip_cli_run_folder";
  fs::remove_all(dir);
  Result r = run({"run", "square", "--set", "x=4", "--out", dir.string()});
  ASSERT_EQ(r.code, 0) << r.err;
  std::ifstream cfg(dir / "config.json");
  auto c = nlohmann::json::parse(cfg);
  EXPECT_EQ(c["params"]["x"], 4.0);
  EXPECT_TRUE(c.contains("workstation"));
  std::ifstream res(dir / "result.json");
  EXPECT_EQ(nlohmann::json::parse(res), nlohmann::json::parse(r.out));
  std::ifstream ev(dir / "events.jsonl");
  std::string line, last;
  int n = 0;
  while (std::getline(ev, line)) {
    last = line;
    ++n;
  }
  EXPECT_EQ(n, 2);
  EXPECT_EQ(nlohmann::json::parse(last)["type"], "run_finished");
  fs::remove_all(dir);
}

TEST(CliTest, FailedRunLeavesAnErrorEventAndNoResult) {
  fs::path dir = fs::temp_directory_path() / "umanip_cli_failed_run";
  fs::remove_all(dir);
  Result r = run({"run", "square", "--set", "fail=device", "--out", dir.string()});
  EXPECT_EQ(r.code, 3);
  EXPECT_FALSE(fs::exists(dir / "result.json"));
  std::ifstream ev(dir / "events.jsonl");
  std::string line, last;
  while (std::getline(ev, line)) {
    last = line;
  }
  auto j = nlohmann::json::parse(last);
  EXPECT_EQ(j["type"], "run_failed");
  EXPECT_EQ(j["code"], "hardware_fault");
  fs::remove_all(dir);
}

TEST(CliTest, ASecondRunIntoTheSameFolderIsRefusedUnlessOverwrite) {
  fs::path dir = fs::temp_directory_path() / "umanip_cli_second_run";
  fs::remove_all(dir);
  ASSERT_EQ(run({"run", "square", "--set", "x=2", "--out", dir.string()}).code, 0);
  const std::string first = [&] {
    std::ifstream f(dir / "result.json");
    return std::string((std::istreambuf_iterator<char>(f)), {});
  }();
  Result again = run({"run", "square", "--set", "x=3", "--out", dir.string()});
  EXPECT_EQ(again.code, 2);
  EXPECT_NE(again.err.find(dir.string()), std::string::npos) << again.err;
  EXPECT_NE(again.err.find("already holds a run"), std::string::npos) << again.err;
  {
    std::ifstream f(dir / "result.json");
    EXPECT_EQ(std::string((std::istreambuf_iterator<char>(f)), {}), first);  // untouched
  }
  Result over = run({"run", "square", "--set", "x=3", "--out", dir.string(), "--overwrite"});
  EXPECT_EQ(over.code, 0) << over.err;
  std::ifstream f(dir / "result.json");
  EXPECT_EQ(nlohmann::json::parse(f)["metrics"]["square"], 9.0);
  std::ifstream cfg(dir / "config.json");
  const auto c = nlohmann::json::parse(cfg);
  EXPECT_FALSE(c["git_commit"].get<std::string>().empty());
  EXPECT_FALSE(c["version"].get<std::string>().empty());
  fs::remove_all(dir);
}

TEST(CliTest, OptionsTakeTheirValueAfterAnEqualsSignToo) {
  fs::path cfg = fs::temp_directory_path() / "umanip_cli_eq_config.json";
  {
    std::ofstream f(cfg);
    f << "{\"workstation\": {\"name\": \"eq test\"}}";
  }
  fs::path dir = fs::temp_directory_path() / "umanip_cli_eq_run";
  fs::remove_all(dir);
  Result r = run({"run", "square", "--config=" + cfg.string(), "--set=x=5", "--seed=9",
                  "--out=" + dir.string()});
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["metrics"]["square"], 25.0);
  EXPECT_EQ(j["seed"], 9);
  std::ifstream c(dir / "config.json");
  EXPECT_EQ(nlohmann::json::parse(c)["workstation"]["workstation"]["name"], "eq test");
  EXPECT_EQ(run({"run", "square", "--config=/no/such/file.json"}).code, 2);
  fs::remove_all(dir);
  fs::remove(cfg);
}

TEST(CliTest, CalibrationsListsTheStoreAndItsRefusedFiles) {
  fs::path store = fs::temp_directory_path() / "umanip_cli_store";
  fs::remove_all(store);
  fs::create_directories(store);
  {
    std::ofstream f(store / "broken.json");
    f << "{ not json";
  }
  std::ostringstream out, err;
  const int code = runCli({"calibrations", "--store", store.string()}, out, err);
  EXPECT_EQ(code, 0) << err.str();
  const auto j = nlohmann::json::parse(out.str());
  EXPECT_EQ(j["calibrations"].size(), 0u);
  ASSERT_EQ(j["problems"].size(), 1u);
  EXPECT_NE(j["problems"][0]["message"].get<std::string>().find("broken.json:1:"),
            std::string::npos);
  EXPECT_NE(err.str().find("refused"), std::string::npos);
  std::ostringstream o2, e2;
  EXPECT_EQ(runCli({"calibrations", "--bogus"}, o2, e2), 2);
  fs::remove_all(store);
}

/// A sweep runner that runs the test registry in-process (the real one starts processes of the
/// micromanip-cli executable).
SweepRunner inProcess(std::atomic<int>* calls) {
  return [calls](const std::vector<std::string>& a) {
    ++*calls;
    Result r = run(a);
    return SweepRun{r.code, r.out, r.err};
  };
}

TEST(CliTest, SweepRunsEveryCombinationAndSeedAndReportsTheSpread) {
  static const ExperimentRegistry reg = testRegistry();
  std::atomic<int> calls{0};
  std::ostringstream out, err;
  const int code =
      sweepCommand(reg, {"square", "--seeds", "2", "--set", "x=1,-3,2", "--json", "--jobs", "2"},
                   out, err, inProcess(&calls));
  ASSERT_EQ(code, 0) << err.str();
  EXPECT_EQ(calls.load(), 6);
  const auto j = nlohmann::json::parse(out.str());
  EXPECT_EQ(j["runs"], 6);
  EXPECT_EQ(j["passed"], 6);
  const auto& sq = j["metrics"]["square"];
  EXPECT_EQ(sq["n"], 6);
  EXPECT_EQ(sq["min"], 1.0);
  EXPECT_EQ(sq["max"], 9.0);
  EXPECT_EQ(sq["median"], 4.0);
  EXPECT_EQ(sq["max_at"]["params"]["x"], -3.0);
  ASSERT_EQ(j["by_params"].size(), 3u);  // one summary per combination, over its seeds
  EXPECT_EQ(j["by_params"][1]["params"]["x"], -3.0);
  EXPECT_EQ(j["by_params"][1]["metrics"]["square"]["max"], 9.0);
}

TEST(CliTest, SweepListsTheFailedRunsWithTheirReason) {
  static const ExperimentRegistry reg = testRegistry();
  std::atomic<int> calls{0};
  std::ostringstream out, err;
  ASSERT_EQ(sweepCommand(reg, {"square", "--set", "fail=none,device,safety", "--json"}, out, err,
                         inProcess(&calls)),
            0);
  const auto j = nlohmann::json::parse(out.str());
  ASSERT_EQ(j["failed"].size(), 2u);
  EXPECT_EQ(j["failed"][0]["exit_code"], 3);
  EXPECT_NE(j["failed"][0]["reason"].get<std::string>().find("stage stalled"), std::string::npos);
  EXPECT_EQ(j["failed"][1]["exit_code"], 4);
  EXPECT_EQ(j["passed"], 1);
}

TEST(CliTest, SweepRefusesABadValueBeforeAnyRun) {
  static const ExperimentRegistry reg = testRegistry();
  std::atomic<int> calls{0};
  std::ostringstream out, err;
  EXPECT_EQ(sweepCommand(reg, {"square", "--set", "x=1,99"}, out, err, inProcess(&calls)), 2);
  EXPECT_EQ(calls.load(), 0);
  EXPECT_NE(err.str().find("x"), std::string::npos) << err.str();
  EXPECT_EQ(sweepCommand(reg, {"square", "--seeds", "0"}, out, err, inProcess(&calls)), 2);
  EXPECT_EQ(sweepCommand(reg, {"nope"}, out, err, inProcess(&calls)), 2);
  EXPECT_EQ(calls.load(), 0);
}

TEST(CliTest, HelpListsParameters) {
  Result r = run({"help", "square"});
  EXPECT_EQ(r.code, 0);
  EXPECT_NE(r.out.find("x  number in [-10, 10]"), std::string::npos) << r.out;
}

}  // namespace
}  // namespace umanip
