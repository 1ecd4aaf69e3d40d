// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/vision/Autofocus.h"

#include <cmath>
#include <limits>
#include <string>

#include "devices/api/Checks.h"

namespace umanip::vision {

Expected<FibonacciSearch> FibonacciSearch::create(double a, double b, double resolution) {
  if (!std::isfinite(a) || !std::isfinite(b)) {
    return makeError(ErrorCode::InvalidArgument, "FibonacciSearch: the interval [" +
                                                     formatNumber(a) + ", " + formatNumber(b) +
                                                     "] is not finite");
  }
  if (!(a < b)) {
    return makeError(ErrorCode::InvalidArgument, "FibonacciSearch: a=" + formatNumber(a) +
                                                     " is not below b=" + formatNumber(b));
  }
  if (!std::isfinite(resolution) || resolution <= 0.0) {
    return makeError(ErrorCode::InvalidArgument,
                     "FibonacciSearch: resolution=" + formatNumber(resolution) +
                         " is not a positive finite number");
  }
  const double ratio = (b - a) / resolution;
  constexpr double kMaxPoints = 4503599627370496.0;  // 2^52: lattice indices stay exact
  if (!(ratio <= kMaxPoints)) {
    return makeError(ErrorCode::InvalidArgument,
                     "FibonacciSearch: resolution=" + formatNumber(resolution) + " on [" +
                         formatNumber(a) + ", " + formatNumber(b) +
                         "] needs more than 2^52 points");
  }
  FibonacciSearch s;
  s.m_a = a;
  s.m_b = b;
  s.m_fib = {0, 1, 1, 2};
  s.m_n = 3;
  while (static_cast<double>(s.m_fib.back()) < ratio) {
    const std::size_t k = s.m_fib.size();
    s.m_fib.push_back(s.m_fib[k - 1] + s.m_fib[k - 2]);
    ++s.m_n;
  }
  s.m_fn = s.m_fib.back();
  s.m_k = s.m_n;
  s.m_lo = 0;
  return s;
}

double FibonacciSearch::at(long long i) const noexcept {
  if (i >= m_fn) {
    return m_b;
  }
  return m_a + (m_b - m_a) * (static_cast<double>(i) / static_cast<double>(m_fn));
}

long long FibonacciSearch::pendingIndex() const noexcept {
  if (m_k <= 3) {
    return m_lo + 1;  // n = 3: the single probe at the centre
  }
  const long long p1 = m_lo + fib(m_k - 2);
  const long long p2 = m_lo + fib(m_k - 1);
  if (!m_kept || m_kept->first == p2) {
    return p1;
  }
  return p2;
}

std::optional<double> FibonacciSearch::nextProbe() const {
  if (done()) {
    return std::nullopt;
  }
  return at(pendingIndex());
}

Status FibonacciSearch::report(double x, double value) {
  if (done()) {
    return makeError(ErrorCode::InvalidState,
                     "FibonacciSearch: report(x=" + formatNumber(x) + ") after the search is done");
  }
  const long long i = pendingIndex();
  const double want = at(i);
  if (!(std::abs(x - want) <= 1e-9 * (m_b - m_a))) {
    return makeError(ErrorCode::InvalidArgument, "FibonacciSearch: report at x=" + formatNumber(x) +
                                                     ", but the probe asked is " +
                                                     formatNumber(want));
  }
  if (!std::isfinite(value)) {
    return makeError(ErrorCode::InvalidArgument, "FibonacciSearch: value=" + formatNumber(value) +
                                                     " at x=" + formatNumber(x) + " is not finite");
  }
  ++m_evaluations;
  m_history.emplace_back(want, value);
  if (m_k <= 3 || !m_kept) {
    m_kept = std::make_pair(i, value);
    return {};
  }
  // Both probes of the bracket are known: keep the better one and drop the other's side.
  const long long p1 = m_lo + fib(m_k - 2);
  const double v1 = m_kept->first == p1 ? m_kept->second : value;
  const double v2 = m_kept->first == p1 ? value : m_kept->second;
  const long long p2 = m_lo + fib(m_k - 1);
  if (v1 > v2) {
    m_kept = std::make_pair(p1, v1);  // the new bracket [lo, p2]; p1 is its upper probe
  } else {
    m_lo = p1;  // the new bracket [p1, hi]; p2 is its lower probe
    m_kept = std::make_pair(p2, v2);
  }
  --m_k;
  return {};
}

double FibonacciSearch::best() const noexcept {
  if (done()) {
    return at(m_kept->first);
  }
  if (m_history.empty()) {
    return 0.5 * (m_a + m_b);
  }
  const std::pair<double, double>* b = &m_history.front();
  for (const auto& h : m_history) {
    if (h.second > b->second) {
      b = &h;
    }
  }
  return b->first;
}

double FibonacciSearch::bestValue() const noexcept {
  if (done()) {
    return m_kept->second;
  }
  double v = std::numeric_limits<double>::quiet_NaN();
  for (const auto& h : m_history) {
    if (!(h.second <= v)) {
      v = h.second;
    }
  }
  return v;
}

std::pair<double, double> FibonacciSearch::interval() const noexcept {
  return {at(m_lo), at(m_lo + fib(m_k))};
}

Expected<FocusSearchResult> fibonacciMaximize(const std::function<Expected<double>(double)>& f,
                                              double a, double b, double resolution) {
  auto s = FibonacciSearch::create(a, b, resolution);
  if (!s) {
    return s.error();
  }
  while (auto x = s->nextProbe()) {
    auto v = f(*x);
    if (!v) {
      return v.error().withContext("fibonacciMaximize at x=" + formatNumber(*x));
    }
    if (Status st = s->report(*x, *v); !st) {
      return st;
    }
  }
  FocusSearchResult r;
  r.best_x = s->best();
  r.best_value = s->bestValue();
  r.evaluations = s->evaluations();
  r.step = s->stepSize();
  r.history = s->history();
  return r;
}

}  // namespace umanip::vision
