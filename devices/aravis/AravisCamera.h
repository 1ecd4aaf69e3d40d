// SPDX-License-Identifier: GPL-3.0-or-later
// A GenICam camera (GigE Vision / USB3 Vision) through Aravis 0.8, behind the devices/api Camera
// interface. The only place in the project that includes Aravis/GLib (DESIGN.md).
//
// Streaming: the camera owns one acquisition thread that pops buffers from the Aravis stream
// (arv_stream_timeout_pop_buffer), copies a complete Mono8/Mono16 image into a new Frame, pushes
// the buffer straight back, and publishes the frame into a one-slot mailbox: latestFrame() takes
// the newest, an untaken frame that is replaced is counted dropped, and so is a gap in the
// camera's frame ids (16-bit ids wrap; 0 is skipped by GigE cameras and is not a gap). An
// incomplete buffer (missing packets, size mismatch) is counted as a failure, never published.
// A lost connection (Aravis's control-lost signal, from any thread) is reported as a fault: the
// device leaves Active and the engine stops motion.
//
// Config (the device's object in the workstation config):
//   "device_id"       Aravis id: "Vendor-Serial", an address, or "Fake_1" (Aravis's fake camera)
//   "pixel_um"        sensor cell size in um (GenICam has no standard node for it): required
//   "pixel_format"    "Mono8" (default) or "Mono16"
//   "buffers"         stream buffers (default 8, 2..64)
//   "exposure_us", "gain", "frame_rate_hz"   optional initial settings
//   "enable_fake_interface"  true to make "Fake_1" discoverable (tests)
//   "interfaces"      optional list of Aravis interfaces to search ("GigEVision", "USB3Vision",
//                     "Fake"); the others are disabled process-wide (Aravis's setting is global)
//   "packet_resend"   GigE Vision: "auto" (default: Aravis asks for lost packets again when the
//                     camera advertises resend), "always", "never"
//   "frame_timeout_s" while streaming, no buffer at all (complete or not) for this long is a device
//                     fault (default 2 s, 0.1..60): a camera that was unplugged or powered off
//                     becomes a fault within it, long before GigE's heartbeat notices (~5 s)
// A "device_id" that is an IPv4 address is opened directly (a unicast to that address): no
// discovery broadcast on every network interface, which an id by name needs.
// Gain is in the camera's own units (dB on SFNC cameras with a float Gain, raw steps on cameras
// with only GainRaw, such as the fake camera): gainDb() says dB for the common case.
//
// Thread safety: lifecycle, settings and stream control from one controlling thread (the engine
// thread); latestFrame() and streamStats() from any thread.
#pragma once

#include <atomic>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "devices/api/Camera.h"
#include "devices/api/Clock.h"
#include "devices/api/ConfigFields.h"

namespace umanip::aravis {

class AravisCamera final : public Camera {
 public:
  /// label: the role ("fine"); clock stamps frames on the workstation's time base.
  AravisCamera(std::string label, std::shared_ptr<Clock> clock);
  ~AravisCamera() override;

  int widthPx() const noexcept override { return m_width; }
  int heightPx() const noexcept override { return m_height; }
  double pixelSizeUm() const noexcept override { return m_pixel_um; }
  PixelFormat pixelFormat() const noexcept override { return m_format; }
  double exposureUs() const noexcept override { return m_exposure_us.load(); }
  double gainDb() const noexcept override { return m_gain.load(); }
  double frameRateHz() const noexcept override { return m_rate_hz.load(); }
  double maxFrameRateHz() const noexcept override { return m_max_rate_hz; }
  /// The bounds the camera reported when it was configured (GenICam ExposureTime, Gain and
  /// AcquisitionFrameRate min/max).
  SettingRange exposureRangeUs() const noexcept override { return {m_exp_min, m_exp_max}; }
  SettingRange gainRangeDb() const noexcept override { return {m_gain_min, m_gain_max}; }
  SettingRange frameRateRangeHz() const noexcept override { return {m_rate_min, m_max_rate_hz}; }
  bool isStreaming() const noexcept override { return m_streaming.load(); }
  FramePtr latestFrame() override;
  StreamStats streamStats() const override;

  /// The keys of a camera's config object, their types and ranges (the whole-file check uses it).
  static const std::vector<FieldSpec>& configFields();

 protected:
  Status onConfigure(const DeviceConfig& config) override;
  Status onActivate() override;
  Status onDeactivate() override;
  Status onCleanup() override;
  Status onShutdown() override;
  Status doSetExposureUs(double exposure_us) override;
  Status doSetGainDb(double gain_db) override;
  Status doSetFrameRateHz(double rate_hz) override;
  Status doStartStream() override;
  Status doStopStream() override;

 private:
  struct Handles;  // the GObject pointers, kept out of this header
  void acquisitionLoop();
  void release();
  static void onControlLost(void* device, void* self);

  std::shared_ptr<Clock> m_clock;
  std::unique_ptr<Handles> m_h;
  int m_width = 0, m_height = 0;
  double m_pixel_um = 0.0;
  PixelFormat m_format = PixelFormat::Mono8;
  int m_buffers = 8;
  double m_frame_timeout_s = 2.0;
  std::string m_packet_resend = "auto";
  double m_max_rate_hz = 0.0;
  double m_exp_min = 0, m_exp_max = 0, m_gain_min = 0, m_gain_max = 0, m_rate_min = 0;
  std::atomic<double> m_exposure_us{0.0}, m_gain{0.0}, m_rate_hz{0.0};

  std::thread m_thread;
  std::atomic<bool> m_streaming{false};
  std::atomic<bool> m_stop{false};
  std::atomic<bool> m_control_lost{false};

  mutable std::mutex m_mailbox_mutex;  // guards m_mailbox and m_stats
  FramePtr m_mailbox;
  StreamStats m_stats;
  std::uint64_t m_sequence = 0;
  std::uint64_t m_last_frame_id = 0;
};

/// One camera Aravis can see, as discovery reports it (no connection is opened).
struct CameraListing {
  std::string id;        ///< what "device_id" takes: "Vendor-Serial" (or Aravis's own form)
  std::string protocol;  ///< "GigEVision", "USB3Vision", "Fake"
  std::string vendor, model, serial;
  std::string address;      ///< IP address (GigE Vision), empty for USB
  std::string physical_id;  ///< MAC address or USB bus position
};
/// The cameras on the given Aravis interfaces ("GigEVision", "USB3Vision", "Fake"; empty: the
/// interfaces Aravis enables by default). GigE Vision discovery broadcasts on every network
/// interface and waits for answers (Aravis: about one second). Enabling and disabling interfaces is
/// process-wide in Aravis: the list given stays in effect for later camera opens.
std::vector<CameraListing> listCameras(const std::vector<std::string>& interfaces);

}  // namespace umanip::aravis
