// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/pigcs/GcsProbe.h"

#include <algorithm>
#include <cctype>
#include <fstream>

#include "devices/pigcs/GcsClient.h"

namespace umanip::pigcs {

namespace fs = std::filesystem;

namespace {

std::string readLineOf(const fs::path& file) {
  std::ifstream in(file);
  std::string s;
  std::getline(in, s);
  return s;
}

Expected<std::string> identify(Expected<std::unique_ptr<GcsTransport>> t,
                               std::chrono::milliseconds timeout) {
  if (!t) {
    return t.error();
  }
  GcsClient client(std::move(*t), timeout);
  auto idn = client.query("*IDN?");
  if (!idn) {
    return idn.error();
  }
  std::string line;
  for (const auto& l : *idn) {
    line += (line.empty() ? "" : " ") + l;
  }
  return line;
}

}  // namespace

std::vector<SerialPortInfo> listSerialPorts(const fs::path& sys_root) {
  std::vector<SerialPortInfo> out;
  std::error_code ec;
  const fs::path cls = sys_root / "class" / "tty";
  for (const auto& e : fs::directory_iterator(cls, ec)) {
    const fs::path dev_link = e.path() / "device";
    if (!fs::exists(dev_link, ec)) {
      continue;  // virtual terminals, ptys: no device
    }
    const fs::path subsystem = fs::read_symlink(dev_link / "subsystem", ec);
    if (!ec && subsystem.filename() == "platform") {
      continue;  // a legacy port's placeholder: no UART behind it
    }
    SerialPortInfo p;
    p.device = "/dev/" + e.path().filename().string();
    const fs::path driver = fs::read_symlink(dev_link / "driver", ec);
    p.driver = ec ? std::string() : driver.filename().string();
    // The USB device is the first ancestor with an idVendor (port -> interface -> device).
    fs::path at = fs::canonical(dev_link, ec);
    for (int up = 0; !ec && up < 5 && !at.empty() && at != at.root_path(); ++up) {
      if (fs::exists(at / "idVendor")) {
        p.usb_vendor_id = readLineOf(at / "idVendor");
        p.usb_product_id = readLineOf(at / "idProduct");
        p.manufacturer = readLineOf(at / "manufacturer");
        p.product = readLineOf(at / "product");
        break;
      }
      at = at.parent_path();
    }
    p.in_use = deviceInUse(p.device);
    out.push_back(p);
  }
  std::sort(out.begin(), out.end(),
            [](const SerialPortInfo& a, const SerialPortInfo& b) { return a.device < b.device; });
  return out;
}

bool deviceInUse(const std::string& device) {
  std::error_code ec;
  const fs::path target = fs::weakly_canonical(device, ec);
  for (const auto& proc : fs::directory_iterator("/proc", ec)) {
    const std::string pid = proc.path().filename().string();
    if (pid.empty() || !std::all_of(pid.begin(), pid.end(),
                                    [](unsigned char c) { return std::isdigit(c) != 0; })) {
      continue;
    }
    std::error_code fd_ec;
    for (const auto& fd : fs::directory_iterator(proc.path() / "fd", fd_ec)) {
      std::error_code link_ec;
      const fs::path l = fs::read_symlink(fd.path(), link_ec);
      if (!link_ec && (l == target || l == fs::path(device))) {
        return true;
      }
    }
  }
  return false;
}

Expected<std::string> identifyTcp(const std::string& host, int port,
                                  std::chrono::milliseconds timeout) {
  return identify(connectTcp(host, port, timeout), timeout);
}

Expected<std::string> identifySerial(const std::string& device, int baud,
                                     std::chrono::milliseconds timeout) {
  return identify(openSerial(device, baud, timeout), timeout);
}

}  // namespace umanip::pigcs
