// SPDX-License-Identifier: GPL-3.0-or-later
// The seam between the force-sensor backend and Comedi: the few board calls the backend needs
// (find the analog-input subdevice, a channel's voltage range and resolution, one sample). The real
// implementation (ComediBoard.cpp) wraps comedi_open, comedi_find_subdevice_by_type,
// comedi_get_range, comedi_get_maxdata and comedi_data_read; a test implements a board of its own,
// so the backend's conversion, tare, saturation and faults are tested without a DAQ or the kernel's
// comedi modules.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "devices/api/Status.h"

namespace umanip::comedi {

/// How the input is referenced (Comedi's AREF_GROUND, AREF_COMMON, AREF_DIFF, AREF_OTHER).
enum class AnalogReference : std::uint8_t { Ground, Common, Differential, Other };

/// A channel's input range: raw 0 reads min_v, raw maxdata reads max_v (linear, as
/// comedi_to_phys converts).
struct AnalogRange {
  double min_v = 0.0;
  double max_v = 0.0;
  std::uint32_t maxdata = 0;
};

/// One data-acquisition board. Thread safety: one thread at a time (the sensor serializes).
class AnalogInput {
 public:
  virtual ~AnalogInput() = default;
  /// The board's name (comedi_get_board_name), for messages and `check`.
  virtual std::string boardName() const = 0;
  /// The analog-input subdevice: `subdevice` when it is one (>= 0), else the board's first.
  virtual Expected<unsigned> analogInputSubdevice(int subdevice) = 0;
  /// The voltage range of channel at range index `range`: errors name a channel or range the
  /// subdevice does not have (and how many it has), or a range that is not in volts.
  virtual Expected<AnalogRange> channelRange(unsigned subdevice, unsigned channel,
                                             unsigned range) = 0;
  /// One raw sample (comedi_data_read).
  virtual Expected<std::uint32_t> read(unsigned subdevice, unsigned channel, unsigned range,
                                       AnalogReference aref) = 0;
};

/// Opens a Comedi device file ("/dev/comedi0"): NotConnected naming it when it cannot be opened.
Expected<std::unique_ptr<AnalogInput>> openComediBoard(const std::string& device);

}  // namespace umanip::comedi
