// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/comedi/ComediForceSensor.h"

#include <algorithm>
#include <chrono>
#include <cmath>

#include "devices/api/Checks.h"

namespace umanip::comedi {

namespace {

/// Samples averaged by tare(): the last 50 ms (at least one).
std::size_t tareWindow(double rate_hz) {
  return std::max<std::size_t>(1, static_cast<std::size_t>(std::lround(0.05 * rate_hz)));
}

}  // namespace

ComediForceSensor::ComediForceSensor(std::string label, std::shared_ptr<Clock> clock,
                                     BoardOpener opener)
    : ForceSensor({std::move(label), "force", "Comedi", "", ""}),
      m_clock(std::move(clock)),
      m_opener(std::move(opener)) {}

ComediForceSensor::~ComediForceSensor() {
  stopSampling();
}

const std::vector<FieldSpec>& ComediForceSensor::configFields() {
  using namespace field;
  static const std::vector<FieldSpec> fields = {
      text("driver", {"comedi"}),
      text("device"),
      integer("subdevice", 0, 255),
      integer("channel", 0, 65535, true),
      integer("range", 0, 255),
      text("aref", {"ground", "common", "diff", "other"}),
      number("uN_per_volt", -1e12, 1e12, true, true),
      number("offset_v", -1e3, 1e3),
      number("tare_uN", -1e12, 1e12),
      number("range_uN", 0.0, 1e12, false, true),
      number("sample_rate_hz", 1, 10000),
      integer("buffer_samples", 16, 1'000'000),
  };
  return fields;
}

Status ComediForceSensor::onConfigure(const DeviceConfig& config) {
  const std::string who = describe();
  if (Status s = checkFields(config, "", configFields()); !s) {
    return s.withContext(who);
  }
  if (config.value("range_uN", 1.0) <= 0.0) {
    return makeError(ErrorCode::OutOfRange,
                     who + ": range_uN=" + formatNumber(config.value("range_uN", 0.0)) +
                         ": expected a number > 0");
  }
  m_device = config.value("device", std::string("/dev/comedi0"));
  m_channel = config.value("channel", 0u);
  m_range_index = config.value("range", 0u);
  const std::string aref = config.value("aref", std::string("diff"));
  m_aref = aref == "ground"   ? AnalogReference::Ground
           : aref == "common" ? AnalogReference::Common
           : aref == "other"  ? AnalogReference::Other
                              : AnalogReference::Differential;
  m_uN_per_volt = config.value("uN_per_volt", 0.0);
  m_offset_v = config.value("offset_v", 0.0);
  m_tare_uN.store(config.value("tare_uN", 0.0));
  m_rated_range_uN = config.value("range_uN", 0.0);
  m_rate_hz = config.value("sample_rate_hz", 1000.0);
  m_capacity = config.value("buffer_samples", std::size_t{8192});

  auto board = m_opener(m_device);
  if (!board) {
    return board.error().withContext(who);
  }
  auto sub = (*board)->analogInputSubdevice(config.value("subdevice", -1));
  if (!sub) {
    return sub.error().withContext(who);
  }
  auto range = (*board)->channelRange(*sub, m_channel, m_range_index);
  if (!range) {
    return range.error().withContext(who);
  }
  if (!(range->max_v > range->min_v) || range->maxdata == 0) {
    return makeError(ErrorCode::HardwareFault,
                     who + ": " + m_device + " channel " + std::to_string(m_channel) +
                         " reports an empty range [" + formatNumber(range->min_v) + ", " +
                         formatNumber(range->max_v) + "] V");
  }
  m_board = std::move(*board);
  m_board_name = m_board->boardName();
  m_subdevice = *sub;
  m_range = *range;
  // What the ADC can represent, in force; the sensor's own rating when it is narrower.
  const double k = std::abs(m_uN_per_volt);
  const double adc_uN =
      std::min(std::abs(m_range.max_v - m_offset_v), std::abs(m_range.min_v - m_offset_v)) * k;
  m_range_uN = m_rated_range_uN > 0.0 ? std::min(m_rated_range_uN, adc_uN) : adc_uN;
  m_resolution_uN = (m_range.max_v - m_range.min_v) / static_cast<double>(m_range.maxdata) * k;
  {
    std::lock_guard lock(m_mutex);
    m_pending.clear();
    m_recent_untared.clear();
    m_latest.reset();
  }
  return {};
}

ForceSample ComediForceSensor::convert(std::uint32_t raw, Timestamp t) const {
  const double volts = m_range.min_v + (m_range.max_v - m_range.min_v) * static_cast<double>(raw) /
                                           static_cast<double>(m_range.maxdata);
  ForceSample s;
  s.t = t;
  s.force_uN = (volts - m_offset_v) * m_uN_per_volt - m_tare_uN.load();
  const bool rail = raw == 0 || raw >= m_range.maxdata;
  const bool over = m_rated_range_uN > 0.0 && std::abs(s.force_uN) > m_rated_range_uN;
  s.saturated = rail || over;
  return s;
}

Status ComediForceSensor::onActivate() {
  if (!m_board) {
    return makeError(ErrorCode::InvalidState, describe() + ": no board");
  }
  m_stop.store(false);
  m_thread = std::thread([this] { samplingLoop(); });
  return {};
}

void ComediForceSensor::stopSampling() {
  m_stop.store(true);
  if (m_thread.joinable()) {
    m_thread.join();
  }
}

Status ComediForceSensor::onDeactivate() {
  stopSampling();
  return {};
}

Status ComediForceSensor::onCleanup() {
  stopSampling();
  m_board.reset();
  return {};
}

Status ComediForceSensor::onShutdown() {
  stopSampling();
  m_board.reset();
  return {};
}

void ComediForceSensor::samplingLoop() {
  using clock = std::chrono::steady_clock;
  const auto period =
      std::chrono::duration_cast<clock::duration>(std::chrono::duration<double>(1.0 / m_rate_hz));
  const std::size_t window = tareWindow(m_rate_hz);
  auto next = clock::now();
  while (!m_stop.load()) {
    auto raw = m_board->read(m_subdevice, m_channel, m_range_index, m_aref);
    if (!raw) {
      (void)reportFault(raw.error());
      return;
    }
    const ForceSample s = convert(*raw, m_clock->now());
    {
      std::lock_guard lock(m_mutex);
      if (m_pending.size() >= m_capacity) {
        m_pending.pop_front();
        m_overflow.fetch_add(1);
      }
      m_pending.push_back(s);
      m_recent_untared.push_back(s.force_uN + m_tare_uN.load());
      while (m_recent_untared.size() > window) {
        m_recent_untared.pop_front();
      }
      m_latest = s;
    }
    next += period;
    const auto now = clock::now();
    if (next < now) {
      next = now;  // fell behind (a preempted thread): resume the cadence from now, no burst
    }
    std::this_thread::sleep_until(next);
  }
}

Expected<std::vector<ForceSample>> ComediForceSensor::takeSamples() {
  if (Status s = requireActive("takeSamples"); !s) {
    return s;
  }
  std::lock_guard lock(m_mutex);
  std::vector<ForceSample> out(m_pending.begin(), m_pending.end());
  m_pending.clear();
  return out;
}

Expected<ForceSample> ComediForceSensor::latestSample() const {
  std::lock_guard lock(m_mutex);
  if (!m_latest) {
    return makeError(ErrorCode::InvalidState, describe() + ": no sample yet");
  }
  return *m_latest;
}

Status ComediForceSensor::doTare() {
  std::lock_guard lock(m_mutex);
  if (m_recent_untared.empty()) {
    return makeError(ErrorCode::InvalidState, describe() + ": tare: no sample yet to tare on");
  }
  double sum = 0.0;
  for (double f : m_recent_untared) {
    sum += f;
  }
  m_tare_uN.store(sum / static_cast<double>(m_recent_untared.size()));
  return {};
}

}  // namespace umanip::comedi
