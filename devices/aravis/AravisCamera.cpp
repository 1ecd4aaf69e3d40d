// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/aravis/AravisCamera.h"

#include <algorithm>
#include <arpa/inet.h>
#include <chrono>
#include <cstring>

#include <arv.h>

#include "devices/api/Checks.h"

namespace umanip::aravis {

namespace {

// Aravis's interface singletons (device list, camera creation) are not thread safe.
std::mutex& interfaceMutex() {
  static std::mutex m;
  return m;
}

/// The one GError -> Status conversion; frees the error.
Status fromGError(GError* error, const std::string& what,
                  ErrorCode code = ErrorCode::HardwareFault) {
  if (!error) {
    return {};
  }
  std::string msg = what + ": " + (error->message ? error->message : "unknown Aravis error");
  g_clear_error(&error);
  return makeError(code, msg);
}

}  // namespace

struct AravisCamera::Handles {
  ArvCamera* camera = nullptr;
  ArvStream* stream = nullptr;
  gulong lost_handler = 0;
};

AravisCamera::AravisCamera(std::string label, std::shared_ptr<Clock> clock)
    : Camera({std::move(label), "camera", "", "", ""}),
      m_clock(std::move(clock)),
      m_h(std::make_unique<Handles>()) {}

AravisCamera::~AravisCamera() {
  (void)doStopStream();
  release();
}

void AravisCamera::onControlLost(void* /*device*/, void* self) {
  // Any thread (Aravis's heartbeat or USB event thread): only flags; the acquisition thread and
  // the next call report the fault.
  static_cast<AravisCamera*>(self)->m_control_lost.store(true);
}

void AravisCamera::release() {
  if (m_h->camera) {
    if (m_h->lost_handler) {
      g_signal_handler_disconnect(arv_camera_get_device(m_h->camera), m_h->lost_handler);
      m_h->lost_handler = 0;
    }
    g_clear_object(&m_h->camera);
  }
}

const std::vector<FieldSpec>& AravisCamera::configFields() {
  using namespace field;
  static const std::vector<FieldSpec> fields = {
      text("driver", {"aravis"}),
      text("device_id", {}, true),
      number("pixel_um", 1e-3, 1e3, true),
      text("pixel_format", {"Mono8", "Mono16"}),
      integer("buffers", 2, 64),
      number("exposure_us", 0.0, 1e8, false, true),
      number("gain", -1e6, 1e6),
      number("frame_rate_hz", 0.0, 1e5, false, true),
      number("frame_timeout_s", 0.1, 60),
      flag("enable_fake_interface"),
      textList("interfaces", {"GigEVision", "USB3Vision", "Fake"}),
      text("packet_resend", {"auto", "always", "never"}),
  };
  return fields;
}

Status AravisCamera::onConfigure(const DeviceConfig& config) {
  const std::string who = describe();
  if (Status s = checkFields(config, "", configFields()); !s) {
    return s.withContext(who);
  }
  m_frame_timeout_s = config.value("frame_timeout_s", 2.0);
  m_packet_resend = config.value("packet_resend", std::string("auto"));
  auto id = config.find("device_id");
  if (id == config.end() || !id->is_string() || id->get<std::string>().empty()) {
    return makeError(
        ErrorCode::InvalidArgument,
        who + ": config needs \"device_id\" (an Aravis camera id, e.g. Vendor-Serial)");
  }
  auto pix = config.find("pixel_um");
  if (pix == config.end() || !pix->is_number()) {
    return makeError(ErrorCode::InvalidArgument,
                     who + ": config needs \"pixel_um\" (sensor cell size in um)");
  }
  m_pixel_um = pix->get<double>();
  if (Status s = checkPositive(who, "pixel_um", m_pixel_um); !s) {
    return s;
  }
  m_buffers = config.value("buffers", 8);
  if (m_buffers < 2 || m_buffers > 64) {
    return makeError(ErrorCode::OutOfRange,
                     who + ": buffers=" + std::to_string(m_buffers) + " is outside [2, 64]");
  }
  std::string fmt = config.value("pixel_format", std::string("Mono8"));
  if (fmt != "Mono8" && fmt != "Mono16") {
    return makeError(ErrorCode::InvalidArgument,
                     who + ": pixel_format=" + fmt + " is not supported (Mono8 or Mono16)");
  }
  m_format = fmt == "Mono8" ? PixelFormat::Mono8 : PixelFormat::Mono16;

  release();
  GError* err = nullptr;
  {
    std::lock_guard lock(interfaceMutex());
    if (config.value("enable_fake_interface", false)) {
      arv_enable_interface("Fake");
    }
    // "interfaces": search only these (e.g. ["Fake"] in tests: no GigE discovery broadcast).
    if (auto only = config.find("interfaces"); only != config.end() && only->is_array()) {
      for (unsigned i = 0; i < arv_get_n_interfaces(); ++i) {
        std::string name = arv_get_interface_id(i);
        bool wanted = false;
        for (const auto& n : *only) {
          wanted = wanted || (n.is_string() && n.get<std::string>() == name);
        }
        if (wanted) {
          arv_enable_interface(name.c_str());
        } else {
          arv_disable_interface(name.c_str());
        }
      }
    }
    // An address is opened by a unicast to it; a name needs the device list, which discovery
    // (a broadcast on every interface) fills.
    in_addr addr{};
    if (inet_pton(AF_INET, id->get<std::string>().c_str(), &addr) != 1) {
      arv_update_device_list();
    }
    m_h->camera = arv_camera_new(id->get<std::string>().c_str(), &err);
  }
  if (!m_h->camera) {
    return fromGError(err, who + ": cannot open camera '" + id->get<std::string>() + "'",
                      ErrorCode::NotConnected);
  }
  arv_camera_set_pixel_format(
      m_h->camera, fmt == "Mono8" ? ARV_PIXEL_FORMAT_MONO_8 : ARV_PIXEL_FORMAT_MONO_16, &err);
  if (err) {
    release();
    return fromGError(err, who + ": pixel format " + fmt);
  }
  // The camera's own identity (GenICam DeviceVendorName, DeviceModelName, DeviceSerialNumber):
  // calibrations are stored per physical camera, not per role. A camera without one of the nodes
  // leaves it empty.
  auto text = [this](const char* (*get)(ArvCamera*, GError**)) {
    GError* e = nullptr;
    const char* v = get(m_h->camera, &e);
    g_clear_error(&e);
    return std::string(v ? v : "");
  };
  setIdentity(text(&arv_camera_get_vendor_name), text(&arv_camera_get_model_name),
              text(&arv_camera_get_device_serial_number));
  gint x = 0, y = 0, w = 0, h = 0;
  arv_camera_get_region(m_h->camera, &x, &y, &w, &h, &err);
  if (err) {
    release();
    return fromGError(err, who + ": reading the image size");
  }
  m_width = w;
  m_height = h;
  arv_camera_get_exposure_time_bounds(m_h->camera, &m_exp_min, &m_exp_max, &err);
  if (!err) {
    arv_camera_get_gain_bounds(m_h->camera, &m_gain_min, &m_gain_max, &err);
  }
  if (!err) {
    arv_camera_get_frame_rate_bounds(m_h->camera, &m_rate_min, &m_max_rate_hz, &err);
  }
  if (!err) {
    m_exposure_us.store(arv_camera_get_exposure_time(m_h->camera, &err));
  }
  if (!err) {
    m_gain.store(arv_camera_get_gain(m_h->camera, &err));
  }
  if (!err) {
    m_rate_hz.store(arv_camera_get_frame_rate(m_h->camera, &err));
  }
  if (err) {
    release();
    return fromGError(err, who + ": reading exposure, gain and frame-rate bounds");
  }
  m_control_lost.store(false);
  m_h->lost_handler = g_signal_connect(arv_camera_get_device(m_h->camera), "control-lost",
                                       G_CALLBACK(&AravisCamera::onControlLost), this);
  // Optional initial settings go through the checked setters.
  if (config.contains("exposure_us")) {
    if (Status s = doSetExposureUs(config.value("exposure_us", 0.0)); !s) {
      return s;
    }
  }
  if (config.contains("gain")) {
    if (Status s = doSetGainDb(config.value("gain", 0.0)); !s) {
      return s;
    }
  }
  if (config.contains("frame_rate_hz")) {
    if (Status s = doSetFrameRateHz(config.value("frame_rate_hz", 0.0)); !s) {
      return s;
    }
  }
  return {};
}

Status AravisCamera::onActivate() {
  if (m_control_lost.load()) {
    return makeError(ErrorCode::NotConnected, "connection to the camera was lost");
  }
  return {};
}

Status AravisCamera::onDeactivate() {
  return doStopStream();
}

Status AravisCamera::onCleanup() {
  // After a fault the stream thread and the stream may still exist (reopen cleans up from
  // Unconfigured): stop them before the camera object goes.
  Status s = doStopStream();
  release();
  return m_control_lost.load() ? Status{} : s;
}

Status AravisCamera::onShutdown() {
  Status s = doStopStream();
  release();
  return s;
}

Status AravisCamera::doSetExposureUs(double exposure_us) {
  if (Status s = checkInRange(describe(), "exposure_us", exposure_us, m_exp_min, m_exp_max); !s) {
    return s;
  }
  GError* err = nullptr;
  arv_camera_set_exposure_time(m_h->camera, exposure_us, &err);
  if (err) {
    return fromGError(err, describe() + ": setting exposure");
  }
  m_exposure_us.store(arv_camera_get_exposure_time(m_h->camera, &err));
  return fromGError(err, describe() + ": reading exposure back");
}

Status AravisCamera::doSetGainDb(double gain) {
  if (Status s = checkInRange(describe(), "gain", gain, m_gain_min, m_gain_max); !s) {
    return s;
  }
  GError* err = nullptr;
  arv_camera_set_gain(m_h->camera, gain, &err);
  if (err) {
    return fromGError(err, describe() + ": setting gain");
  }
  m_gain.store(arv_camera_get_gain(m_h->camera, &err));
  return fromGError(err, describe() + ": reading gain back");
}

Status AravisCamera::doSetFrameRateHz(double rate_hz) {
  if (Status s = checkInRange(describe(), "frame_rate_hz", rate_hz, m_rate_min, m_max_rate_hz);
      !s) {
    return s;
  }
  GError* err = nullptr;
  arv_camera_set_frame_rate(m_h->camera, rate_hz, &err);
  if (err) {
    return fromGError(err, describe() + ": setting frame rate");
  }
  m_rate_hz.store(arv_camera_get_frame_rate(m_h->camera, &err));
  return fromGError(err, describe() + ": reading frame rate back");
}

Status AravisCamera::doStartStream() {
  if (m_streaming.load()) {
    return {};
  }
  if (m_control_lost.load()) {
    return reportFault(makeError(ErrorCode::NotConnected, "connection to the camera was lost"));
  }
  GError* err = nullptr;
  m_h->stream = arv_camera_create_stream(m_h->camera, nullptr, nullptr, &err);
  if (!m_h->stream) {
    return fromGError(err, describe() + ": creating the stream");
  }
  // GigE Vision: Aravis asks for lost packets again only when the camera says it can resend
  // (its GVCP capability); "always" asks anyway, "never" never asks.
  if (ARV_IS_GV_STREAM(m_h->stream) && m_packet_resend != "auto") {
    g_object_set(m_h->stream, "packet-resend",
                 m_packet_resend == "always" ? ARV_GV_STREAM_PACKET_RESEND_ALWAYS
                                             : ARV_GV_STREAM_PACKET_RESEND_NEVER,
                 nullptr);
  }
  guint payload = arv_camera_get_payload(m_h->camera, &err);
  if (err) {
    g_clear_object(&m_h->stream);
    return fromGError(err, describe() + ": reading the payload size");
  }
  for (int i = 0; i < m_buffers; ++i) {
    arv_stream_push_buffer(m_h->stream, arv_buffer_new_allocate(payload));
  }
  arv_camera_set_acquisition_mode(m_h->camera, ARV_ACQUISITION_MODE_CONTINUOUS, &err);
  if (!err) {
    arv_camera_start_acquisition(m_h->camera, &err);
  }
  if (err) {
    g_clear_object(&m_h->stream);
    return fromGError(err, describe() + ": starting acquisition");
  }
  {
    std::lock_guard lock(m_mailbox_mutex);
    m_mailbox.reset();
    m_last_frame_id = 0;
  }
  m_stop.store(false);
  m_streaming.store(true);
  m_thread = std::thread([this] { acquisitionLoop(); });
  return {};
}

Status AravisCamera::doStopStream() {
  if (!m_streaming.exchange(false)) {
    return {};
  }
  m_stop.store(true);
  if (m_thread.joinable()) {
    m_thread.join();
  }
  GError* err = nullptr;
  if (m_h->camera) {
    arv_camera_stop_acquisition(m_h->camera, &err);
  }
  if (m_h->stream) {
    arv_stream_set_emit_signals(m_h->stream, FALSE);  // blocks until any callback returned
    g_clear_object(&m_h->stream);
  }
  // A lost camera cannot be told to stop: that is not a new error.
  if (m_control_lost.load()) {
    g_clear_error(&err);
  }
  return fromGError(err, describe() + ": stopping acquisition");
}

void AravisCamera::acquisitionLoop() {
  const int cv_type = m_format == PixelFormat::Mono8 ? CV_8UC1 : CV_16UC1;
  const std::size_t bpp = m_format == PixelFormat::Mono8 ? 1 : 2;
  const bool gige = ARV_IS_GV_STREAM(m_h->stream);
  auto last_buffer = std::chrono::steady_clock::now();
  const auto frame_timeout = std::chrono::duration<double>(m_frame_timeout_s);
  while (!m_stop.load()) {
    if (m_control_lost.load()) {
      (void)reportFault(makeError(ErrorCode::NotConnected, "connection to the camera was lost"));
      return;
    }
    ArvBuffer* buf = arv_stream_timeout_pop_buffer(m_h->stream, 100'000);  // 100 ms
    if (gige) {
      // The GVSP receiver's own counters (its thread writes them; a torn read is impossible for
      // an aligned 64-bit counter on the platforms Aravis supports, and a stale one is harmless).
      const guint64 requests = arv_stream_get_info_uint64_by_name(m_h->stream, "n_resend_requests");
      const guint64 resent = arv_stream_get_info_uint64_by_name(m_h->stream, "n_resent_packets");
      const guint64 missing = arv_stream_get_info_uint64_by_name(m_h->stream, "n_missing_packets");
      std::lock_guard lock(m_mailbox_mutex);
      m_stats.resend_requests = requests;
      m_stats.resent_packets = resent;
      m_stats.missing_packets = missing;
    }
    if (!buf) {
      // Nothing at all, not even an incomplete frame: the camera stopped sending (unplugged,
      // powered off, its network gone). A fault now, not when the heartbeat gives up.
      if (std::chrono::steady_clock::now() - last_buffer > frame_timeout) {
        (void)reportFault(makeError(ErrorCode::Timeout,
                                    "no frame for " + formatNumber(m_frame_timeout_s) +
                                        " s: the camera stopped sending (cable, power, network)"));
        return;
      }
      continue;
    }
    last_buffer = std::chrono::steady_clock::now();
    size_t size = 0;
    const void* data = nullptr;
    bool ok = arv_buffer_get_status(buf) == ARV_BUFFER_STATUS_SUCCESS &&
              arv_buffer_get_payload_type(buf) == ARV_BUFFER_PAYLOAD_TYPE_IMAGE;
    gint w = 0, h = 0;
    if (ok) {
      data = arv_buffer_get_image_data(buf, &size);
      w = arv_buffer_get_image_width(buf);
      h = arv_buffer_get_image_height(buf);
      ok = data && w == m_width && h == m_height &&
           size >= static_cast<size_t>(w) * static_cast<size_t>(h) * bpp;
    }
    if (!ok) {
      arv_stream_push_buffer(m_h->stream, buf);
      std::lock_guard lock(m_mailbox_mutex);
      ++m_stats.failures;
      continue;
    }
    auto frame = std::make_shared<Frame>();
    frame->image = cv::Mat(h, w, cv_type);
    std::memcpy(frame->image.data, data, static_cast<size_t>(w) * static_cast<size_t>(h) * bpp);
    const std::uint64_t frame_id = arv_buffer_get_frame_id(buf);
    arv_stream_push_buffer(m_h->stream, buf);  // never hold an Aravis buffer longer than the copy

    frame->format = m_format;
    frame->exposure_us = m_exposure_us.load();
    frame->gain_db = m_gain.load();
    frame->camera = label();
    // Stamped on the workstation clock when received, minus half the exposure: mid-exposure to
    // within the transfer time (the device's own timestamp is on another clock).
    frame->timestamp = m_clock->now() - fromSeconds(frame->exposure_us * 0.5e-6);
    std::lock_guard lock(m_mailbox_mutex);
    // Frame ids are 16-bit on GigE and wrap (0 is skipped): unwrap them into the sequence, so a
    // gap in Frame::sequence is a frame the camera exposed and we never received.
    std::uint64_t advance = 1;
    if (m_last_frame_id != 0 && frame_id > m_last_frame_id) {
      advance = frame_id - m_last_frame_id;
    }
    m_stats.dropped += advance - 1;
    m_last_frame_id = frame_id >= 0xffff ? 0 : frame_id;
    m_sequence += advance;
    frame->sequence = m_sequence;
    if (m_mailbox) {
      ++m_stats.dropped;  // replaced before anyone took it
    }
    m_mailbox = std::move(frame);
  }
}

FramePtr AravisCamera::latestFrame() {
  std::lock_guard lock(m_mailbox_mutex);
  FramePtr f = std::move(m_mailbox);
  m_mailbox.reset();
  if (f) {
    ++m_stats.delivered;
  }
  return f;
}

StreamStats AravisCamera::streamStats() const {
  std::lock_guard lock(m_mailbox_mutex);
  return m_stats;
}

std::vector<CameraListing> listCameras(const std::vector<std::string>& interfaces) {
  std::lock_guard lock(interfaceMutex());
  if (!interfaces.empty()) {
    for (unsigned i = 0; i < arv_get_n_interfaces(); ++i) {
      const std::string name = arv_get_interface_id(i);
      if (std::find(interfaces.begin(), interfaces.end(), name) != interfaces.end()) {
        arv_enable_interface(name.c_str());
      } else {
        arv_disable_interface(name.c_str());
      }
    }
  }
  arv_update_device_list();
  auto text = [](const char* s) { return std::string(s ? s : ""); };
  std::vector<CameraListing> out;
  for (unsigned i = 0; i < arv_get_n_devices(); ++i) {
    out.push_back({text(arv_get_device_id(i)), text(arv_get_device_protocol(i)),
                   text(arv_get_device_vendor(i)), text(arv_get_device_model(i)),
                   text(arv_get_device_serial_nbr(i)), text(arv_get_device_address(i)),
                   text(arv_get_device_physical_id(i))});
  }
  return out;
}

}  // namespace umanip::aravis
