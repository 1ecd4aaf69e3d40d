// SPDX-License-Identifier: GPL-3.0-or-later
// A decimal-comma numeric locale for tests that check numbers are written without the locale
// (GCS commands, CSV samples): what a German desktop gives every Qt program.
#pragma once

#include <clocale>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>
#include <stdlib.h>
#include <string>
#include <sys/wait.h>

namespace umanip::testing {

/// LC_NUMERIC = de_DE.UTF-8 (decimal comma) for its lifetime, as QApplication's
/// setlocale(LC_ALL, "") makes it on a German desktop: the installed locale if there is one,
/// else one made with localedef into a temporary LOCPATH (a fresh Debian 12 has the `locales`
/// sources but no de_DE generated). error() says why neither worked. Create it before any thread
/// of the test starts and destroy it after they end: setlocale is process-wide.
class CommaDecimalLocale {
 public:
  CommaDecimalLocale() {
    if (use()) {
      return;
    }
    if (const char* old = std::getenv("LOCPATH")) {
      m_old_locpath = old;
    }
    std::string tmpl = (std::filesystem::temp_directory_path() / "umanip-locale-XXXXXX").string();
    if (!::mkdtemp(tmpl.data())) {
      m_error = "cannot create a temporary directory for the locale: " + tmpl;
      return;
    }
    m_dir = tmpl;
    const std::filesystem::path log = m_dir / "localedef.log";
    const std::string cmd = "localedef -i de_DE -f UTF-8 '" + (m_dir / kName).string() + "' >'" +
                            log.string() + "' 2>&1";
    const int rc = std::system(cmd.c_str());  // exit 1: warnings only, the locale is written
    ::setenv("LOCPATH", m_dir.c_str(), 1);
    m_set_locpath = true;
    if (use()) {
      return;
    }
    std::ifstream in(log);
    std::stringstream text;
    text << in.rdbuf();
    std::string out = text.str();
    while (!out.empty() && out.back() == '\n') {
      out.pop_back();
    }
    m_error = "cannot make the de_DE.UTF-8 locale this test needs: '" + cmd + "' exited with " +
              std::to_string(WIFEXITED(rc) ? WEXITSTATUS(rc) : rc) + " (" + out +
              "); localedef needs the Debian package 'locales' (./dev deps installs it)";
  }
  ~CommaDecimalLocale() {
    std::setlocale(LC_NUMERIC, "C");
    if (m_set_locpath) {
      if (m_old_locpath) {
        ::setenv("LOCPATH", m_old_locpath->c_str(), 1);
      } else {
        ::unsetenv("LOCPATH");
      }
    }
    if (!m_dir.empty()) {
      std::error_code ec;
      std::filesystem::remove_all(m_dir, ec);
    }
  }
  CommaDecimalLocale(const CommaDecimalLocale&) = delete;
  CommaDecimalLocale& operator=(const CommaDecimalLocale&) = delete;

  /// "" when the locale is in effect.
  const std::string& error() const { return m_error; }

 private:
  static constexpr const char* kName = "de_DE.UTF-8";
  static bool use() {
    return std::setlocale(LC_NUMERIC, kName) && std::localeconv()->decimal_point[0] == ',';
  }
  std::filesystem::path m_dir;
  std::optional<std::string> m_old_locpath;
  bool m_set_locpath = false;
  std::string m_error;
};

}  // namespace umanip::testing
