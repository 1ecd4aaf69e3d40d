// SPDX-License-Identifier: GPL-3.0-or-later
// Byte transports to a PI controller speaking GCS 2 (ASCII): TCP (port 50000 on C-884 and other
// networked controllers) and RS-232/USB-VCP (8N1, no flow control; 115200 baud by default). Plain
// POSIX, no Qt: the stage driver runs on the engine thread.
#pragma once

#include <chrono>
#include <memory>
#include <string>

#include "devices/api/Status.h"

namespace umanip::pigcs {

/// One connection. Thread safety: one thread at a time (the owning stage serializes calls).
class GcsTransport {
 public:
  virtual ~GcsTransport() = default;
  /// Sends all of bytes; Timeout naming the device if the controller does not take them within
  /// the transport's timeout (the line may then hold part of them: reconnect).
  virtual Status write(const std::string& bytes) = 0;
  /// Reads up to and including the next '\n'; Timeout if none arrives within timeout.
  virtual Expected<std::string> readLine(std::chrono::milliseconds timeout) = 0;
  /// Discards whatever is already received (after a timeout, to resynchronize).
  virtual void drain() = 0;
  virtual std::string describe() const = 0;
};

/// Connects to host:port; timeout bounds the connect and every write. Errors are NotConnected
/// naming the address.
Expected<std::unique_ptr<GcsTransport>> connectTcp(const std::string& host, int port,
                                                   std::chrono::milliseconds timeout);
/// Opens a serial device (/dev/ttyUSB0) at baud, 8N1, raw, exclusively (TIOCEXCL, released on
/// close); timeout bounds every write. Busy if another program holds it so; other errors
/// NotConnected naming the device.
Expected<std::unique_ptr<GcsTransport>> openSerial(const std::string& device, int baud,
                                                   std::chrono::milliseconds timeout);

}  // namespace umanip::pigcs
