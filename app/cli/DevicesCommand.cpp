// SPDX-License-Identifier: GPL-3.0-or-later
// micromanip-cli devices: what is attached, before any config is written. One line per thing found:
//   camera  <protocol> <id> <vendor> <model> <serial> [<address>]    every Aravis camera
//   serial  <device> <driver> [usb <vendor>:<product> <manufacturer> <product>] [in use]
//   pi      <where> <the controller's *IDN? answer>                 every PI controller that
//   answers
// or one JSON object with --json. PI controllers are looked for on every serial port (not on one
// another program has open) and on each --probe-tcp HOST[:PORT] (port 50000 by default): each
// probe sends *IDN? and nothing else, all run at once, and each waits at most --timeout-ms. Camera
// discovery is Aravis's (GigE Vision broadcasts on every network interface); --camera-interfaces
// picks the interfaces, --no-cameras skips it. Exit 0, or 2 on bad usage.
#include <future>
#include <ostream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "app/cli/Cli.h"
#include "app/session/ExitCodes.h"
#include "devices/pigcs/GcsProbe.h"
#ifdef UMANIP_WITH_ARAVIS
#include "devices/aravis/AravisCamera.h"
#endif

namespace umanip {

namespace {

int usage(std::ostream& err, const std::string& msg) {
  err << "micromanip-cli devices: " << msg << '\n';
  return kExitUsage;
}

/// "HOST[:PORT]" -> host, port (50000 by default).
bool parseHostPort(const std::string& s, std::string& host, int& port) {
  const auto colon = s.rfind(':');
  host = colon == std::string::npos ? s : s.substr(0, colon);
  port = 50000;
  if (colon != std::string::npos) {
    try {
      std::size_t used = 0;
      port = std::stoi(s.substr(colon + 1), &used);
      if (used != s.size() - colon - 1) {
        return false;
      }
    } catch (const std::exception&) {
      return false;
    }
  }
  return !host.empty() && port > 0 && port < 65536;
}

std::vector<std::string> splitComma(const std::string& s) {
  std::vector<std::string> out;
  std::size_t start = 0;
  while (start <= s.size()) {
    const auto c = s.find(',', start);
    const std::string part =
        s.substr(start, c == std::string::npos ? std::string::npos : c - start);
    if (!part.empty()) {
      out.push_back(part);
    }
    if (c == std::string::npos) {
      break;
    }
    start = c + 1;
  }
  return out;
}

struct Probe {
  std::string where;  ///< "/dev/ttyUSB0" or "tcp:host:port"
  std::future<Expected<std::string>> answer;
};

}  // namespace

int devicesCommand(const std::vector<std::string>& args, const CliEnvironment& /*env*/,
                   std::ostream& out, std::ostream& err) {
  bool json = false, cameras = true, probe_serial = true;
  std::vector<std::string> interfaces;
  std::vector<std::pair<std::string, int>> tcp;
  std::vector<std::string> extra_serial;
  int baud = 115200;
  int timeout_ms = 500;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool takes_value = a == "--probe-tcp" || a == "--camera-interfaces" || a == "--baud" ||
                             a == "--timeout-ms" || a == "--serial";
    if (takes_value && i + 1 >= args.size()) {
      return usage(err, a + " needs a value");
    }
    if (a == "--json") {
      json = true;
    } else if (a == "--no-cameras") {
      cameras = false;
    } else if (a == "--no-probe-serial") {
      probe_serial = false;
    } else if (a == "--probe-tcp") {
      std::string host;
      int port = 0;
      if (!parseHostPort(args[++i], host, port)) {
        return usage(err, "--probe-tcp " + args[i] + ": expected HOST or HOST:PORT (1..65535)");
      }
      tcp.emplace_back(host, port);
    } else if (a == "--serial") {
      extra_serial.push_back(args[++i]);
    } else if (a == "--camera-interfaces") {
      interfaces = splitComma(args[++i]);
      for (const auto& n : interfaces) {
        if (n != "GigEVision" && n != "USB3Vision" && n != "Fake") {
          return usage(err, "--camera-interfaces: '" + n +
                                "' is not an Aravis interface (GigEVision, USB3Vision, Fake)");
        }
      }
    } else if (a == "--baud" || a == "--timeout-ms") {
      int v = 0;
      try {
        std::size_t used = 0;
        v = std::stoi(args[++i], &used);
        if (used != args[i].size()) {
          v = -1;
        }
      } catch (const std::exception&) {
        v = -1;
      }
      if (a == "--baud" && v <= 0) {
        return usage(err, "--baud " + args[i] + ": expected a positive integer");
      }
      if (a == "--timeout-ms" && (v < 50 || v > 10000)) {
        return usage(err, "--timeout-ms " + args[i] + ": expected an integer in [50, 10000]");
      }
      (a == "--baud" ? baud : timeout_ms) = v;
    } else if (a == "--help" || a == "-h") {
      out << "usage: micromanip-cli devices [--json] [--probe-tcp HOST[:PORT]]... [--serial "
             "DEV]...\n"
             "       [--no-probe-serial] [--baud N] [--timeout-ms MS] [--no-cameras]\n"
             "       [--camera-interfaces GigEVision,USB3Vision,Fake]\n"
             "Probes send *IDN? only (never a motion command), each bounded by --timeout-ms.\n";
      return kExitRan;
    } else {
      return usage(err, "unexpected argument '" + a + "'");
    }
  }

