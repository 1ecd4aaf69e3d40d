// SPDX-License-Identifier: GPL-3.0-or-later
// A camera as the engine sees it: settings, a stream, and a latest-frame mailbox. Frames are never
// queued: latestFrame() returns the newest complete frame, older ones are dropped and counted
// (Aravis's try_pop_buffer semantics; the engine must not fall behind the camera).
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include <opencv2/core/mat.hpp>

#include "devices/api/Clock.h"
#include "devices/api/Device.h"

namespace umanip {

enum class PixelFormat : std::uint8_t { Mono8, Mono16 };
std::string_view pixelFormatName(PixelFormat f) noexcept;

/// One image from a camera. Immutable once published; shared by pointer across threads.
struct Frame {
  cv::Mat image;               ///< CV_8UC1 (Mono8) or CV_16UC1 (Mono16), width x height
  std::uint64_t sequence = 0;  ///< per camera, +1 per exposed frame (gaps = dropped frames)
  Timestamp timestamp{0};      ///< mid-exposure time on the workstation clock
  PixelFormat format = PixelFormat::Mono8;
  double exposure_us = 0.0;
  double gain_db = 0.0;
  std::string camera;  ///< label of the camera that took it
};
using FramePtr = std::shared_ptr<const Frame>;

struct StreamStats {
  std::uint64_t delivered = 0;  ///< frames handed out by latestFrame()
  std::uint64_t dropped = 0;    ///< frames replaced in the mailbox before anyone took them, or lost
  std::uint64_t failures = 0;   ///< incomplete or corrupt frames
  /// Transport statistics where the stream keeps them (GigE Vision: Aravis's GVSP receiver), 0
  /// elsewhere: packets lost on the wire and asked for again, packets the camera did resend, and
  /// packets still missing when a frame was given up (its frame is then a failure).
  std::uint64_t resend_requests = 0;
  std::uint64_t resent_packets = 0;
  std::uint64_t missing_packets = 0;
};

/// The closed interval a setting of a device accepts now.
struct SettingRange {
  double min = 0.0;
  double max = 0.0;
};

/// Thread safety: latestFrame() and streamStats() may be called from any thread; settings and
/// stream control from the engine thread.
class Camera : public Device {
 public:
  using Device::Device;

  virtual int widthPx() const noexcept = 0;
  virtual int heightPx() const noexcept = 0;
  /// Sensor cell size in micrometres (square cells).
  virtual double pixelSizeUm() const noexcept = 0;
  virtual PixelFormat pixelFormat() const noexcept = 0;

  Status setExposureUs(double exposure_us);
  virtual double exposureUs() const noexcept = 0;
  Status setGainDb(double gain_db);
  virtual double gainDb() const noexcept = 0;
  Status setFrameRateHz(double rate_hz);
  virtual double frameRateHz() const noexcept = 0;
  virtual double maxFrameRateHz() const noexcept = 0;
  /// What setExposureUs, setGainDb and setFrameRateHz accept now (the exposure's maximum may
  /// follow the frame period; the frame rate's maximum is maxFrameRateHz()). The operator's
  /// controls take their bounds from these.
  virtual SettingRange exposureRangeUs() const noexcept = 0;
  virtual SettingRange gainRangeDb() const noexcept = 0;
  virtual SettingRange frameRateRangeHz() const noexcept = 0;

  Status startStream();
  Status stopStream();
  virtual bool isStreaming() const noexcept = 0;

  /// The newest complete frame not yet taken, or nullptr. Never blocks.
  virtual FramePtr latestFrame() = 0;
  virtual StreamStats streamStats() const = 0;
  std::uint64_t droppedFrames() const { return streamStats().dropped; }

 protected:
  virtual Status doSetExposureUs(double exposure_us) = 0;
  virtual Status doSetGainDb(double gain_db) = 0;
  virtual Status doSetFrameRateHz(double rate_hz) = 0;
  virtual Status doStartStream() = 0;
  virtual Status doStopStream() = 0;
  /// A reopened camera streams again (the workstation's cameras always stream).
  Status onReopened() override { return doStartStream(); }
};

}  // namespace umanip
