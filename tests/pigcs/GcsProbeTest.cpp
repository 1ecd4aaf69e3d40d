// SPDX-License-Identifier: GPL-3.0-or-later
// Finding PI controllers without moving anything: the serial ports from a sysfs tree (legacy
// placeholders and ptys left out, USB ids read), and *IDN? probes on TCP (the GCS peer) and on a
// serial line (a pseudo-terminal answering like a controller): the answer is the controller's
// identification, nothing but "*IDN?" reaches the controller, and a dead or silent one is an error
// within the probe's timeout.
#include <chrono>
#include <cstdlib>
#include <fcntl.h>
#include <filesystem>
#include <fstream>
#include <poll.h>
#include <thread>
#include <unistd.h>

#include <gtest/gtest.h>

#include "devices/pigcs/GcsProbe.h"
#include "tests/pigcs/GcsPeer.h"

namespace umanip::pigcs {
namespace {

namespace fs = std::filesystem;
using std::chrono::milliseconds;

void put(const fs::path& f, const std::string& text) {
  fs::create_directories(f.parent_path());
  std::ofstream(f) << text << '\n';
}

TEST(GcsProbeTest, SerialPortsComeFromSysfsWithTheirUsbIds) {
  const fs::path root = fs::temp_directory_path() / "umanip-fake-sysfs";
  fs::remove_all(root);
  // A USB serial adapter: /sys/class/tty/ttyUSB0/device -> the port, under its interface, under
  // the USB device that has idVendor.
  const fs::path usbdev = root / "devices/pci0000:00/usb1/1-2";
  const fs::path port = usbdev / "1-2:1.0/ttyUSB0";
  put(usbdev / "idVendor", "1a72");
  put(usbdev / "idProduct", "1007");
  put(usbdev / "manufacturer", "PI");
  put(usbdev / "product", "C-863 Mercury");
  fs::create_directories(port);
  fs::create_directories(root / "bus/usb-serial/drivers/ftdi_sio");
  fs::create_directory_symlink(root / "bus/usb-serial", port / "subsystem");
  fs::create_directory_symlink(root / "bus/usb-serial/drivers/ftdi_sio", port / "driver");
  fs::create_directories(root / "class/tty/ttyUSB0");
  fs::create_directory_symlink(port, root / "class/tty/ttyUSB0/device");
  // A legacy port's platform placeholder, and a virtual terminal without a device.
  const fs::path legacy = root / "devices/platform/serial8250/tty/ttyS0";
  fs::create_directories(legacy);
  fs::create_directories(root / "bus/platform");
  fs::create_directory_symlink(root / "bus/platform", legacy / "subsystem");
  fs::create_directories(root / "class/tty/ttyS0");
  fs::create_directory_symlink(legacy, root / "class/tty/ttyS0/device");
  fs::create_directories(root / "class/tty/tty1");

  const auto ports = listSerialPorts(root);
  ASSERT_EQ(ports.size(), 1u);
  EXPECT_EQ(ports[0].device, "/dev/ttyUSB0");
  EXPECT_EQ(ports[0].driver, "ftdi_sio");
  EXPECT_EQ(ports[0].usb_vendor_id, "1a72");
  EXPECT_EQ(ports[0].usb_product_id, "1007");
  EXPECT_EQ(ports[0].product, "C-863 Mercury");
  fs::remove_all(root);
}

TEST(GcsProbeTest, TcpProbeSendsIdnOnlyAndReturnsTheIdentification) {
  test::GcsPeer peer;
  auto idn = identifyTcp("127.0.0.1", peer.port(), milliseconds(500));
  ASSERT_TRUE(idn) << idn.error().toString();
  EXPECT_NE(idn->find("C-884.DB"), std::string::npos) << *idn;
  EXPECT_EQ(peer.log(), std::vector<std::string>{"*IDN?"});  // no ERR?, no motion, no servo
}

TEST(GcsProbeTest, DeadAndSilentControllersAreErrorsWithinTheTimeout) {
  int port;
  {
    test::GcsPeer gone;
    port = gone.port();
  }
  auto dead = identifyTcp("127.0.0.1", port, milliseconds(300));
  ASSERT_FALSE(dead);
  EXPECT_EQ(dead.error().code(), ErrorCode::NotConnected);
  EXPECT_NE(dead.error().message().find("127.0.0.1:" + std::to_string(port)), std::string::npos);
  test::GcsPeer silent;
  silent.setSilent(true);
  const auto t0 = std::chrono::steady_clock::now();
  auto quiet = identifyTcp("127.0.0.1", silent.port(), milliseconds(300));
  const auto took = std::chrono::steady_clock::now() - t0;
  ASSERT_FALSE(quiet);
  EXPECT_EQ(quiet.error().code(), ErrorCode::Timeout);
  EXPECT_LT(took, std::chrono::seconds(3));  // bounded by the timeout, with a wide margin
}

TEST(GcsProbeTest, SerialProbeOnAPseudoTerminal) {
  const int master = ::posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
  ASSERT_GE(master, 0);
  ASSERT_EQ(::grantpt(master), 0);
  ASSERT_EQ(::unlockpt(master), 0);
  char name[128];
  ASSERT_EQ(::ptsname_r(master, name, sizeof name), 0);
  // The "controller": answers one *IDN? line and records everything it received.
  std::string received;
  std::thread controller([&] {
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
    while (std::chrono::steady_clock::now() < until && received.find('\n') == std::string::npos) {
      pollfd p{master, POLLIN, 0};
      if (::poll(&p, 1, 20) > 0) {
        char b[64];
        const ssize_t n = ::read(master, b, sizeof b);
        if (n > 0) {
          received.append(b, static_cast<std::size_t>(n));
        }
      }
    }
    const std::string answer = "Physik Instrumente, C-863.11, 0123456789, 1.2.3\n";
    (void)!::write(master, answer.data(), answer.size());
  });
  auto idn = identifySerial(name, 115200, milliseconds(2000));
  controller.join();
  ::close(master);
  ASSERT_TRUE(idn) << idn.error().toString();
  EXPECT_EQ(*idn, "Physik Instrumente, C-863.11, 0123456789, 1.2.3");
  EXPECT_EQ(received, "*IDN?\n");
}

}  // namespace
}  // namespace umanip::pigcs
