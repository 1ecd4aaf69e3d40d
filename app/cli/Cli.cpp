// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/cli/Cli.h"

#include <chrono>
#include <cstdio>
#include <iostream>
#include <optional>

#include "app/GitCommit.h"
#include "app/Version.h"
#include "app/cli/Sweep.h"
#include "app/experiments/Experiment.h"
#include "app/session/Config.h"
#include "app/workstation/ConfigCheck.h"
#include "core/engine/RunFolder.h"

namespace umanip {

namespace {

constexpr const char* kDefaultExperiment = "servo-step";

void printHelp(std::ostream& out) {
  out << "usage: micromanip-cli COMMAND [options]\n"
         "  --version            print the version\n"
         "  list                 print the experiments this build knows, one per line\n"
         "  run [EXPERIMENT] [--config FILE] [--seed N] [--set key=value]... [--out DIR] "
         "[--overwrite] [--json]\n"
         "                       run an experiment on the configured workstation (simulated by\n"
         "                       default) and print one JSON object with its metrics; --out DIR\n"
         "                       records the run there (refused if DIR holds a run, unless\n"
         "                       --overwrite)\n"
         "  help EXPERIMENT      the parameters of an experiment\n"
         "  sweep EXPERIMENT [--seeds N | --seed-list A,B] [--set key=v1,v2,...]... [--jobs J]\n"
         "        [--config FILE] [--json] [--out DIR]\n"
         "                       the experiment over every combination and seed, in parallel:\n"
         "                       the min, median and max of every metric, and every failed run\n";
  for (const auto& c : extraCliCommands()) {
    out << "  " << c.name << std::string(c.name.size() < 21 ? 21 - c.name.size() : 1, ' ') << c.help
        << '\n';
  }
  out << "config: --config FILE (merged over the built-in simulated workstation), else "
         "/etc/micromanip/workstation.json then ~/.config/micromanip/workstation.json\n"
         "exit codes: 0 ran, 2 bad usage or config, 3 device fault, 4 safety stop\n";
}

struct RunArgs {
  std::string experiment;
  std::optional<std::string> config;
  std::uint64_t seed = 1;
  std::vector<std::string> sets;
  std::optional<std::string> out;
  bool overwrite = false;
  bool compact = false;
};

/// "--name=value" as the two arguments "--name" "value" (the window takes both forms too).
std::vector<std::string> splitOptionValues(const std::vector<std::string>& args) {
  std::vector<std::string> out;
  for (const std::string& a : args) {
    const auto eq = a.find('=');
    if (a.rfind("--", 0) == 0 && eq != std::string::npos && eq > 2) {
      out.push_back(a.substr(0, eq));
      out.push_back(a.substr(eq + 1));
    } else {
      out.push_back(a);
    }
  }
  return out;
}

int usageError(std::ostream& err, const std::string& msg) {
  err << "micromanip-cli: " << msg << '\n';
  return kExitUsage;
}

/// Throttled progress line on stderr: at most every 0.5 s of wall time, and at 100 %.
class ProgressPrinter {
 public:
  ProgressPrinter(std::ostream& err, std::string name) : m_err(err), m_name(std::move(name)) {}
  void operator()(double fraction, const std::string& note) {
    auto now = std::chrono::steady_clock::now();
    bool done = fraction >= 1.0;
    if (!done && now - m_last < std::chrono::milliseconds(500)) {
      return;
    }
    m_last = now;
    int pct = static_cast<int>(fraction * 100.0 + 0.5);
    m_err << "[" << m_name << "] " << pct << "% " << note << '\n';
    m_err.flush();
  }

