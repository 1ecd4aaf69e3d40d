// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/pigcs/GcsClient.h"

#include <charconv>

namespace umanip::pigcs {

std::string_view gcsErrorText(int code) noexcept {
  switch (code) {
    case 0:
      return "no error";
    case 1:
      return "parameter syntax error";
    case 2:
      return "unknown command";
    case 3:
      return "command too long";
    case 5:
      return "move without reference or with servo off";
    case 7:
      return "position out of limits";
    case 8:
      return "velocity out of limits";
    case 10:
      return "controller stopped by command";
    case 15:
      return "invalid axis identifier";
    case 17:
      return "parameter out of range";
    case 24:
      return "incorrect number of parameters";
    case 25:
      return "invalid floating point number";
    case 27:
      return "soft limit out of range";
    case 45:
      return "referencing failed";
    case 49:
      return "move to limit switch failed";
    case 84:
      return "motor is off";
    case 215:
      return "connection between controller and stage may be broken";
    case 216:
      return "stage has driven into a limit switch (CLR may be needed)";
    case 307:
      return "receiving timeout";
    case 308:
      return "lengthy operation timeout";
    case 500:
      return "emergency stop button activated";
    case 501:
      return "emergency stop button was activated";
    case 504:
      return "following error (overload or encoder failure)";
    case 555:
      return "unknown controller error";
    case 603:
      return "hardware temperature out of range";
    case 654:
      return "amplifier error";
    case 657:
      return "safety stop";
    case 1005:
      return "controller busy";
    default:
      return "";
  }
}

ErrorCode gcsErrorCode(int code) noexcept {
  switch (code) {
    case 0:
      return ErrorCode::Ok;
    case 1:
    case 2:
    case 3:
    case 15:
    case 17:
    case 24:
    case 25:
      return ErrorCode::InvalidArgument;
    case 7:
    case 8:
    case 27:
      return ErrorCode::OutOfRange;
    case 5:
    case 84:
      return ErrorCode::InvalidState;
    case 10:
      return ErrorCode::Cancelled;
    case 1005:
      return ErrorCode::Busy;
    case 307:
    case 308:
      return ErrorCode::Timeout;
    case 500:
    case 501:
    case 657:
      return ErrorCode::SafetyStop;
    default:
      return ErrorCode::HardwareFault;
  }
}

std::string formatGcsNumber(double v) {
  // to_chars, not printf: QApplication calls setlocale(LC_ALL, ""), and under de_DE "%.6f" writes
  // "12,500000", which the controller rejects (or reads as 12). 400 chars hold any double.
  char buf[400];
  auto res = std::to_chars(buf, buf + sizeof buf, v, std::chars_format::fixed, 6);
  return std::string(buf, res.ptr);
}

GcsClient::GcsClient(std::unique_ptr<GcsTransport> transport, std::chrono::milliseconds timeout)
    : m_t(std::move(transport)), m_timeout(timeout) {}

Expected<std::vector<std::string>> GcsClient::readAnswer(const std::string& what) {
  std::vector<std::string> lines;
  for (;;) {
    auto line = m_t->readLine(m_timeout);
    if (!line) {
      m_t->drain();
      return line.error().withContext(what);
    }
    std::string& l = *line;
    l.pop_back();  // '\n'
    bool more = !l.empty() && l.back() == ' ';
    while (!l.empty() && (l.back() == ' ' || l.back() == '\r')) {
      l.pop_back();
    }
    lines.push_back(l);
    if (!more) {
      return lines;
    }
  }
}

Status GcsClient::commandNoCheck(const std::string& line) {
  return m_t->write(line + "\n");
}

Status GcsClient::command(const std::string& line) {
  if (Status s = commandNoCheck(line); !s) {
    return s;
  }
  auto err = lastError();
  if (!err) {
    return err.error().withContext("'" + line + "'");
  }
  if (*err != 0) {
    std::string text(gcsErrorText(*err));
    return makeError(gcsErrorCode(*err), "'" + line + "' failed: controller error " +
                                             std::to_string(*err) +
                                             (text.empty() ? "" : " (" + text + ")"));
  }
  return {};
}

Expected<std::vector<std::string>> GcsClient::query(const std::string& line) {
  if (Status s = m_t->write(line + "\n"); !s) {
    return s;
  }
  return readAnswer("'" + line + "'");
}

Expected<std::map<std::string, double>> GcsClient::queryAxisValues(const std::string& line) {
  auto lines = query(line);
  if (!lines) {
    return lines.error();
  }
  std::map<std::string, double> out;
  for (const std::string& l : *lines) {
    auto eq = l.find('=');
    double v = 0.0;
    const char* first = eq == std::string::npos ? nullptr : l.data() + eq + 1;
    const char* last = l.data() + l.size();
    // from_chars ignores the locale; the whole value must be a number ("7,5" is not 7).
    std::from_chars_result res{};
    if (first) {
      res = std::from_chars(first, last, v);
    }
    if (!first || res.ec != std::errc() || res.ptr != last) {
      return makeError(ErrorCode::HardwareFault,
                       "'" + line + "': unexpected answer line '" + l + "'");
    }
    out[l.substr(0, eq)] = v;
  }
  return out;
}

Expected<int> GcsClient::lastError() {
  auto lines = query("ERR?");
  if (!lines) {
    return lines.error();
  }
  int code = 0;
  const std::string& l = lines->front();
  auto res = std::from_chars(l.data(), l.data() + l.size(), code);
  if (lines->size() != 1 || res.ec != std::errc() || res.ptr != l.data() + l.size()) {
    return makeError(ErrorCode::HardwareFault, "ERR?: unexpected answer '" + l + "'");
  }
  return code;
}

Status GcsClient::sendChar(char c) {
  return m_t->write(std::string(1, c));
}

Expected<std::string> GcsClient::queryChar(char c) {
  if (Status s = sendChar(c); !s) {
    return s;
  }
  auto lines = readAnswer("#" + std::to_string(static_cast<int>(c)));
  if (!lines) {
    return lines.error();
  }
  return lines->front();
}

}  // namespace umanip::pigcs
