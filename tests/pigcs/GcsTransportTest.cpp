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
#include <future>
#include <string>
#include <sys/ioctl.h>
#include <sys/resource.h>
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
  int master() const { return m_master; }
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

/// Wall and CPU time (user + system, the whole process: getrusage RUSAGE_SELF) of a call.
struct Timed {
  double wall_s = 0.0;
  double cpu_s = 0.0;
};

double cpuSeconds() {
  rusage u{};
  ::getrusage(RUSAGE_SELF, &u);
  auto s = [](const timeval& t) { return static_cast<double>(t.tv_sec) + 1e-6 * t.tv_usec; };
  return s(u.ru_utime) + s(u.ru_stime);
}

template <typename F>
Timed timed(F&& f) {
  const auto wall0 = std::chrono::steady_clock::now();
  const double cpu0 = cpuSeconds();
  f();
  return {std::chrono::duration<double>(std::chrono::steady_clock::now() - wall0).count(),
          cpuSeconds() - cpu0};
}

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
  auto t = openSerial(pty.slave(), 115200, milliseconds(300));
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
  auto t = openSerial(pty.slave(), 115200, milliseconds(300));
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
    auto second = openSerial(pty.slave(), 115200, milliseconds(300));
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

TEST(PiTransportTest, AWriteTheControllerDoesNotTakeTimesOutWithoutSpinning) {
  Pty pty;
  ASSERT_TRUE(pty.error().empty()) << pty.error();
  const milliseconds timeout(300);
  auto t = openSerial(pty.slave(), 115200, timeout);
  ASSERT_TRUE(t) << t.error().toString();
  const std::string big(1 << 20, 'x');  // far more than a pty buffers (tens of kB): EAGAIN
  // The write runs in a thread, so that a transport that spins (or waits forever) fails the test
  // instead of hanging it: the wait is bounded loosely, then the master is closed, which makes
  // any write fail (EIO) and ends even a spinning loop.
  std::promise<std::pair<Status, Timed>> result;
  auto done = result.get_future();
  std::thread writer([&] {
    Status s;
    Timed tm = timed([&] { s = (*t)->write(big); });
    result.set_value({s, tm});
  });
  const bool returned =
      done.wait_for(timeout + std::chrono::seconds(2)) == std::future_status::ready;
  if (!returned) {
    pty.closeMaster();
  }
  writer.join();
  ASSERT_TRUE(returned) << "a write the controller does not read did not return within the "
                        << timeout.count() << " ms timeout + 2 s";
  auto [s, tm] = done.get();
  EXPECT_EQ(s.code(), ErrorCode::Timeout) << s.toString();
  EXPECT_NE(s.message().find(pty.slave()), std::string::npos) << s.message();
  // It waited for the controller rather than giving up at once.
  EXPECT_GE(tm.wall_s, 0.9 * std::chrono::duration<double>(timeout).count());
  // Asleep in poll(), the process uses next to no CPU (~0.2 % here); a retry loop on EAGAIN
  // uses a whole core, or what a loaded machine leaves it (50 % seen with 2 cores and 5 jobs).
  EXPECT_LT(tm.cpu_s, 0.1 * tm.wall_s)
      << "the write used " << tm.cpu_s << " s of CPU in " << tm.wall_s << " s: a busy wait";
}

TEST(PiTransportTest, SerialReadsWaitInPollAndSeeTheControllerGo) {
  Pty pty;
  ASSERT_TRUE(pty.error().empty()) << pty.error();
  auto t = openSerial(pty.slave(), 115200, milliseconds(300));
  ASSERT_TRUE(t) << t.error().toString();
  const std::string answer = "1=7.500000\n";
  ASSERT_EQ(::write(pty.master(), answer.data(), answer.size()),
            static_cast<ssize_t>(answer.size()));
  auto line = (*t)->readLine(milliseconds(300));
  ASSERT_TRUE(line) << line.error().toString();
  EXPECT_EQ(*line, answer);
  // Nothing more comes: Timeout naming the port, slept through rather than spun through.
  Expected<std::string> none = std::string();
  Timed tm = timed([&] { none = (*t)->readLine(milliseconds(300)); });
  ASSERT_FALSE(none);
  EXPECT_EQ(none.error().code(), ErrorCode::Timeout) << none.error().toString();
  EXPECT_NE(none.error().message().find(pty.slave()), std::string::npos);
  EXPECT_LT(tm.cpu_s, 0.1 * tm.wall_s) << tm.cpu_s << " s of CPU in " << tm.wall_s << " s";
  // The controller goes away (a USB adapter unplugged hangs the tty up alike): NotConnected.
  pty.closeMaster();
  auto gone = (*t)->readLine(milliseconds(300));
  ASSERT_FALSE(gone);
  EXPECT_EQ(gone.error().code(), ErrorCode::NotConnected) << gone.error().toString();
}

}  // namespace
}  // namespace umanip::pigcs
