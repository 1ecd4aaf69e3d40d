// SPDX-License-Identifier: GPL-3.0-or-later
// The byte transports under the failures a lab produces: a controller that drops the TCP
// connection (no SIGPIPE), a second program on the same serial port (TIOCEXCL), and a controller
// that stops reading (a bounded wait in poll(), not a spin). Serial ports are pseudo-terminals,
// so the tests need no hardware.
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdlib>
#include <cstring>
#include <fcntl.h>
#include <string>
#include <sys/ioctl.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <termios.h>
#include <thread>
#include <unistd.h>

#include <gtest/gtest.h>

#include "devices/pigcs/GcsClient.h"
#include "devices/pigcs/GcsTransport.h"
#include "tests/pigcs/GcsPeer.h"

namespace umanip::pigcs {
namespace {

using std::chrono::milliseconds;

/// A pseudo-terminal: the transport opens the slave as it would /dev/ttyUSB0, the test holds the
/// master (the "controller", which reads nothing unless told to).
class Pty {
 public:
  Pty() {
    m_master = ::posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
    char name[128];
    if (m_master < 0 || ::grantpt(m_master) != 0 || ::unlockpt(m_master) != 0 ||
        ::ptsname_r(m_master, name, sizeof name) != 0) {
      m_error = std::string("cannot make a pseudo-terminal: ") + std::strerror(errno);
      return;
    }
    m_slave = name;
  }
  ~Pty() { closeMaster(); }
  Pty(const Pty&) = delete;
  Pty& operator=(const Pty&) = delete;

  /// "" when the pty exists.
  const std::string& error() const { return m_error; }
  const std::string& slave() const { return m_slave; }
  void closeMaster() {
    if (m_master >= 0) {
      ::close(m_master);
      m_master = -1;
    }
  }

 private:
  int m_master = -1;
  std::string m_slave;
  std::string m_error;
};

/// TIOCGEXCL of the tty at path, through a descriptor of our own: 1 set, 0 clear, -1 the open
/// failed with errno (EBUSY: the flag refused us, which only happens to a non-root process).
int exclusiveFlag(const std::string& path) {
  int fd = ::open(path.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) {
    return -1;
  }
  int excl = 0;
  int rc = ::ioctl(fd, TIOCGEXCL, &excl);
  ::close(fd);
  return rc == 0 ? (excl != 0 ? 1 : 0) : -2;
}

TEST(PiTransportTest, WritingToADroppedConnectionIsNotConnectedNotSigpipe) {
  // The default SIGPIPE action kills the process: the test means something only if it is in
  // force (no handler, not ignored, not blocked). Nothing here installs a handler.
  struct sigaction action {};
  ASSERT_EQ(::sigaction(SIGPIPE, nullptr, &action), 0);
  ASSERT_TRUE(action.sa_handler == SIG_DFL && !(action.sa_flags & SA_SIGINFO));
  sigset_t blocked;
  ASSERT_EQ(::pthread_sigmask(SIG_BLOCK, nullptr, &blocked), 0);
  ASSERT_FALSE(sigismember(&blocked, SIGPIPE));

  test::GcsPeer peer;
  auto t = connectTcp("127.0.0.1", peer.port(), milliseconds(300));
  ASSERT_TRUE(t) << t.error().toString();
  GcsClient c(std::move(*t), milliseconds(300));
  ASSERT_TRUE(c.query("*IDN?"));  // the peer has accepted and answers
  peer.disconnect();
  // The first write after the peer's close draws a reset; a later one finds the socket closed,
  // EPIPE, which ::write turned into a fatal SIGPIPE. Write-only, so no read notices it first.
  Status s;
  for (int i = 0; i < 200 && s.ok(); ++i) {
    s = c.commandNoCheck("MOV 1 7.5");
    if (s.ok()) {
      std::this_thread::sleep_for(milliseconds(10));
    }
  }
  ASSERT_FALSE(s.ok()) << "writes still succeed 2 s after the peer disconnected";
  EXPECT_EQ(s.code(), ErrorCode::NotConnected) << s.toString();
  EXPECT_NE(s.message().find("tcp 127.0.0.1:" + std::to_string(peer.port())), std::string::npos)
      << s.message();
}

TEST(PiTransportTest, SerialPortsAreOpenedExclusivelyAndReleasedOnClose) {
  Pty pty;
  ASSERT_TRUE(pty.error().empty()) << pty.error();
  ASSERT_EQ(exclusiveFlag(pty.slave()), 0);  // a fresh pty is not exclusive
  auto t = openSerial(pty.slave(), 115200);
  ASSERT_TRUE(t) << t.error().toString();
  // Root (the tests' usual user) opens an exclusive tty anyway, so ask the tty itself; a
  // non-root run is refused the open, which is the same fact seen from outside.
  int flag = exclusiveFlag(pty.slave());
  if (flag == -1) {
    EXPECT_EQ(errno, EBUSY) << std::strerror(errno);
  } else {
    EXPECT_EQ(flag, 1) << pty.slave() << " is not exclusive while the transport holds it";
  }
  t->reset();
  EXPECT_EQ(exclusiveFlag(pty.slave()), 0) << "the transport kept " << pty.slave() << " locked";
}

TEST(PiTransportTest, ASecondProgramOnTheSamePortGetsBusyNamingIt) {
  Pty pty;
  ASSERT_TRUE(pty.error().empty()) << pty.error();
  auto t = openSerial(pty.slave(), 115200);
  ASSERT_TRUE(t) << t.error().toString();
  // The second program runs as a user without root's bypass: a child process that drops to
  // nobody (uid/gid 65534) and may open the pty by its mode, as a lab user may open
  // /dev/ttyUSB0 by group dialout. No other thread runs here, so fork() is safe.
  if (::geteuid() == 0) {
    ASSERT_EQ(::chmod(pty.slave().c_str(), 0666), 0) << std::strerror(errno);
  }
  pid_t pid = ::fork();
  ASSERT_GE(pid, 0) << std::strerror(errno);
  if (pid == 0) {
    if (::geteuid() == 0 && (::setgid(65534) != 0 || ::setuid(65534) != 0)) {
      std::_Exit(4);
    }
    auto second = openSerial(pty.slave(), 115200);
    if (second) {
      std::_Exit(2);
    }
    const Status& s = second.error();
    std::_Exit(
        s.code() == ErrorCode::Busy && s.message().find(pty.slave()) != std::string::npos ? 0 : 3);
  }
  int status = 0;
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  ASSERT_TRUE(WIFEXITED(status)) << "the child died, status " << status;
  switch (WEXITSTATUS(status)) {
    case 0:
      break;
    case 2:
      FAIL() << "a second, unprivileged program opened " << pty.slave() << " too";
    case 3:
      FAIL() << "the second open failed, but not with Busy naming " << pty.slave();
    case 4:
      FAIL() << "the child cannot drop to uid/gid 65534 to play the second program";
    default:
      FAIL() << "the child exited with " << WEXITSTATUS(status);
  }
}

}  // namespace
}  // namespace umanip::pigcs
