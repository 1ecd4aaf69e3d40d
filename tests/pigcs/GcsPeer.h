// SPDX-License-Identifier: GPL-3.0-or-later
// A small GCS 2 controller on 127.0.0.1 for the PI driver's tests: a real TCP peer, so the same
// transport and parser run as against a C-884. It answers *IDN?, SAI?, TMN?, TMX?, SVO(?), FRF(?),
// MOV(?), POS?, ONT?, VEL(?), HLT, STP, ERR? and the single bytes #5, #7, #24; it keeps PI's error
// rules (ERR? resets; MOV without reference = 5, outside travel = 7, unknown command = 2, a
// malformed number = 1; a line with an error is not executed at all) and moves each axis toward its
// target at VEL in wall-clock time. Fault injection: silence (no answers), disconnect, and a
// controller error code on the next line of a command (failNext). Every public call is
// thread-safe (one mutex), so a test's simulated camera may read the positions while the peer
// serves its client.
#pragma once

#include <arpa/inet.h>
#include <atomic>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <mutex>
#include <netinet/in.h>
#include <poll.h>
#include <sstream>
#include <string>
#include <sys/socket.h>
#include <thread>
#include <unistd.h>
#include <vector>

namespace umanip::pigcs::test {

class GcsPeer {
 public:
  struct Axis {
    double pos = 7.5, target = 7.5, vel = 1.5, min = 0.0, max = 15.0;  // mm, mm/s
    bool servo = false, referenced = false;
  };

