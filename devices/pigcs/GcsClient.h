// SPDX-License-Identifier: GPL-3.0-or-later
// The GCS 2 message layer (PI manual MS249E; the rules PIPython and Micro-Manager implement):
// one mnemonic per line ending in LF; an answer line is "[<arg>=]<value>", and a multi-line
// answer ends every line but the last with " \n". Set commands answer nothing: the client asks
// ERR? after each (which also resets the controller's error) and turns a non-zero code into a
// Status with PI's text. Single-character commands (#5 IsMoving, #7 IsControllerReady, #24
// StopAll) are one byte with no terminator. Numbers are written and read with '.' whatever the
// locale (std::to_chars / std::from_chars).
#pragma once

#include <chrono>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "devices/api/Status.h"
#include "devices/pigcs/GcsTransport.h"

namespace umanip::pigcs {

/// PI's text for a controller error code ("position out of limits" for 7), "" when unknown.
std::string_view gcsErrorText(int code) noexcept;
/// How the engine should treat a controller error code.
ErrorCode gcsErrorCode(int code) noexcept;

/// Thread safety: one thread at a time (the owning stage serializes calls).
class GcsClient {
 public:
  GcsClient(std::unique_ptr<GcsTransport> transport, std::chrono::milliseconds timeout);

  /// A set command ("MOV 1 1.5"), then ERR?: Ok, or the controller's error naming the command.
  Status command(const std::string& line);
  /// The same without the ERR? round trip (the caller checks errors once per cycle).
  Status commandNoCheck(const std::string& line);
  /// A query ("POS? 1 2"): every answer line, without the line ends and continuation spaces.
  Expected<std::vector<std::string>> query(const std::string& line);
  /// A query answered "<axis>=<number>" per line: the numbers by axis id.
  Expected<std::map<std::string, double>> queryAxisValues(const std::string& line);
  /// ERR?: the last error code (0: none); the controller resets it.
  Expected<int> lastError();
  /// A single-character command (24 = StopAll); no answer is read.
  Status sendChar(char c);
  /// A single-character query (5 = IsMoving, 7 = IsControllerReady): its raw answer line.
  Expected<std::string> queryChar(char c);

  const GcsTransport& transport() const { return *m_t; }

 private:
  Expected<std::vector<std::string>> readAnswer(const std::string& what);
  std::unique_ptr<GcsTransport> m_t;
  std::chrono::milliseconds m_timeout;
};

/// Fixed, six decimals, always '.' (std::to_chars, whatever LC_NUMERIC says): micrometre stages are
/// driven in mm, so six decimals are 1 nm.
std::string formatGcsNumber(double v);

}  // namespace umanip::pigcs