 private:
  std::ostream& m_err;
  std::string m_name;
  std::chrono::steady_clock::time_point m_last{};
};

int cmdRun(const ExperimentRegistry& registry, const std::vector<std::string>& args,
           const CliEnvironment& env, std::ostream& out, std::ostream& err) {
  RunArgs ra;
  for (std::size_t i = 1; i < args.size(); ++i) {
    const std::string& a = args[i];
    auto value = [&](const char* flag) -> std::optional<std::string> {
      if (i + 1 >= args.size()) {
        return std::nullopt;
      }
      (void)flag;
      return args[++i];
    };
    if (a == "--config" || a == "--seed" || a == "--set" || a == "--out") {
      auto v = value(a.c_str());
      if (!v) {
        return usageError(err, a + " needs a value");
      }
      if (a == "--config") {
        ra.config = *v;
      } else if (a == "--out") {
        ra.out = *v;
      } else if (a == "--set") {
        ra.sets.push_back(*v);
      } else {
        auto s = parseSeed(*v);
        if (!s) {
          return usageError(err, s.error().message());
        }
        ra.seed = *s;
      }
    } else if (a == "--json") {
      ra.compact = true;
    } else if (a == "--overwrite") {
      ra.overwrite = true;
    } else if (!a.empty() && a[0] == '-') {
      return usageError(err, "unknown option '" + a + "' (try micromanip-cli help)");
    } else if (ra.experiment.empty()) {
      ra.experiment = a;
    } else {
      return usageError(err, "unexpected argument '" + a + "'");
    }
  }
  if (ra.experiment.empty()) {
    ra.experiment = defaultExperimentName(registry);
    if (ra.experiment.empty()) {
      return usageError(err, "no experiment is available in this build yet; nothing to run");
    }
    err << "micromanip-cli: no experiment named, running the default '" << ra.experiment << "'\n";
  }
  const Experiment* exp = registry.find(ra.experiment);
  if (!exp) {
    std::string known;
    for (const auto& e : registry.all()) {
      known += (known.empty() ? "" : ", ") + e.name;
    }
    return usageError(err, "unknown experiment '" + ra.experiment +
                               "' (known: " + (known.empty() ? "none" : known) + ")");
  }

  // The whole config is checked before the experiment overrides anything of it.
  Expected<nlohmann::json> config = loadCliConfig(ra.config, env);
  if (!config) {
    return usageError(err, config.error().message());
  }
  Expected<Params> params = parseParams(exp->params, ra.sets);
  if (!params) {
    return usageError(err, params.error().message());
  }
  if (exp->validate) {
    if (Status s = exp->validate(*params, *config); !s) {
      return usageError(err, s.message());
    }
  }

  std::unique_ptr<RunFolder> folder;
  if (ra.out) {
    auto f = RunFolder::create(
        *ra.out, ra.overwrite ? RunFolder::IfHoldsRun::Overwrite : RunFolder::IfHoldsRun::Refuse);
    if (!f) {
      return usageError(err, f.error().message());
    }
    folder = std::move(*f);
    nlohmann::json effective = {
        {"program", "micromanip-cli"}, {"version", kVersion}, {"git_commit", kGitCommit},
        {"experiment", exp->name},     {"seed", ra.seed},     {"params", params->toJson()},
        {"workstation", *config}};
    if (Status s = folder->writeJson("config.json", effective); !s) {
      return usageError(err, s.message());
    }
    (void)folder->appendEvent({{"t_s", 0.0}, {"type", "run_started"}, {"experiment", exp->name}});
  }

  ProgressPrinter printer(err, exp->name);
  ExperimentContext ctx{*config, ra.seed, *params, folder.get(),
                        [&printer](double f, const std::string& n) { printer(f, n); }};
  Expected<ExperimentOutcome> outcome = makeError(ErrorCode::Internal, "not run");
  try {
    outcome = exp->run(ctx);
  } catch (const std::exception& e) {
    outcome = makeError(ErrorCode::Internal, std::string("uncaught exception: ") + e.what());
  }
  if (!outcome) {
    const Status& s = outcome.error();
    if (folder) {
      (void)folder->appendEvent({{"type", "run_failed"},
                                 {"code", std::string(errorCodeName(s.code()))},
                                 {"message", s.message()}});
    }
    err << "micromanip-cli: " << exp->name << ": " << s.toString() << '\n';
    return exitCodeFor(s);
  }
  nlohmann::json result = {{"experiment", exp->name},
                           {"seed", ra.seed},
                           {"params", params->toJson()},
                           {"metrics", outcome->metrics},
                           {"ground_truth", outcome->ground_truth},
                           {"passed", outcome->passed}};
  if (folder) {
    if (Status s = folder->writeJson("result.json", result); !s) {
      err << "micromanip-cli: " << s.message() << '\n';
      return kExitUsage;
    }
    (void)folder->appendEvent({{"type", "run_finished"}, {"passed", outcome->passed}});
  }
  out << (ra.compact ? result.dump() : result.dump(2)) << '\n';
  return kExitRan;
}

}  // namespace

Expected<nlohmann::json> loadCliConfig(const std::optional<std::string>& file,
                                       const CliEnvironment& env) {
  std::optional<std::filesystem::path> path;
  if (file) {
    path = *file;
  }
  return loadCheckedConfig(path, env.config_search);
}

std::string defaultExperimentName(const ExperimentRegistry& registry) {
  if (registry.find(kDefaultExperiment)) {
    return kDefaultExperiment;
  }
  return registry.all().empty() ? std::string() : registry.all().front().name;
}

int runCli(const ExperimentRegistry& registry, const std::vector<std::string>& raw_args,
           std::ostream& out, std::ostream& err, const CliEnvironment& env) {
  const std::vector<std::string> args = splitOptionValues(raw_args);
  if (args.empty() || args[0] == "--help" || args[0] == "-h") {
    printHelp(args.empty() ? err : out);
    return args.empty() ? kExitUsage : kExitRan;
  }
  const std::string& cmd = args[0];
  if (cmd == "--version") {
    out << "micromanip-cli " << kVersion << '\n';
    return kExitRan;
  }
  if (cmd == "list") {
    for (const auto& e : registry.all()) {
      out << e.name << '\n';
    }
    return kExitRan;
  }
  if (cmd == "help") {
    if (args.size() < 2) {
      printHelp(out);
      return kExitRan;
    }
    const Experiment* e = registry.find(args[1]);
    if (!e) {
      return usageError(err, "unknown experiment '" + args[1] + "'");
    }
    out << e->name << ": " << e->summary << "\nparameters (--set key=value):\n"
        << describeParams(e->params);
    return kExitRan;
  }
  if (cmd == "run") {
    return cmdRun(registry, args, env, out, err);
  }
  if (cmd == "sweep") {
    return sweepCommand(registry, std::vector<std::string>(args.begin() + 1, args.end()), out, err,
                        processSweepRunner());
  }
  for (const auto& c : extraCliCommands()) {
    if (c.name == cmd) {
      std::vector<std::string> rest(args.begin() + 1, args.end());
      return c.handler(rest, env, out, err);
    }
  }
  return usageError(err, "unknown command '" + cmd + "' (try micromanip-cli --help)");
}

int runCli(const std::vector<std::string>& args, std::ostream& out, std::ostream& err,
           const CliEnvironment& env) {
  static const ExperimentRegistry registry = [] {
    ExperimentRegistry r;
    registerExperiments(r);
    return r;
  }();
  return runCli(registry, args, out, err, env);
}

}  // namespace umanip
