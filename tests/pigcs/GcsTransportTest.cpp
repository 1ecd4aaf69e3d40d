// SPDX-License-Identifier: GPL-3.0-or-later
// The byte transports under the failures a lab produces: a controller that drops the TCP
// connection (no SIGPIPE), a second program on the same serial port (TIOCEXCL), and a controller
// that stops reading (a bounded wait in poll(), not a spin). Serial ports are pseudo-terminals,
// so the tests need no hardware.
#include <chrono>
#include <csignal>
#include <string>
#include <thread>

#include <gtest/gtest.h>

#include "devices/pigcs/GcsClient.h"
#include "devices/pigcs/GcsTransport.h"
#include "tests/pigcs/GcsPeer.h"

namespace umanip::pigcs {
namespace {

using std::chrono::milliseconds;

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

}  // namespace
}  // namespace umanip::pigcs
