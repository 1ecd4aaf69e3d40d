// SPDX-License-Identifier: GPL-3.0-or-later
// The layers of DESIGN.md, checked on the sources: every project include of every file under a
// folder must name a folder that folder may depend on (dependencies point down), Qt only in ui/ and
// the window's main, Aravis and GLib only in devices/aravis. This is also the truth firewall made
// mechanical: nothing of the product's loop (core/, app/session, ui/, the window) includes the
// simulator; only the device factory, the experiments and the CLI's simulator tools do.
#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <set>
#include <string>
#include <vector>

#include <gtest/gtest.h>

namespace umanip {
namespace {

namespace fs = std::filesystem;

struct Rule {
  std::string folder;                    ///< relative to the repository root ("core/engine")
  std::vector<std::string> may_include;  ///< include prefixes it may use ("core/perception/")
  bool qt = false;                       ///< may include Qt and QCustomPlot
  bool aravis = false;                   ///< may include Aravis and GLib
};

/// DESIGN.md "Layers", from the bottom up.
const std::vector<Rule>& rules() {
  static const std::vector<Rule> r = {
      {"devices/api", {"devices/api/"}},
      {"devices/sim", {"devices/api/", "devices/sim/"}},
      {"devices/pigcs", {"devices/api/", "devices/pigcs/"}},
      {"devices/aravis", {"devices/api/", "devices/aravis/"}, false, true},
      {"devices/comedi", {"devices/api/", "devices/comedi/"}},
      // Small shared helpers (statistics): the standard library only, usable by every core folder.
      {"core/common", {"core/common/"}},
      {"core/vision", {"devices/api/", "core/common/", "core/vision/"}},
      {"core/control", {"devices/api/", "core/common/", "core/control/"}},
      {"core/calibration", {"devices/api/", "core/common/", "core/calibration/"}},
      {"core/planning", {"devices/api/", "core/common/", "core/planning/"}},
      {"core/estimation",
       {"devices/api/", "core/common/", "core/estimation/", "core/calibration/"}},
      {"core/perception",
       {"devices/api/", "core/common/", "core/perception/", "core/vision/", "core/control/"}},
      // The engine loop links only the device API, control and perception: it knows no task.
      {"core/engine",
       {"devices/api/", "core/common/", "core/engine/", "core/perception/", "core/control/"}},
      {"core/tasks",
       {"devices/api/", "core/common/", "core/tasks/", "core/engine/", "core/perception/",
        "core/vision/", "core/control/", "core/calibration/", "core/estimation/",
        "core/planning/"}},
      // The Session: the product's loop composed from devices/api interfaces; never a backend.
      {"app/session",
       {"devices/api/", "core/", "app/session/", "app/Version.h", "app/GitCommit.h",
        "app/DefaultConfig.h"}},
      // The factory and the whole-file config check; the check reads the session's section
      // through app/session/Config.h.
      {"app/workstation", {"devices/", "app/workstation/", "app/session/Config.h"}},
      {"app/experiments",
       {"devices/", "core/", "app/session/", "app/workstation/", "app/experiments/",
        "app/DefaultConfig.h", "app/Version.h"}},
      {"app/cli",
       {"devices/", "core/", "app/session/", "app/workstation/", "app/experiments/", "app/cli/",
        "app/Version.h", "app/GitCommit.h", "app/DefaultConfig.h"}},
      {"ui", {"devices/api/", "core/", "ui/"}, true},
      // The window's main: the session, the factory and the UI; not the experiments.
      {"app/gui_main.cpp",
       {"devices/api/", "core/", "ui/", "app/session/", "app/workstation/", "app/Version.h"},
       true},
      {"app/cli_main.cpp", {"app/cli/"}},
  };
  return r;
}

struct Include {
  std::string path;
  int line = 0;
  bool angle = false;
};

std::vector<Include> includesOf(const fs::path& file) {
  static const std::regex re(R"re(^\s*#\s*include\s*([<"])([^">]+)[">])re");
  std::vector<Include> out;
  std::ifstream in(file);
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    std::smatch m;
    if (std::regex_search(line, m, re)) {
      out.push_back({m[2].str(), n, m[1].str() == "<"});
    }
  }
  return out;
}

std::vector<fs::path> sourcesUnder(const fs::path& p) {
  std::vector<fs::path> out;
  if (fs::is_regular_file(p)) {
    out.push_back(p);
    return out;
  }
  for (const auto& e : fs::recursive_directory_iterator(p)) {
    const auto ext = e.path().extension();
    if (e.is_regular_file() && (ext == ".h" || ext == ".cpp")) {
      out.push_back(e.path());
    }
  }
  return out;
}

