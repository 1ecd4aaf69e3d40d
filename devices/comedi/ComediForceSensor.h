// SPDX-License-Identifier: GPL-3.0-or-later
// An analog force sensor (a capacitive FemtoTools-style probe or gripper sensor with a voltage
// output) read through a Comedi data-acquisition board, behind the devices/api ForceSensor
// interface. The sensor's calibration certificate gives its sensitivity and offset:
//   force_uN = (volts - offset_v) * uN_per_volt - tare_uN
// A sample is saturated when the ADC reads a rail (0 or maxdata) or |force| exceeds the sensor's
// rated range: force_uN is then a bound, not a value (the safety supervisor stops on it).
//
// Sampling is software-timed: one thread reads one sample (comedi_data_read) every
// 1/sample_rate_hz on the steady clock and stamps it on the workstation clock; fine for the
// engine's 30 Hz loop and a 1 kHz force watch. (Hardware-timed streaming with comedi_command is not
// implemented: a board's own pacing would remove the thread's jitter, tens of microseconds.) A
// failed read is a device fault: the sensor leaves Active and the engine's supervisor stops motion.
//
// Config (the sensor's object under lab.force.<role>):
//   "driver": "comedi"
//   "device": "/dev/comedi0"       the board's device file
//   "subdevice"                    analog-input subdevice (default: the board's first)
//   "channel"                      input channel (required)
//   "range": 0                     index of the board's input range (comedi_get_range)
//   "aref": "diff"                 ground | common | diff | other (differential: uV-level signals)
//   "uN_per_volt"                  sensitivity from the certificate (required, non-zero)
//   "offset_v": 0                  output at zero force
//   "tare_uN": 0                   initial tare
//   "range_uN"                     the sensor's rated range (default: what the ADC range spans)
//   "sample_rate_hz": 1000         1 to 10000
//   "buffer_samples": 8192         samples kept between two takeSamples() (then overflowCount())
//
// Thread safety: lifecycle, tare() and takeSamples() from the engine thread; latestSample() and
// the readouts from any thread. The sampling thread is the only caller of the board.
#pragma once

#include <atomic>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "devices/api/ConfigFields.h"
#include "devices/api/ForceSensor.h"
#include "devices/comedi/AnalogInput.h"

namespace umanip::comedi {

class ComediForceSensor final : public ForceSensor {
 public:
  /// Opens a board by its device file: openComediBoard for real hardware, a fake board in tests.
  using BoardOpener = std::function<Expected<std::unique_ptr<AnalogInput>>(const std::string&)>;

  ComediForceSensor(std::string label, std::shared_ptr<Clock> clock,
                    BoardOpener opener = &openComediBoard);
  ~ComediForceSensor() override;

  double rangeUN() const noexcept override { return m_range_uN; }
  double resolutionUN() const noexcept override { return m_resolution_uN; }
  double sampleRateHz() const noexcept override { return m_rate_hz; }
  Expected<std::vector<ForceSample>> takeSamples() override;
  Expected<ForceSample> latestSample() const override;
  std::uint64_t overflowCount() const noexcept override { return m_overflow.load(); }

  /// The tare now (uN), and the board's name (after configure).
  double tareUN() const noexcept { return m_tare_uN.load(); }
  const std::string& boardName() const noexcept { return m_board_name; }

  /// The raw reading to force, as the sampling thread converts it (public for the tests of the
  /// formula and of saturation).
  ForceSample convert(std::uint32_t raw, Timestamp t) const;

  /// The keys of a sensor's config object, their types and ranges (the whole-file check uses it).
  static const std::vector<FieldSpec>& configFields();

 protected:
  Status onConfigure(const DeviceConfig& config) override;
  Status onActivate() override;
  Status onDeactivate() override;
  Status onCleanup() override;
  Status onShutdown() override;
  Status doTare() override;

 private:
  void samplingLoop();
  void stopSampling();

  std::shared_ptr<Clock> m_clock;
  BoardOpener m_opener;
  std::unique_ptr<AnalogInput> m_board;
  std::string m_device, m_board_name;
  unsigned m_subdevice = 0, m_channel = 0, m_range_index = 0;
  AnalogReference m_aref = AnalogReference::Differential;
  AnalogRange m_range;
  double m_uN_per_volt = 0.0, m_offset_v = 0.0;
  double m_rated_range_uN = 0.0;  ///< 0: none given
  double m_range_uN = 0.0, m_resolution_uN = 0.0, m_rate_hz = 1000.0;
  std::size_t m_capacity = 8192;
  std::atomic<double> m_tare_uN{0.0};

  std::thread m_thread;
  std::atomic<bool> m_stop{false};
  mutable std::mutex m_mutex;  // guards m_pending, m_recent, m_latest
  std::deque<ForceSample> m_pending;
  std::deque<double> m_recent_untared;  ///< the last samples before the tare, for tare()
  std::optional<ForceSample> m_latest;
  std::atomic<std::uint64_t> m_overflow{0};
};

}  // namespace umanip::comedi