  // Start every probe at once: the look-up takes one timeout, not one per port.
  const auto timeout = std::chrono::milliseconds(timeout_ms);
  std::vector<pigcs::SerialPortInfo> ports = pigcs::listSerialPorts();
  for (const auto& d : extra_serial) {
    pigcs::SerialPortInfo p;
    p.device = d;
    p.in_use = pigcs::deviceInUse(d);
    ports.push_back(p);
  }
  std::vector<Probe> probes;
  const std::size_t listed = ports.size() - extra_serial.size();
  for (std::size_t k = 0; k < ports.size(); ++k) {
    // The ports found are probed unless --no-probe-serial; a port named with --serial always.
    const auto& p = ports[k];
    if (!p.in_use && (probe_serial || k >= listed)) {
      probes.push_back({p.device, std::async(std::launch::async, pigcs::identifySerial, p.device,
                                             baud, timeout)});
    }
  }
  for (const auto& [host, port] : tcp) {
    probes.push_back({"tcp:" + host + ":" + std::to_string(port),
                      std::async(std::launch::async, pigcs::identifyTcp, host, port, timeout)});
  }

  nlohmann::json j = {{"cameras", nlohmann::json::array()},
                      {"serial_ports", nlohmann::json::array()},
                      {"pi_controllers", nlohmann::json::array()},
                      {"not_answering", nlohmann::json::array()}};
  std::vector<std::string> lines;
#ifdef UMANIP_WITH_ARAVIS
  if (cameras) {
    for (const auto& c : aravis::listCameras(interfaces)) {
      j["cameras"].push_back({{"id", c.id},
                              {"protocol", c.protocol},
                              {"vendor", c.vendor},
                              {"model", c.model},
                              {"serial", c.serial},
                              {"address", c.address},
                              {"physical_id", c.physical_id}});
      lines.push_back("camera  " + c.protocol + "  " + c.id + "  " + c.vendor + "  " + c.model +
                      "  " + c.serial + (c.address.empty() ? "" : "  " + c.address));
    }
  }
#else
  if (cameras) {
    err << "micromanip-cli devices: this build has no Aravis: cameras are not looked for\n";
  }
#endif
  for (const auto& p : ports) {
    nlohmann::json pj = {{"device", p.device}, {"driver", p.driver}, {"in_use", p.in_use}};
    std::string line = "serial  " + p.device + (p.driver.empty() ? "" : "  " + p.driver);
    if (!p.usb_vendor_id.empty()) {
      pj["usb_vendor_id"] = p.usb_vendor_id;
      pj["usb_product_id"] = p.usb_product_id;
      pj["manufacturer"] = p.manufacturer;
      pj["product"] = p.product;
      line += "  usb " + p.usb_vendor_id + ":" + p.usb_product_id +
              (p.manufacturer.empty() ? "" : "  " + p.manufacturer) +
              (p.product.empty() ? "" : "  " + p.product);
    }
    if (p.in_use) {
      line += "  (in use: not probed)";
    }
    j["serial_ports"].push_back(pj);
    lines.push_back(line);
  }
  for (auto& p : probes) {
    Expected<std::string> a = p.answer.get();
    if (a) {
      j["pi_controllers"].push_back({{"where", p.where}, {"identification", *a}});
      lines.push_back("pi      " + p.where + "  " + *a);
    } else {
      j["not_answering"].push_back({{"where", p.where}, {"error", a.error().toString()}});
      err << "micromanip-cli devices: no controller answered *IDN? on " << p.where << ": "
          << a.error().message() << '\n';
    }
  }
  if (json) {
    out << j.dump(2) << '\n';
  } else {
    for (const auto& l : lines) {
      out << l << '\n';
    }
  }
  return kExitRan;
}

}  // namespace umanip
