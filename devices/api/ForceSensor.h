// SPDX-License-Identifier: GPL-3.0-or-later
// A force sensor (capacitive probe or gripper sensor), sampled at 1 kHz or more by its own
// acquisition; the engine drains the samples that arrived since its last tick.
#pragma once

#include <cstdint>
#include <vector>

#include "devices/api/Clock.h"
#include "devices/api/Device.h"

namespace umanip {

struct ForceSample {
  Timestamp t{0};
  double force_uN = 0.0;  ///< tared force along the sensing axis
  bool saturated =
      false;  ///< the raw reading is at a range limit: force_uN is a bound, not a value
};

/// Thread safety: takeSamples()/latestSample() from one consumer (the engine thread); tare from the
/// engine thread.
class ForceSensor : public Device {
 public:
  using Device::Device;

  virtual double rangeUN() const noexcept = 0;       ///< |F| measurable before saturation
  virtual double resolutionUN() const noexcept = 0;  ///< smallest step of the reading
  virtual double sampleRateHz() const noexcept = 0;

  /// Zero the reading at the current load.
  Status tare();
  /// Every sample since the previous call, oldest first (bounded buffer; see overflowCount()).
  virtual Expected<std::vector<ForceSample>> takeSamples() = 0;
  /// The newest sample, or an error when none has arrived yet.
  virtual Expected<ForceSample> latestSample() const = 0;
  /// Samples lost because the consumer did not drain the buffer in time.
  virtual std::uint64_t overflowCount() const noexcept = 0;

 protected:
  virtual Status doTare() = 0;
};

}  // namespace umanip
