// SPDX-License-Identifier: GPL-3.0-or-later
// The real AnalogInput: comedilib (Debian's libcomedi-dev). The only file that includes it.
#include <comedilib.h>

#include "devices/comedi/AnalogInput.h"

namespace umanip::comedi {

namespace {

std::string lastComediError() {
  const char* e = comedi_strerror(comedi_errno());
  return e ? e : "unknown Comedi error";
}

unsigned toAref(AnalogReference r) {
  switch (r) {
    case AnalogReference::Ground:
      return AREF_GROUND;
    case AnalogReference::Common:
      return AREF_COMMON;
    case AnalogReference::Differential:
      return AREF_DIFF;
    case AnalogReference::Other:
      return AREF_OTHER;
  }
  return AREF_GROUND;
}

class ComediBoard final : public AnalogInput {
 public:
  ComediBoard(comedi_t* dev, std::string file) : m_dev(dev), m_file(std::move(file)) {}
  ~ComediBoard() override { comedi_close(m_dev); }
  ComediBoard(const ComediBoard&) = delete;
  ComediBoard& operator=(const ComediBoard&) = delete;

  std::string boardName() const override {
    const char* n = comedi_get_board_name(m_dev);
    return n ? n : "";
  }

  Expected<unsigned> analogInputSubdevice(int subdevice) override {
    if (subdevice < 0) {
      const int s = comedi_find_subdevice_by_type(m_dev, COMEDI_SUBD_AI, 0);
      if (s < 0) {
        return makeError(ErrorCode::NotSupported,
                         m_file + " (" + boardName() + ") has no analog-input subdevice");
      }
      return static_cast<unsigned>(s);
    }
    const int n = comedi_get_n_subdevices(m_dev);
    if (subdevice >= n) {
      return makeError(ErrorCode::InvalidArgument, m_file +
                                                       ": subdevice=" + std::to_string(subdevice) +
                                                       " but the board has " + std::to_string(n));
    }
    if (comedi_get_subdevice_type(m_dev, static_cast<unsigned>(subdevice)) != COMEDI_SUBD_AI) {
      return makeError(
          ErrorCode::InvalidArgument,
          m_file + ": subdevice=" + std::to_string(subdevice) + " is not an analog input");
    }
    return static_cast<unsigned>(subdevice);
  }

  Expected<AnalogRange> channelRange(unsigned subdevice, unsigned channel,
                                     unsigned range) override {
    const int channels = comedi_get_n_channels(m_dev, subdevice);
    if (channels < 0 || channel >= static_cast<unsigned>(channels)) {
      return makeError(ErrorCode::InvalidArgument, m_file + ": channel=" + std::to_string(channel) +
                                                       " but subdevice " +
                                                       std::to_string(subdevice) + " has " +
                                                       std::to_string(channels) + " channels");
    }
    const int ranges = comedi_get_n_ranges(m_dev, subdevice, channel);
    if (ranges < 0 || range >= static_cast<unsigned>(ranges)) {
      return makeError(ErrorCode::InvalidArgument,
                       m_file + ": range=" + std::to_string(range) + " but channel " +
                           std::to_string(channel) + " has " + std::to_string(ranges) + " ranges");
    }
    comedi_range* r = comedi_get_range(m_dev, subdevice, channel, range);
    if (!r) {
      return makeError(
          ErrorCode::HardwareFault,
          m_file + ": reading range " + std::to_string(range) + ": " + lastComediError());
    }
    if (r->unit != UNIT_volt) {
      return makeError(ErrorCode::InvalidArgument,
                       m_file + ": range=" + std::to_string(range) + " is not in volts");
    }
    const lsampl_t maxdata = comedi_get_maxdata(m_dev, subdevice, channel);
    if (maxdata == 0) {
      return makeError(ErrorCode::HardwareFault, m_file + ": channel " + std::to_string(channel) +
                                                     " reports no resolution (maxdata 0)");
    }
    return AnalogRange{r->min, r->max, maxdata};
  }

  Expected<std::uint32_t> read(unsigned subdevice, unsigned channel, unsigned range,
                               AnalogReference aref) override {
    lsampl_t v = 0;
    if (comedi_data_read(m_dev, subdevice, channel, range, toAref(aref), &v) < 0) {
      return makeError(ErrorCode::HardwareFault, "comedi_data_read on " + m_file + " channel " +
                                                     std::to_string(channel) + ": " +
                                                     lastComediError());
    }
    return static_cast<std::uint32_t>(v);
  }

 private:
  comedi_t* m_dev;
  std::string m_file;
};

}  // namespace

Expected<std::unique_ptr<AnalogInput>> openComediBoard(const std::string& device) {
  comedi_t* dev = comedi_open(device.c_str());
  if (!dev) {
    return makeError(ErrorCode::NotConnected,
                     "cannot open Comedi device " + device + ": " + lastComediError());
  }
  return std::unique_ptr<AnalogInput>(std::make_unique<ComediBoard>(dev, device));
}

}  // namespace umanip::comedi
