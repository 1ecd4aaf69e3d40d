// SPDX-License-Identifier: GPL-3.0-or-later
// Status and Expected<T>: how every device call and data-dependent algorithm reports failure.
// No exception crosses the device boundary; a failure is a value with a code and a message that
// names what was wrong (the field, the value, the device).
#pragma once

#include <string>
#include <string_view>
#include <utility>
#include <variant>

namespace umanip {

/// What kind of failure. The engine acts on the code; the message is for people.
enum class ErrorCode {
  Ok = 0,
  InvalidArgument,  ///< bad input: NaN, wrong size, unknown name, malformed config
  OutOfRange,       ///< a value outside a limit (travel, velocity, zoom); never clamped
  InvalidState,     ///< the call is not legal in the current lifecycle state
  NotConnected,     ///< the device is gone (cable, power, disconnect)
  Timeout,          ///< no answer in time
  Busy,             ///< the device is doing something that must finish first
  HardwareFault,    ///< the device reported an error (stall, servo fault, overload)
  NotSupported,     ///< the device cannot do this
  Io,               ///< file or stream I/O failed
  Cancelled,        ///< stopped on request (task cancel, emergency stop)
  SafetyStop,       ///< refused or stopped by the safety supervisor
  Internal,         ///< a bug: an invariant did not hold
};

/// Stable lower-case name of a code ("out_of_range"), used in logs and JSON.
std::string_view errorCodeName(ErrorCode code) noexcept;

/// Result of an operation: Ok, or an error code with a message. Cheap to copy when Ok.
class [[nodiscard]] Status {
 public:
  Status() = default;  ///< Ok
  Status(ErrorCode code, std::string message) : m_code(code), m_message(std::move(message)) {}

  static Status success() { return {}; }

  bool ok() const noexcept { return m_code == ErrorCode::Ok; }
  explicit operator bool() const noexcept { return ok(); }
  ErrorCode code() const noexcept { return m_code; }
  const std::string& message() const noexcept { return m_message; }

  /// The same error with "context: " in front of the message (Ok stays Ok).
  Status withContext(std::string_view context) const;
  /// "ok", or "out_of_range: x_um=20000 is outside [0, 15000]".
  std::string toString() const;

  friend bool operator==(const Status& a, const Status& b) {
    return a.m_code == b.m_code && a.m_message == b.m_message;
  }

 private:
  ErrorCode m_code = ErrorCode::Ok;
  std::string m_message;
};

/// Shorthands that read well at the call site: return invalidArgument("zoom=", z, " ...").
Status makeError(ErrorCode code, std::string message);

/// A value, or the Status that says why there is none. A small stand-in for C++23
/// std::expected (GCC 12 in C++20 mode has none).
template <typename T>
class [[nodiscard]] Expected {
 public:
  Expected(T value)
      : m_v(std::in_place_index<0>, std::move(value)) {}  // NOLINT: implicit by design
  /// An error; constructing from an Ok status is a bug and becomes ErrorCode::Internal.
  Expected(Status error)  // NOLINT: implicit by design
      : m_v(std::in_place_index<1>,
            error.ok() ? Status(ErrorCode::Internal, "Expected constructed from an Ok status")
                       : std::move(error)) {}

  bool hasValue() const noexcept { return m_v.index() == 0; }
  explicit operator bool() const noexcept { return hasValue(); }

  /// Precondition: hasValue(). Throws std::bad_variant_access otherwise (a bug, not a fault).
  T& value() & { return std::get<0>(m_v); }
  const T& value() const& { return std::get<0>(m_v); }
  T&& value() && { return std::get<0>(std::move(m_v)); }
  T valueOr(T fallback) const { return hasValue() ? std::get<0>(m_v) : std::move(fallback); }
  T& operator*() & { return value(); }
  const T& operator*() const& { return value(); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }

  /// Ok when there is a value, the error otherwise.
  Status status() const { return hasValue() ? Status() : std::get<1>(m_v); }
  /// Precondition: !hasValue().
  const Status& error() const { return std::get<1>(m_v); }

 private:
  std::variant<T, Status> m_v;
};

}  // namespace umanip