  GcsPeer() {
    m_listen = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    int one = 1;
    ::setsockopt(m_listen, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = 0;  // any free port
    ::bind(m_listen, reinterpret_cast<sockaddr*>(&a), sizeof a);
    ::listen(m_listen, 1);
    socklen_t len = sizeof a;
    ::getsockname(m_listen, reinterpret_cast<sockaddr*>(&a), &len);
    m_port = ntohs(a.sin_port);
    for (const char* id : {"1", "2", "3"}) {
      m_axes[id] = Axis{};
    }
    m_thread = std::thread([this] { serve(); });
  }
  ~GcsPeer() {
    m_stop = true;
    m_thread.join();
    ::close(m_listen);
  }

  int port() const { return m_port; }
  void setSilent(bool s) { m_silent = s; }
  /// Error injection: the next line whose command is `command` ("MOV", "VEL", "FRF") is not
  /// executed and sets the controller's error to `code` (5 not referenced, 7 out of limits, 10
  /// stopped, 1 parameter syntax, ...), as a controller refusing it would.
  void failNext(const std::string& command, int code) {
    std::lock_guard l(m_mutex);
    m_fail_command = command;
    m_fail_code = code;
  }
  void disconnect() { m_drop = true; }
  void setReferenced(bool r) {
    std::lock_guard l(m_mutex);
    for (auto& [_, a] : m_axes) {
      a.referenced = r;
    }
  }
  Axis axis(const std::string& id) {
    std::lock_guard l(m_mutex);
    advance();
    return m_axes.at(id);
  }
  /// Every axis's position now (mm, by id), all read at one instant under the peer's lock: any
  /// thread. A simulated camera renders from it (the peer is the truth of where the stage is).
  std::map<std::string, double> positionsMm() {
    std::lock_guard l(m_mutex);
    advance();
    std::map<std::string, double> out;
    for (const auto& [id, a] : m_axes) {
      out[id] = a.pos;
    }
    return out;
  }
  std::vector<std::string> log() {
    std::lock_guard l(m_mutex);
    return m_log;
  }

 private:
  void advance() {
    auto now = std::chrono::steady_clock::now();
    double dt = std::chrono::duration<double>(now - m_last).count();
    m_last = now;
    for (auto& [_, a] : m_axes) {
      double d = a.target - a.pos;
      double step = a.vel * dt;
      a.pos = std::abs(d) <= step ? a.target : a.pos + (d > 0 ? step : -step);
    }
  }

  /// Locale-independent both ways, like a controller: the tests may run under LC_NUMERIC=de_DE.
  static std::string num(double v) {
    char b[400];
    return std::string(b, std::to_chars(b, b + sizeof b, v, std::chars_format::fixed, 6).ptr);
  }
  static bool parseNum(const std::string& s, double& v) {
    auto res = std::from_chars(s.data(), s.data() + s.size(), v);
    return res.ec == std::errc() && res.ptr == s.data() + s.size();
  }

  /// Answer lines joined with PI's continuation rule.
  static std::string answer(const std::vector<std::string>& lines) {
    std::string s;
    for (std::size_t i = 0; i < lines.size(); ++i) {
      s += lines[i] + (i + 1 < lines.size() ? " \n" : "\n");
    }
    return s;
  }

  std::string handle(const std::string& line) {
    std::lock_guard l(m_mutex);
    advance();
    m_log.push_back(line);
    std::istringstream in(line);
    std::string cmd;
    in >> cmd;
    std::vector<std::string> args;
    for (std::string a; in >> a;) {
      args.push_back(a);
    }
    if (!m_fail_command.empty() && cmd == m_fail_command) {
      m_fail_command.clear();
      m_err = m_fail_code;
      return {};
    }
    auto perAxis = [&](auto&& f) {
      std::vector<std::string> out;
      std::vector<std::string> ids = args;
      if (ids.empty()) {
        ids = {"1", "2", "3"};
      }
      for (const auto& id : ids) {
        if (!m_axes.count(id)) {
          m_err = 15;
          return std::string();
        }
        out.push_back(id + "=" + f(m_axes.at(id)));
      }
      return answer(out);
    };
    // Pairs "id value" for set commands; a bad pair fails the whole line (nothing executed).
    auto pairs = [&](std::vector<std::pair<Axis*, double>>& out) {
      if (args.empty() || args.size() % 2) {
        m_err = 24;
        return false;
      }
      for (std::size_t i = 0; i < args.size(); i += 2) {
        if (!m_axes.count(args[i])) {
          m_err = 15;
          return false;
        }
        double v = 0.0;
        if (!parseNum(args[i + 1], v)) {
          m_err = 1;  // parameter syntax error ("7,5" is not a number)
          return false;
        }
        out.push_back({&m_axes.at(args[i]), v});
      }
      return true;
    };
    if (cmd == "*IDN?") {
      return "(c)2026 MicroManip test peer, C-884.DB, 0, 1.0\n";
    }
    if (cmd == "ERR?") {
      int e = m_err;
      m_err = 0;
      return std::to_string(e) + "\n";
    }
    if (cmd == "SAI?") {
      return answer({"1", "2", "3"});
    }
    if (cmd == "TMN?") {
      return perAxis([](Axis& a) { return num(a.min); });
    }
    if (cmd == "TMX?") {
      return perAxis([](Axis& a) { return num(a.max); });
    }
    if (cmd == "POS?") {
      return perAxis([](Axis& a) { return num(a.pos); });
    }
    if (cmd == "MOV?") {
      return perAxis([](Axis& a) { return num(a.target); });
    }
    if (cmd == "VEL?") {
      return perAxis([](Axis& a) { return num(a.vel); });
    }
    if (cmd == "ONT?") {
      return perAxis([](Axis& a) { return std::string(a.pos == a.target ? "1" : "0"); });
    }
    if (cmd == "FRF?") {
      return perAxis([](Axis& a) { return std::string(a.referenced ? "1" : "0"); });
    }
    if (cmd == "SVO?") {
      return perAxis([](Axis& a) { return std::string(a.servo ? "1" : "0"); });
    }
    std::vector<std::pair<Axis*, double>> p;
    if (cmd == "SVO") {
      if (pairs(p)) {
        for (auto& [a, v] : p) {
          a->servo = v != 0.0;
        }
      }
      return {};
    }
    if (cmd == "VEL") {
      if (pairs(p)) {
        for (auto& [a, v] : p) {
          if (v <= 0.0) {
            m_err = 8;
            return {};
          }
        }
        for (auto& [a, v] : p) {
          a->vel = v;
        }
      }
      return {};
    }
    if (cmd == "MOV") {
      if (pairs(p)) {
        for (auto& [a, v] : p) {
          if (!a->referenced || !a->servo) {
            m_err = 5;
            return {};
          }
          if (v < a->min || v > a->max) {
            m_err = 7;
            return {};
          }
        }
        for (auto& [a, v] : p) {
          a->target = v;
        }
      }
      return {};
    }
    if (cmd == "FRF") {
      for (auto& [_, a] : m_axes) {
        a.referenced = true;
        a.pos = a.target = 7.5;
      }
      return {};
    }
    if (cmd == "HLT" || cmd == "STP") {
      for (auto& [_, a] : m_axes) {
        if (a.pos != a.target) {
          m_err = 10;
        }
        a.target = a.pos;
      }
      return {};
    }
    m_err = 2;
    return {};
  }

  std::string handleChar(char c) {
    std::lock_guard l(m_mutex);
    advance();
    m_log.push_back("#" + std::to_string(static_cast<int>(c)));
    if (c == 24) {
      for (auto& [_, a] : m_axes) {
        a.target = a.pos;
      }
      m_err = 10;
      return {};
    }
    if (c == 7) {
      return std::string(1, static_cast<char>(0xB1)) + "\n";
    }
    if (c == 5) {
      int mask = 0, bit = 1;
      for (auto& [_, a] : m_axes) {
        mask |= a.pos != a.target ? bit : 0;
        bit <<= 1;
      }
      char b[8];
      std::snprintf(b, sizeof b, "%X\n", mask);
      return b;
    }
    return {};
  }

  void serve() {
    int fd = -1;
    std::string buf;
    while (!m_stop) {
      if (fd < 0) {
        pollfd p{m_listen, POLLIN, 0};
        if (::poll(&p, 1, 20) > 0) {
          fd = ::accept4(m_listen, nullptr, nullptr, SOCK_CLOEXEC);
        }
        continue;
      }
      if (m_drop) {
        ::close(fd);
        fd = -1;
        m_drop = false;
        continue;
      }
      pollfd p{fd, POLLIN, 0};
      if (::poll(&p, 1, 20) <= 0) {
        continue;
      }
      char tmp[512];
      ssize_t n = ::read(fd, tmp, sizeof tmp);
      if (n <= 0) {
        ::close(fd);
        fd = -1;
        continue;
      }
      buf.append(tmp, static_cast<std::size_t>(n));
      std::string out;
      for (;;) {
        if (!buf.empty() && (buf[0] == 24 || buf[0] == 5 || buf[0] == 7)) {
          out += handleChar(buf[0]);
          buf.erase(0, 1);
          continue;
        }
        auto nl = buf.find('\n');
        if (nl == std::string::npos) {
          break;
        }
        out += handle(buf.substr(0, nl));
        buf.erase(0, nl + 1);
      }
      if (!m_silent && !out.empty()) {
        (void)!::write(fd, out.data(), out.size());
      }
    }
    if (fd >= 0) {
      ::close(fd);
    }
  }

  int m_listen = -1;
  int m_port = 0;
  std::thread m_thread;
  std::atomic<bool> m_stop{false}, m_silent{false}, m_drop{false};
  std::mutex m_mutex;
  std::map<std::string, Axis> m_axes;
  std::vector<std::string> m_log;
  int m_err = 0;
  std::string m_fail_command;
  int m_fail_code = 0;
  std::chrono::steady_clock::time_point m_last = std::chrono::steady_clock::now();
};

}  // namespace umanip::pigcs::test
