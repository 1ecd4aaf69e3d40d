// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/pigcs/GcsTransport.h"

#include <arpa/inet.h>
#include <cerrno>
#include <cstring>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

namespace umanip::pigcs {

namespace {

std::string errnoText() {
  return std::strerror(errno);
}

using Clock = std::chrono::steady_clock;

/// A file descriptor transport (socket or tty) with a receive buffer. The descriptor is
/// non-blocking; every wait is a poll() bounded by a deadline, never a retry loop.
class FdTransport final : public GcsTransport {
 public:
  enum class Kind { Socket, Tty };

  FdTransport(int fd, Kind kind, std::string name, std::chrono::milliseconds write_timeout)
      : m_fd(fd), m_kind(kind), m_name(std::move(name)), m_write_timeout(write_timeout) {}
  ~FdTransport() override {
    if (m_kind == Kind::Tty) {
      (void)::ioctl(m_fd, TIOCNXCL);  // the flag can outlive the close (a pty's does)
    }
    ::close(m_fd);
  }

  Status write(const std::string& bytes) override {
    const auto deadline = Clock::now() + m_write_timeout;
    std::size_t done = 0;
    while (done < bytes.size()) {
      // send(MSG_NOSIGNAL): writing to a controller that dropped the connection is EPIPE, not a
      // SIGPIPE that kills the program. A tty has no send() and raises no SIGPIPE.
      ssize_t n = m_kind == Kind::Socket
                      ? ::send(m_fd, bytes.data() + done, bytes.size() - done, MSG_NOSIGNAL)
                      : ::write(m_fd, bytes.data() + done, bytes.size() - done);
      if (n >= 0) {
        done += static_cast<std::size_t>(n);
        continue;
      }
      if (errno == EINTR) {
        continue;
      }
      if (errno != EAGAIN && errno != EWOULDBLOCK) {
        return makeError(ErrorCode::NotConnected, m_name + ": write failed: " + errnoText());
      }
      // The output buffer is full (the controller does not read, or a flow-controlled line is
      // held): sleep until it drains instead of retrying at once.
      Status s = waitFor(POLLOUT, deadline);
      if (s.code() == ErrorCode::Timeout) {
        return makeError(ErrorCode::Timeout, m_name + ": cannot write within " +
                                                 std::to_string(m_write_timeout.count()) + " ms (" +
                                                 std::to_string(done) + " of " +
                                                 std::to_string(bytes.size()) +
                                                 " bytes sent; the controller does not read)");
      }
      if (!s) {
        return s;
      }
    }
    return {};
  }

  Expected<std::string> readLine(std::chrono::milliseconds timeout) override {
    const auto deadline = Clock::now() + timeout;
    for (;;) {
      auto nl = m_buffer.find('\n');
      if (nl != std::string::npos) {
        std::string line = m_buffer.substr(0, nl + 1);
        m_buffer.erase(0, nl + 1);
        return line;
      }
      Status s = waitFor(POLLIN, deadline);
      if (s.code() == ErrorCode::Timeout) {
        return makeError(ErrorCode::Timeout,
                         m_name + ": no answer within " + std::to_string(timeout.count()) + " ms");
      }
      if (!s) {
        return s;
      }
      char buf[512];
      ssize_t n = ::read(m_fd, buf, sizeof buf);
      if (n == 0) {
        return makeError(ErrorCode::NotConnected, m_name + ": connection closed by the controller");
      }
      // EAGAIN after a readiness report (a spurious wake-up) goes back to sleep in waitFor.
      if (n < 0 && errno != EINTR && errno != EAGAIN && errno != EWOULDBLOCK) {
        return makeError(ErrorCode::NotConnected, m_name + ": read failed: " + errnoText());
      }
      if (n > 0) {
        m_buffer.append(buf, static_cast<std::size_t>(n));
      }
    }
  }

  void drain() override {
    m_buffer.clear();
    char buf[512];
    pollfd p{m_fd, POLLIN, 0};
    while (::poll(&p, 1, 0) > 0 && ::read(m_fd, buf, sizeof buf) > 0) {
    }
  }

  std::string describe() const override { return m_name; }

 private:
  /// Sleeps in poll() until the descriptor is ready for `events` (POLLIN or POLLOUT): Ok; a bare
  /// Timeout at the deadline (the caller words it); NotConnected on a hang-up or error that comes
  /// without the event, so a descriptor that reports only POLLHUP cannot make a caller spin.
  Status waitFor(short events, Clock::time_point deadline) const {
    for (;;) {
      // Rounded up: a truncated 0 ms poll just before the deadline would return at once.
      auto left = std::chrono::ceil<std::chrono::milliseconds>(deadline - Clock::now());
      if (left.count() <= 0) {
        return makeError(ErrorCode::Timeout, m_name + ": timed out");
      }
      pollfd p{m_fd, events, 0};
      int r = ::poll(&p, 1, static_cast<int>(left.count()));
      if (r < 0 && errno != EINTR) {
        return makeError(ErrorCode::NotConnected, m_name + ": poll failed: " + errnoText());
      }
      if (r <= 0) {
        continue;  // EINTR or the time is up: the deadline check decides
      }
      if (p.revents & events) {
        return {};
      }
      if (p.revents & (POLLERR | POLLHUP | POLLNVAL)) {
        return makeError(ErrorCode::NotConnected,
                         m_name + ": connection lost (hang-up or error while waiting)");
      }
    }
  }

