// SPDX-License-Identifier: GPL-3.0-or-later
// The motorized zoom and focus of the top microscope. Both drives have a finite speed: while the
// zoom motor turns the magnification changes continuously (thesis 5.2.2), so zoom() is a readout,
// not the last command.
#pragma once

#include "devices/api/Device.h"

namespace umanip {

/// Thread safety: engine thread only.
class ZoomFocus : public Device {
 public:
  using Device::Device;

  virtual double minZoom() const noexcept = 0;
  virtual double maxZoom() const noexcept = 0;
  Status setZoom(double zoom);  ///< refused outside [minZoom, maxZoom]
  virtual Expected<double> zoom() const = 0;
  virtual double targetZoom() const noexcept = 0;
  virtual bool zoomMoving() const noexcept = 0;

  virtual double minFocusUm() const noexcept = 0;
  virtual double maxFocusUm() const noexcept = 0;
  Status setFocusUm(double focus_um);  ///< refused outside [minFocusUm, maxFocusUm]
  virtual Expected<double> focusUm() const = 0;
  virtual bool focusMoving() const noexcept = 0;

 protected:
  virtual Status doSetZoom(double zoom) = 0;
  virtual Status doSetFocusUm(double focus_um) = 0;
};

/// Backlight: intensity from 0 (off) to 1 (full).
class Light : public Device {
 public:
  using Device::Device;
  Status setIntensity(double level);  ///< refused outside [0, 1]
  virtual double intensity() const noexcept = 0;

 protected:
  virtual Status doSetIntensity(double level) = 0;
};

}  // namespace umanip
