// SPDX-License-Identifier: GPL-3.0-or-later
// Finding PI controllers without moving anything: the serial ports this machine has (from sysfs,
// as pyserial's list_ports does: ports whose device is a platform placeholder are not real), and
// whether a GCS controller answers *IDN? on a port or a TCP address. A probe sends *IDN? and
// nothing else (no ERR?, no motion, no servo command), waits at most its timeout, and closes the
// connection: `micromanip-cli devices` runs it on every port at once, so the whole look-up takes
// about one timeout.
#pragma once

#include <chrono>
#include <filesystem>
#include <string>
#include <vector>

#include "devices/api/Status.h"

namespace umanip::pigcs {

struct SerialPortInfo {
  std::string device;                         ///< "/dev/ttyUSB0"
  std::string driver;                         ///< "ftdi_sio", "cdc_acm", "serial"
  std::string usb_vendor_id, usb_product_id;  ///< "1a72" (hex, as lsusb), empty when not USB
  std::string manufacturer, product;          ///< the USB strings, when there are any
  bool in_use = false;  ///< some process has it open (/proc/<pid>/fd): a probe leaves it alone
};

/// The serial ports under sys_root/class/tty ("/sys" on a real system), sorted by device name.
/// Ports without a device, and legacy ports whose device is a platform placeholder (the
/// ttyS0..31 a kernel always creates), are left out.
std::vector<SerialPortInfo> listSerialPorts(const std::filesystem::path& sys_root = "/sys");

/// True when any process (this one included) has `device` open: a scan of /proc/<pid>/fd. Root
/// opens a port another program holds exclusively (TIOCEXCL), so the probe asks first.
bool deviceInUse(const std::string& device);

/// *IDN? on host:port: the controller's identification line, or the error (NotConnected, Timeout)
/// naming the address.
Expected<std::string> identifyTcp(const std::string& host, int port,
                                  std::chrono::milliseconds timeout);
/// *IDN? on a serial port at baud (opened exclusively, released after).
Expected<std::string> identifySerial(const std::string& device, int baud,
                                     std::chrono::milliseconds timeout);

}  // namespace umanip::pigcs
