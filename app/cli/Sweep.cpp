// SPDX-License-Identifier: GPL-3.0-or-later
#include "app/cli/Sweep.h"

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <charconv>
#include <chrono>
#include <cstring>
#include <fcntl.h>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <map>
#include <mutex>
#include <optional>
#include <ostream>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sstream>
#include <sys/wait.h>
#include <thread>
#include <unistd.h>

#include "app/experiments/Experiment.h"
#include "app/session/Config.h"
#include "app/session/ExitCodes.h"
#include "app/session/Params.h"

extern char** environ;

namespace umanip {

namespace fs = std::filesystem;

namespace {

std::vector<std::string> splitList(const std::string& s) {
  std::vector<std::string> out;
  std::size_t start = 0;
  for (;;) {
    const std::size_t comma = s.find(',', start);
    out.push_back(s.substr(start, comma == std::string::npos ? std::string::npos : comma - start));
    if (comma == std::string::npos) {
      return out;
    }
    start = comma + 1;
  }
}

int usage(std::ostream& err, const std::string& msg) {
  err << "micromanip-cli sweep: " << msg << '\n';
  return kExitUsage;
}

std::string describe(const nlohmann::json& run) {
  std::string s = "seed=" + std::to_string(run.value("seed", 0));
  const auto it = run.find("params");
  if (it == run.end() || !it->is_object()) {
    return s;
  }
  for (const auto& [k, v] : it->items()) {
    s += " " + k + "=" + (v.is_string() ? v.get<std::string>() : v.dump());
  }
  return s;
}

std::string number(double v) {
  std::ostringstream o;
  o << std::setprecision(4) << v;
  return o.str();
}

}  // namespace

SweepRunner processSweepRunner() {
  return [](const std::vector<std::string>& run_args) -> SweepRun {
    SweepRun r;
    int out_pipe[2], err_pipe[2];
    if (::pipe2(out_pipe, O_CLOEXEC) != 0 || ::pipe2(err_pipe, O_CLOEXEC) != 0) {
      r.exit_code = kExitFailure;
      r.err = std::string("cannot create a pipe: ") + std::strerror(errno);
      return r;
    }
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_adddup2(&fa, out_pipe[1], STDOUT_FILENO);
    posix_spawn_file_actions_adddup2(&fa, err_pipe[1], STDERR_FILENO);
    std::vector<std::string> argv_s = {"micromanip-cli"};
    argv_s.insert(argv_s.end(), run_args.begin(), run_args.end());
    std::vector<char*> argv;
    for (auto& a : argv_s) {
      argv.push_back(a.data());
    }
    argv.push_back(nullptr);
    pid_t pid = 0;
    const int rc = posix_spawn(&pid, "/proc/self/exe", &fa, nullptr, argv.data(), environ);
    posix_spawn_file_actions_destroy(&fa);
    ::close(out_pipe[1]);
    ::close(err_pipe[1]);
    if (rc != 0) {
      ::close(out_pipe[0]);
      ::close(err_pipe[0]);
      r.exit_code = kExitFailure;
      r.err = std::string("cannot start a run: ") + std::strerror(rc);
      return r;
    }
    // Both pipes drained together, so a run that writes much to one never blocks on the other.
    pollfd fds[2] = {{out_pipe[0], POLLIN, 0}, {err_pipe[0], POLLIN, 0}};
    std::string* sinks[2] = {&r.out, &r.err};
    int open = 2;
    char buf[4096];
    while (open > 0) {
      if (::poll(fds, 2, -1) < 0) {
        if (errno == EINTR) {
          continue;
        }
        break;
      }
      for (int i = 0; i < 2; ++i) {
        if (fds[i].fd >= 0 && (fds[i].revents & (POLLIN | POLLHUP | POLLERR))) {
          const ssize_t n = ::read(fds[i].fd, buf, sizeof buf);
          if (n > 0) {
            sinks[i]->append(buf, static_cast<std::size_t>(n));
          } else if (n == 0 || errno != EINTR) {
            ::close(fds[i].fd);
            fds[i].fd = -1;
            --open;
          }
        }
      }
    }
    int status = 0;
    while (::waitpid(pid, &status, 0) < 0 && errno == EINTR) {
    }
    if (WIFEXITED(status)) {
      r.exit_code = WEXITSTATUS(status);
    } else {
      r.exit_code = kExitFailure;
      r.err +=
          "\nthe run died by signal " + std::to_string(WIFSIGNALED(status) ? WTERMSIG(status) : 0);
    }
    return r;
  };
}

nlohmann::json summarizeSweep(const std::string& experiment, const nlohmann::json& runs) {
  struct Values {
    std::vector<std::pair<double, std::size_t>> v;  // value, run index
    int nulls = 0;
  };
  std::map<std::string, Values> metrics;
  nlohmann::json failed = nlohmann::json::array();
  int passed = 0;
  for (std::size_t i = 0; i < runs.size(); ++i) {
    const nlohmann::json& run = runs[i];
    if (run.value("exit_code", 1) != 0 || !run.contains("result")) {
      failed.push_back({{"seed", run.value("seed", 0)},
                        {"params", run.value("params", nlohmann::json::object())},
                        {"exit_code", run.value("exit_code", 1)},
                        {"reason", run.value("error", std::string("no result"))}});
      continue;
    }
    const nlohmann::json& res = run["result"];
    const bool ok = res.value("passed", false);
    passed += ok ? 1 : 0;
    if (!ok) {
      std::string why = "passed: false";
      if (res.contains("metrics") && res["metrics"].contains("task_failure")) {
        why += " (" + res["metrics"]["task_failure"].get<std::string>() + ")";
      }
      failed.push_back({{"seed", run.value("seed", 0)},
                        {"params", run.value("params", nlohmann::json::object())},
                        {"exit_code", 0},
                        {"reason", why}});
    }
    const auto mit = res.find("metrics");
    if (mit == res.end() || !mit->is_object()) {
      continue;
    }
    for (const auto& [k, v] : mit->items()) {
      if (v.is_number()) {
        metrics[k].v.emplace_back(v.get<double>(), i);
      } else if (v.is_null()) {
        ++metrics[k].nulls;
      }
    }
  }
  nlohmann::json m = nlohmann::json::object();
  for (auto& [k, vals] : metrics) {
    nlohmann::json e = {{"n", vals.v.size()}, {"null", vals.nulls}};
    if (!vals.v.empty()) {
      std::vector<std::pair<double, std::size_t>> s = vals.v;
      std::sort(s.begin(), s.end());
      const std::size_t n = s.size();
      const double median = n % 2 ? s[n / 2].first : 0.5 * (s[n / 2 - 1].first + s[n / 2].first);
      e["min"] = s.front().first;
      e["median"] = median;
      e["max"] = s.back().first;
      e["min_at"] = {{"seed", runs[s.front().second].value("seed", 0)},
                     {"params", runs[s.front().second].value("params", nlohmann::json::object())}};
      e["max_at"] = {{"seed", runs[s.back().second].value("seed", 0)},
                     {"params", runs[s.back().second].value("params", nlohmann::json::object())}};
    }
    m[k] = e;
  }
  return {{"experiment", experiment},
          {"runs", runs.size()},
          {"passed", passed},
          {"metrics", m},
          {"failed", failed}};
}

namespace {

/// The summary of each combination of parameters over its seeds (a README row's worst case).
nlohmann::json summarizeByParams(const std::string& experiment, const nlohmann::json& runs) {
  std::map<std::string, nlohmann::json> groups;
  std::vector<std::string> order;
  for (const auto& r : runs) {
    const std::string key = r.value("params", nlohmann::json::object()).dump();
    if (!groups.count(key)) {
      groups[key] = nlohmann::json::array();
      order.push_back(key);
    }
    groups[key].push_back(r);
  }
  nlohmann::json out = nlohmann::json::array();
  for (const auto& key : order) {
    nlohmann::json s = summarizeSweep(experiment, groups[key]);
    s["params"] = nlohmann::json::parse(key);
    out.push_back(std::move(s));
  }
  return out;
}

void printTable(std::ostream& out, const nlohmann::json& summary) {
  out << std::left << std::setw(34) << "metric" << std::setw(6) << "n" << std::setw(6) << "null"
      << std::setw(12) << "min" << std::setw(12) << "median" << std::setw(12) << "max"
      << "(max at)\n";
  for (const auto& [k, e] : summary["metrics"].items()) {
    out << std::left << std::setw(34) << k << std::setw(6) << e["n"].get<int>() << std::setw(6)
        << e["null"].get<int>();
    if (e.contains("min")) {
      out << std::setw(12) << number(e["min"]) << std::setw(12) << number(e["median"])
          << std::setw(12) << number(e["max"]) << describe(e["max_at"]);
    }
    out << '\n';
  }
}

}  // namespace

int sweepCommand(const ExperimentRegistry& registry, const std::vector<std::string>& args,
                 std::ostream& out, std::ostream& err, const SweepRunner& runner) {
  std::string name;
  std::vector<std::uint64_t> seeds;
  std::vector<std::pair<std::string, std::vector<std::string>>> lists;
  std::optional<std::string> config;
  std::optional<fs::path> out_dir;
  unsigned jobs = std::max(1u, std::thread::hardware_concurrency());
  bool json = false;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    auto value = [&]() -> std::optional<std::string> {
      if (i + 1 >= args.size()) {
        return std::nullopt;
      }
      return args[++i];
    };
    if (a == "--seeds" || a == "--seed-list" || a == "--set" || a == "--config" || a == "--jobs" ||
        a == "--out") {
      auto v = value();
      if (!v) {
        return usage(err, a + " needs a value");
      }
      if (a == "--seeds" || a == "--jobs") {
        auto n = parseSeed(*v);
        if (!n || *n == 0 || *n > 100000) {
          return usage(err, a + " " + *v + ": expected a whole number from 1");
        }
        if (a == "--jobs") {
          jobs = static_cast<unsigned>(*n);
        } else {
          seeds.clear();
          for (std::uint64_t s = 1; s <= *n; ++s) {
            seeds.push_back(s);
          }
        }
      } else if (a == "--seed-list") {
        seeds.clear();
        for (const std::string& s : splitList(*v)) {
          auto n = parseSeed(s);
          if (!n) {
            return usage(err, "--seed-list: " + n.error().message());
          }
          seeds.push_back(*n);
        }
      } else if (a == "--set") {
        const auto eq = v->find('=');
        if (eq == std::string::npos || eq == 0) {
          return usage(err, "--set " + *v + ": expected key=v1,v2,...");
        }
        lists.emplace_back(v->substr(0, eq), splitList(v->substr(eq + 1)));
      } else if (a == "--config") {
        config = *v;
      } else {
        out_dir = *v;
      }
    } else if (a == "--json") {
      json = true;
    } else if (!a.empty() && a[0] == '-') {
      return usage(err, "unknown option '" + a + "'");
    } else if (name.empty()) {
      name = a;
    } else {
      return usage(err, "unexpected argument '" + a + "'");
    }
  }
  if (name.empty()) {
    return usage(err, "name the experiment to sweep (micromanip-cli list)");
  }
  const Experiment* exp = registry.find(name);
  if (!exp) {
    return usage(err, "unknown experiment '" + name + "'");
  }
  if (seeds.empty()) {
    seeds = {1};
  }
  Expected<nlohmann::json> cfg = config ? loadWorkstationConfig(*config)
                                        : Expected<nlohmann::json>(defaultWorkstationConfig());
  if (!cfg) {
    return usage(err, cfg.error().message());
  }
  // Every combination, checked before anything runs.
  std::vector<std::vector<std::string>> combos = {{}};
  for (const auto& [key, values] : lists) {
    std::vector<std::vector<std::string>> next;
    for (const auto& c : combos) {
      for (const std::string& v : values) {
        auto d = c;
        d.push_back(key + "=" + v);
        next.push_back(std::move(d));
      }
    }
    combos = std::move(next);
  }
  struct Job {
    std::uint64_t seed;
    std::vector<std::string> sets;
    nlohmann::json params;
  };
  std::vector<Job> todo;
  for (const auto& c : combos) {
    auto p = parseParams(exp->params, c);
    if (!p) {
      return usage(err, p.error().message());
    }
    if (exp->validate) {
      if (Status s = exp->validate(*p, *cfg); !s) {
        return usage(err, s.message());
      }
    }
    nlohmann::json given = nlohmann::json::object();
    for (const std::string& kv : c) {
      const auto eq = kv.find('=');
      given[kv.substr(0, eq)] = p->toJson()[kv.substr(0, eq)];
    }
    for (std::uint64_t s : seeds) {
      todo.push_back({s, c, given});
    }
  }
  if (out_dir) {
    std::error_code ec;
    fs::create_directories(*out_dir, ec);
    if (ec || fs::exists(*out_dir / "sweep.json")) {
      return usage(err, "--out " + out_dir->string() +
                            (ec ? ": " + ec.message() : ": holds a sweep already"));
    }
  }
  err << "[sweep] " << exp->name << ": " << todo.size() << " runs, " << jobs << " at a time\n";
  nlohmann::json runs = nlohmann::json::array();
  for (const Job& j : todo) {
    runs.push_back({{"seed", j.seed}, {"params", j.params}});
  }
  std::atomic<std::size_t> next{0}, done{0};
  std::mutex report;
  auto work = [&] {
    for (std::size_t k = next++; k < todo.size(); k = next++) {
      const Job& j = todo[k];
      std::vector<std::string> a = {"run", exp->name, "--seed", std::to_string(j.seed), "--json"};
      if (config) {
        a.push_back("--config");
        a.push_back(*config);
      }
      for (const std::string& s : j.sets) {
        a.push_back("--set");
        a.push_back(s);
      }
      if (out_dir) {
        a.push_back("--out");
        a.push_back((*out_dir / ("run-" + std::to_string(k + 1))).string());
      }
      SweepRun r = runner(a);
      nlohmann::json entry = runs[k];
      entry["exit_code"] = r.exit_code;
      if (r.exit_code == 0) {
        try {
          entry["result"] = nlohmann::json::parse(r.out);
        } catch (const nlohmann::json::exception& e) {
          entry["exit_code"] = kExitFailure;
          entry["error"] = std::string("the run's output is not JSON: ") + e.what();
        }
      } else {
        std::string why = r.err;
        while (!why.empty() && (why.back() == '\n' || why.back() == ' ')) {
          why.pop_back();
        }
        const auto nl = why.rfind('\n');
        entry["error"] = nl == std::string::npos ? why : why.substr(nl + 1);
      }
      std::lock_guard lock(report);
      runs[k] = std::move(entry);
      err << "[sweep] " << ++done << "/" << todo.size() << " " << describe(runs[k])
          << (runs[k].value("exit_code", 1) == 0 ? "" : " FAILED") << '\n';
    }
  };
  std::vector<std::thread> pool;
  for (unsigned t = 0; t < std::min<std::size_t>(jobs, todo.size()); ++t) {
    pool.emplace_back(work);
  }
  for (auto& t : pool) {
    t.join();
  }
  nlohmann::json summary = summarizeSweep(exp->name, runs);
  if (combos.size() > 1) {
    summary["by_params"] = summarizeByParams(exp->name, runs);
  }
  if (out_dir) {
    std::ofstream f(*out_dir / "sweep.json");
    f << nlohmann::json({{"summary", summary}, {"runs", runs}}).dump(2) << '\n';
  }
  if (json) {
    out << summary.dump(2) << '\n';
  } else {
    out << exp->name << ": " << summary["passed"] << " of " << summary["runs"] << " runs passed\n";
    if (summary.contains("by_params")) {
      for (const auto& g : summary["by_params"]) {
        std::string head;
        for (const auto& [k, v] : g["params"].items()) {
          head += (head.empty() ? "" : " ") + k + "=" +
                  (v.is_string() ? v.get<std::string>() : v.dump());
        }
        out << "\n" << head << " (" << g["runs"] << " seeds, " << g["passed"] << " passed)\n";
        printTable(out, g);
      }
      out << "\nall runs\n";
    }
    printTable(out, summary);
    for (const auto& f : summary["failed"]) {
      out << "failed: " << describe(f) << ": " << f["reason"].get<std::string>() << '\n';
    }
  }
  return kExitRan;
}

}  // namespace umanip