  int m_fd;
  Kind m_kind;
  std::string m_name;
  std::chrono::milliseconds m_write_timeout;
  std::string m_buffer;
};

speed_t baudConstant(int baud) {
  switch (baud) {
    case 9600:
      return B9600;
    case 19200:
      return B19200;
    case 38400:
      return B38400;
    case 57600:
      return B57600;
    case 115200:
      return B115200;
    case 230400:
      return B230400;
    case 460800:
      return B460800;
    default:
      return 0;
  }
}

}  // namespace

Expected<std::unique_ptr<GcsTransport>> connectTcp(const std::string& host, int port,
                                                   std::chrono::milliseconds timeout) {
  const std::string name = "tcp " + host + ":" + std::to_string(port);
  if (port <= 0 || port > 65535) {
    return makeError(ErrorCode::InvalidArgument, name + ": port must be in [1, 65535]");
  }
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* res = nullptr;
  if (int rc = ::getaddrinfo(host.c_str(), std::to_string(port).c_str(), &hints, &res); rc != 0) {
    return makeError(ErrorCode::NotConnected, name + ": " + ::gai_strerror(rc));
  }
  std::string last = "no address";
  for (addrinfo* ai = res; ai; ai = ai->ai_next) {
    int fd = ::socket(ai->ai_family, ai->ai_socktype | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    if (fd < 0) {
      last = errnoText();
      continue;
    }
    int rc = ::connect(fd, ai->ai_addr, ai->ai_addrlen);
    if (rc < 0 && errno == EINPROGRESS) {
      pollfd p{fd, POLLOUT, 0};
      rc = ::poll(&p, 1, static_cast<int>(timeout.count())) == 1 ? 0 : -1;
      int soerr = 0;
      socklen_t len = sizeof soerr;
      if (rc == 0 && (::getsockopt(fd, SOL_SOCKET, SO_ERROR, &soerr, &len) < 0 || soerr != 0)) {
        errno = soerr;
        rc = -1;
      } else if (rc < 0) {
        errno = ETIMEDOUT;
      }
    }
    if (rc == 0) {
      int one = 1;
      ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);  // small request/answer lines
      ::freeaddrinfo(res);
      return std::unique_ptr<GcsTransport>(
          new FdTransport(fd, FdTransport::Kind::Socket, name, timeout));
    }
    last = errnoText();
    ::close(fd);
  }
  ::freeaddrinfo(res);
  return makeError(ErrorCode::NotConnected, name + ": cannot connect: " + last);
}

Expected<std::unique_ptr<GcsTransport>> openSerial(const std::string& device, int baud,
                                                   std::chrono::milliseconds timeout) {
  const std::string name = "serial " + device;
  speed_t speed = baudConstant(baud);
  if (speed == 0) {
    return makeError(ErrorCode::InvalidArgument,
                     name + ": baud=" + std::to_string(baud) + " is not a supported rate");
  }
  int fd = ::open(device.c_str(), O_RDWR | O_NOCTTY | O_CLOEXEC | O_NONBLOCK);
  if (fd < 0) {
    if (errno == EBUSY) {
      return makeError(ErrorCode::Busy, name + ": cannot open: " + errnoText() +
                                            " (another program holds it exclusively)");
    }
    return makeError(ErrorCode::NotConnected, name + ": cannot open: " + errnoText());
  }
  termios t{};
  if (::tcgetattr(fd, &t) != 0) {
    std::string e = errnoText();
    ::close(fd);
    return makeError(ErrorCode::NotConnected, name + ": not a serial port: " + e);
  }
  // Exclusive: a second program (a terminal, another instance) opening the port would read our
  // answers and write commands in between ours. Root can still open it; others get EBUSY.
  if (::ioctl(fd, TIOCEXCL) != 0) {
    std::string e = errnoText();
    ::close(fd);
    return makeError(ErrorCode::NotConnected, name + ": cannot open exclusively (TIOCEXCL): " + e);
  }
  ::cfmakeraw(&t);
  t.c_cflag |= CLOCAL | CREAD;
  t.c_cflag &= ~static_cast<tcflag_t>(CSTOPB | CRTSCTS);
  ::cfsetispeed(&t, speed);
  ::cfsetospeed(&t, speed);
  if (::tcsetattr(fd, TCSANOW, &t) != 0) {
    std::string e = errnoText();
    ::close(fd);
    return makeError(ErrorCode::NotConnected, name + ": cannot configure: " + e);
  }
  return std::unique_ptr<GcsTransport>(
      new FdTransport(fd, FdTransport::Kind::Tty, name + "@" + std::to_string(baud), timeout));
}

}  // namespace umanip::pigcs
