// SPDX-License-Identifier: GPL-3.0-or-later
// Autofocus of thesis 3.1.4: a Fibonacci search for the maximum of a unimodal function (a focus
// measure over the focus drive's position) on [a, b].
//
// The search runs on a lattice of F_n + 1 points x_i = a + i h, h = (b - a) / F_n, with the
// Fibonacci numbers F_1 = F_2 = 1, F_k = F_(k-1) + F_(k-2) and n the smallest index (at least 3)
// with F_n >= (b - a) / resolution, so h <= resolution. The bracket [lo, lo + F_k h] is probed at
// lo + F_(k-2) h and lo + F_(k-1) h; the better of the two is kept, the bracket shrinks to F_(k-1)
// steps (the side of the worse probe goes), and the kept probe is one of the two probes of the new
// bracket: each step after the first costs one evaluation. (The thesis writes the new interval as
// [a, a_1] when a_1 is better and [b_1, b] otherwise; the maximiser can lie between the probes, so
// the correct brackets, implemented here, are [a, b_1] and [a_1, b].) The last
// comparison, at a bracket of 3 steps, leaves a bracket of 2 steps whose centre is the best probe:
// the result. For a strictly unimodal function the maximiser lies in that bracket, so
// |best() - argmax| <= h <= resolution, after exactly n - 2 evaluations (one for n = 3).
// A tie (equal values) keeps the upper probe (the bracket moves up): any choice is right for a
// strictly unimodal function; on a flat function the result is b - h.
//
// FibonacciSearch is a step-wise state machine (ask nextProbe(), measure there, report() the
// value) so the engine can drive it one frame at a time; fibonacciMaximize() runs it on a function.
// Value type, no shared state: reentrant; one instance is used by one thread at a time.
#pragma once

#include <functional>
#include <optional>
#include <utility>
#include <vector>

#include "devices/api/Status.h"

namespace umanip::vision {

class FibonacciSearch {
 public:
  /// Errors (InvalidArgument, naming the value): a or b not finite, a >= b, resolution not
  /// finite or <= 0, or so fine that the lattice would exceed 2^52 points.
  static Expected<FibonacciSearch> create(double a, double b, double resolution);

  /// The point to evaluate next, or nullopt when done.
  std::optional<double> nextProbe() const;
  /// The value at x, the point nextProbe() returned (equal within 1e-9 (b - a)). Errors:
  /// InvalidState when done; InvalidArgument for another x or a non-finite value (nothing
  /// changes: the same probe is asked again).
  Status report(double x, double value);

  bool done() const noexcept { return m_k <= 3 && m_kept.has_value(); }
  /// Done: the centre of the final bracket (the best probe). Before: the best probe so far, or
  /// the middle of [a, b] before any report.
  double best() const noexcept;
  /// The value at best(); NaN before any report.
  double bestValue() const noexcept;
  int evaluations() const noexcept { return m_evaluations; }
  /// n - 2 (1 for n = 3): the evaluations a complete search makes.
  int plannedEvaluations() const noexcept { return m_n <= 3 ? 1 : m_n - 2; }
  /// The lattice step h = (b - a) / F_n (<= resolution): the result's error bound.
  double stepSize() const noexcept { return (m_b - m_a) / static_cast<double>(m_fn); }
  /// The current bracket [lo, hi] that holds the maximiser of a strictly unimodal function.
  std::pair<double, double> interval() const noexcept;
  /// Every (x, value) reported, in order.
  const std::vector<std::pair<double, double>>& history() const noexcept { return m_history; }

 private:
  FibonacciSearch() = default;
  double at(long long i) const noexcept;
  long long fib(int k) const noexcept { return m_fib[static_cast<std::size_t>(k)]; }
  long long pendingIndex() const noexcept;  ///< precondition: !done()

  double m_a = 0.0, m_b = 0.0;
  int m_n = 0;
  long long m_fn = 1;
  std::vector<long long> m_fib;  ///< m_fib[k] = F_k, k = 0..n (F_0 = 0)
  int m_k = 0;                   ///< the bracket is [m_lo, m_lo + F_k]
  long long m_lo = 0;
  /// The interior probe already evaluated (index, value), or none at the start of a bracket.
  std::optional<std::pair<long long, double>> m_kept;
  int m_evaluations = 0;
  std::vector<std::pair<double, double>> m_history;
};

struct FocusSearchResult {
  double best_x = 0.0;      ///< the maximiser found
  double best_value = 0.0;  ///< the function's value there
  int evaluations = 0;
  double step = 0.0;  ///< the error bound h (<= resolution) for a strictly unimodal function
  std::vector<std::pair<double, double>> history;  ///< (x, value) in evaluation order
};

/// Runs a FibonacciSearch on f over [a, b]. Errors: those of create(), an error of f (with the
/// probe's x as context), a non-finite value of f.
Expected<FocusSearchResult> fibonacciMaximize(const std::function<Expected<double>(double)>& f,
                                              double a, double b, double resolution);

}  // namespace umanip::vision