bool startsWith(const std::string& s, const std::string& prefix) {
  return s.compare(0, prefix.size(), prefix) == 0;
}

/// Every include against the rules, for the sources under root; the violations, one a line.
std::vector<std::string> violations(const fs::path& root, std::size_t* files = nullptr) {
  std::vector<std::string> out;
  for (const Rule& rule : rules()) {
    if (!fs::exists(root / rule.folder)) {
      continue;
    }
    for (const fs::path& f : sourcesUnder(root / rule.folder)) {
      if (files) {
        ++*files;
      }
      const std::string rel = fs::relative(f, root).string();
      for (const Include& inc : includesOf(f)) {
        const std::string where = rel + ":" + std::to_string(inc.line) + ": ";
        if (inc.angle) {
          const bool qt = startsWith(inc.path, "Q") || startsWith(inc.path, "qcustomplot");
          const bool aravis = startsWith(inc.path, "arv") || startsWith(inc.path, "glib") ||
                              startsWith(inc.path, "gio");
          if (qt && !rule.qt) {
            out.push_back(where + "<" + inc.path + "> (Qt outside ui/ and the window)");
          }
          if (aravis && !rule.aravis) {
            out.push_back(where + "<" + inc.path + "> (Aravis/GLib outside devices/aravis)");
          }
          continue;
        }
        if (inc.path.find('/') == std::string::npos) {
          continue;  // a generated or same-directory header (ui's moc output)
        }
        const bool allowed =
            std::any_of(rule.may_include.begin(), rule.may_include.end(),
                        [&](const std::string& p) { return startsWith(inc.path, p); });
        if (!allowed) {
          out.push_back(where + "\"" + inc.path + "\" (" + rule.folder + " may not depend on it)");
        }
      }
    }
  }
  return out;
}

TEST(Layering, EveryIncludePointsDown) {
  std::size_t files = 0;
  const auto v = violations(UMANIP_SOURCE_DIR, &files);
  EXPECT_GT(files, 100u);  // the sources were found
  std::string all;
  for (const auto& line : v) {
    all += "\n  " + line;
  }
  EXPECT_TRUE(v.empty()) << v.size() << " include(s) against DESIGN.md's layers:" << all;
}

TEST(Layering, EveryProductFolderHasARule) {
  // A new folder must get its place in the table (and in DESIGN.md) before it is used.
  const fs::path root = UMANIP_SOURCE_DIR;
  std::set<std::string> ruled;
  for (const Rule& r : rules()) {
    ruled.insert(r.folder);
  }
  for (const char* top : {"core", "devices", "app"}) {
    for (const auto& e : fs::directory_iterator(root / top)) {
      const std::string rel = fs::relative(e.path(), root).string();
      if (e.is_directory()) {
        EXPECT_TRUE(ruled.count(rel)) << rel << " has no rule in the layering table";
      } else if (e.path().extension() == ".cpp") {
        EXPECT_TRUE(ruled.count(rel)) << rel << " has no rule in the layering table";
      }
    }
  }
}

TEST(Layering, ItCatchesAViolation) {
  // The checker itself, on a small tree: the engine including the simulator and Qt, the session
  // including a device backend, and one allowed include.
  const fs::path root = fs::temp_directory_path() / "umanip-layering-probe";
  fs::remove_all(root);
  fs::create_directories(root / "core" / "engine");
  fs::create_directories(root / "app" / "session");
  {
    std::ofstream f(root / "core" / "engine" / "Leak.cpp");
    f << "#include \"core/perception/Perception.h\"\n"
         "#include \"devices/sim/SimWorld.h\"\n"
         "  #  include <QWidget>\n";
    std::ofstream g(root / "app" / "session" / "Leak.h");
    g << "#include \"devices/aravis/AravisCamera.h\"\n";
  }
  const auto v = violations(root);
  ASSERT_EQ(v.size(), 3u);
  EXPECT_NE(v[0].find("core/engine/Leak.cpp:2: \"devices/sim/SimWorld.h\""), std::string::npos)
      << v[0];
  EXPECT_NE(v[1].find("core/engine/Leak.cpp:3: <QWidget>"), std::string::npos) << v[1];
  EXPECT_NE(v[2].find("app/session/Leak.h:1:"), std::string::npos) << v[2];
  fs::remove_all(root);
}

}  // namespace
}  // namespace umanip
