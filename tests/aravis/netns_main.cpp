// SPDX-License-Identifier: GPL-3.0-or-later
// main() of the GigE Vision tests: run the whole test program in a network namespace of its own
// (a fresh loopback and nothing else), before any thread starts. Aravis's GigE discovery
// broadcasts on every network interface; in the namespace it reaches only this program's own
// fake camera, and the camera's fixed port (UDP 3956) cannot collide with another program's.
// As root the namespace needs CAP_SYS_ADMIN; otherwise an unprivileged user namespace is tried.
// When neither is allowed, UMANIP_NETNS=unavailable tells the tests, which then skip what would
// broadcast (opening a camera by address sends unicast only and still runs).
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <net/if.h>
#include <sched.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <gtest/gtest.h>

namespace {

bool loopbackUp() {
  const int s = ::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
  if (s < 0) {
    return false;
  }
  ifreq r{};
  std::strncpy(r.ifr_name, "lo", IFNAMSIZ - 1);
  bool ok = ::ioctl(s, SIOCGIFFLAGS, &r) == 0;
  r.ifr_flags = static_cast<short>(r.ifr_flags | IFF_UP | IFF_RUNNING);
  ok = ok && ::ioctl(s, SIOCSIFFLAGS, &r) == 0;
  ::close(s);
  return ok;
}

bool ownNetwork() {
  if (::unshare(CLONE_NEWNET) != 0 && ::unshare(CLONE_NEWUSER | CLONE_NEWNET) != 0) {
    std::fprintf(stderr, "netns_main: no network namespace (%s)\n", std::strerror(errno));
    return false;
  }
  return loopbackUp();
}

}  // namespace

int main(int argc, char** argv) {
  ::setenv("UMANIP_NETNS", ownNetwork() ? "private" : "unavailable", 1);
  ::testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}
