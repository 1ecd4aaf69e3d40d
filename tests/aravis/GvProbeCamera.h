// SPDX-License-Identifier: GPL-3.0-or-later
// A microscope camera for lab tests without hardware: Aravis's in-process GigE Vision fake camera
// on 127.0.0.1 (real GVCP/GVSP over UDP, so the product's Aravis backend runs as against a GigE
// camera), whose every frame is rendered from where the GCS peer's stage is at that instant: a dark
// probe (a bar with two parallel edges tapering to a point) on a bright backlit background, with a
// little sensor noise, its tip at the pixel a fixed affine camera model gives for the peer's x-y
// axis positions. The loop is then closed for real: the image follows the stage.
//   GvCameraPortLock  one GigE Vision fake camera per machine at a time (see its comment)
//   CameraModel       the test's own truth: stage x-y (um) -> tip pixel
//   GvProbeCamera     the fake camera and its renderer (arv_fake_camera_set_fill_pattern)
// Thread safety: construct and destroy on the test's thread; the renderer runs in the fake
// camera's thread and reads only the peer (thread-safe) and immutable state; framesRendered() any
// thread. Destroy the camera before the peer.
#pragma once

#include <algorithm>
#include <arpa/inet.h>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <fcntl.h>
#include <netinet/in.h>
#include <random>
#include <string>
#include <sys/file.h>
#include <sys/socket.h>
#include <thread>
#include <unistd.h>
#include <vector>

#include <Eigen/Core>

#include "tests/pigcs/GcsPeer.h"

// GLib's headers name a struct member `signals`, which Qt defines as a keyword macro: a test that
// includes Qt first would not compile.
#pragma push_macro("signals")
#undef signals
#include <arv.h>
#pragma pop_macro("signals")

namespace umanip::test {

/// A GigE Vision fake camera binds its control port (UDP 3956 on 127.0.0.1) without address reuse,
/// so only one can run on a machine; and a second one that fails to bind still reports that it runs
/// (Aravis 0.8.26 ignores the bind result), after which a client would talk to the first one's
/// camera. Every copy of a test that starts one (any build tree, any process on the machine) takes
/// this lock first (flock: released if the process dies), then waits for the port to be free of
/// anyone else's.
class GvCameraPortLock {
 public:
  GvCameraPortLock() = default;
  ~GvCameraPortLock() {
    if (m_fd >= 0) {
      ::flock(m_fd, LOCK_UN);
      ::close(m_fd);
    }
  }
  GvCameraPortLock(const GvCameraPortLock&) = delete;
  GvCameraPortLock& operator=(const GvCameraPortLock&) = delete;

  /// Waits at most `limit` for the lock and the free port; false with why() otherwise.
  bool acquire(std::chrono::milliseconds limit) {
    const auto until = std::chrono::steady_clock::now() + limit;
    // /tmp itself, not $TMPDIR: every process on the machine must agree on the file. Read-only is
    // enough for flock, and opens a file another user created.
    const std::string path = "/tmp/umanip-gv-fake-camera-3956.lock";
    m_fd = ::open(path.c_str(), O_RDONLY | O_CREAT | O_CLOEXEC, 0666);
    if (m_fd < 0) {
      m_why = "cannot open " + path + ": " + std::strerror(errno);
      return false;
    }
    while (::flock(m_fd, LOCK_EX | LOCK_NB) != 0) {
      if (std::chrono::steady_clock::now() > until) {
        m_why = "another process held " + path + " for too long";
        return false;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    while (!portFree()) {
      if (std::chrono::steady_clock::now() > until) {
        m_why = "UDP 127.0.0.1:3956 (GVCP) stays in use by another program";
        return false;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    return true;
  }
  const std::string& why() const { return m_why; }

 private:
  static bool portFree() {
    const int s = ::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (s < 0) {
      return false;
    }
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = htons(3956);
    const bool ok = ::bind(s, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
    ::close(s);
    return ok;
  }

  int m_fd = -1;
  std::string m_why;
};

/// Where the probe tip appears for the stage's x-y position: u = u0 + A (x - x0), a magnification
/// k (px per um) and a small rotation of the camera on the microscope. z is not seen (in focus).
struct CameraModel {
  double u0_px = 256.0, v0_px = 256.0;  ///< the tip when the stage is at (x0, y0)
  double x0_um = 7500.0, y0_um = 7500.0;
  double k_px_per_um = 0.25;  ///< about a 4 um/px microscope
  double rotation_rad = 0.12;

  /// d(u, v) / d(x, y), px per um.
  Eigen::Matrix2d jacobian() const {
    const double c = std::cos(rotation_rad), s = std::sin(rotation_rad);
    return k_px_per_um * (Eigen::Matrix2d() << c, -s, s, c).finished();
  }
  Eigen::Vector2d tipPx(double x_um, double y_um) const {
    return Eigen::Vector2d(u0_px, v0_px) + jacobian() * Eigen::Vector2d(x_um - x0_um, y_um - y0_um);
  }
  /// The stage x-y that puts the tip at (u, v).
  Eigen::Vector2d stageUm(const Eigen::Vector2d& px) const {
    return Eigen::Vector2d(x0_um, y0_um) +
           jacobian().inverse() * (px - Eigen::Vector2d(u0_px, v0_px));
  }
};

/// The probe as drawn: its axis direction, width and point, grey levels and noise.
struct ProbeLook {
  double axis_angle_rad = 0.35;  ///< from the holder to the tip (u right, v down): right, down
  double half_width_px = 12.0;
  double point_length_px = 28.0;  ///< the taper from the full width to the tip
  double edge_px = 1.2;           ///< width of the blurred edge
  double background = 205.0, probe = 45.0;
  double noise_sigma = 2.5;
};

class GvProbeCamera {
 public:
  /// Starts the fake camera on 127.0.0.1 with this serial (Aravis device id "Aravis-<serial>").
  /// Take a GvCameraPortLock first.
  GvProbeCamera(pigcs::test::GcsPeer& peer, CameraModel model, std::string serial,
                ProbeLook look = {}, std::uint32_t seed = 1)
      : m_peer(peer), m_model(model), m_look(look), m_serial(std::move(serial)) {
    // A few frames of noise, cycled: real noise per frame without its cost in the camera thread.
    std::mt19937 rng(seed);
    std::normal_distribution<double> n(0.0, m_look.noise_sigma);
    m_noise.assign(kNoiseFrames, std::vector<std::int8_t>(kNoisePixels));
    for (auto& plane : m_noise) {
      for (auto& v : plane) {
        v = static_cast<std::int8_t>(std::clamp(std::lround(n(rng)), -20L, 20L));
      }
    }
    m_sim = arv_gv_fake_camera_new("127.0.0.1", m_serial.c_str());
    if (m_sim && arv_gv_fake_camera_is_running(m_sim)) {
      arv_fake_camera_set_fill_pattern(arv_gv_fake_camera_get_fake_camera(m_sim),
                                       &GvProbeCamera::fill, this);
    }
  }
  ~GvProbeCamera() {
    if (m_sim) {
      // Takes the fill mutex: no render runs after it, then the camera's thread is joined.
      arv_fake_camera_set_fill_pattern(arv_gv_fake_camera_get_fake_camera(m_sim), nullptr, nullptr);
      g_object_unref(m_sim);
    }
  }
  GvProbeCamera(const GvProbeCamera&) = delete;
  GvProbeCamera& operator=(const GvProbeCamera&) = delete;

  bool running() const { return m_sim && arv_gv_fake_camera_is_running(m_sim); }
  std::string deviceId() const { return "Aravis-" + m_serial; }
  std::uint64_t framesRendered() const { return m_frames.load(); }
  const CameraModel& model() const { return m_model; }
  /// The tip's pixel for the peer's axes now (mm from the controller, the model in um).
  Eigen::Vector2d truthTipPx() {
    auto p = m_peer.positionsMm();
    return m_model.tipPx(1000.0 * p.at("1"), 1000.0 * p.at("2"));
  }

 private:
  static constexpr int kNoiseFrames = 4;
  static constexpr std::size_t kNoisePixels = 512 * 512;

  static void fill(ArvBuffer* buffer, void* self, guint32 /*exposure_us*/, guint32 /*gain*/,
                   ArvPixelFormat format) {
    if (format != ARV_PIXEL_FORMAT_MONO_8) {
      return;  // the tests ask for Mono8
    }
    const int w = arv_buffer_get_image_width(buffer);
    const int h = arv_buffer_get_image_height(buffer);
    // The fake camera checked that the buffer holds the payload (w * h for Mono8) before calling;
    // Aravis's public API gives its memory as const only.
    auto* px = static_cast<std::uint8_t*>(const_cast<void*>(arv_buffer_get_data(buffer, nullptr)));
    if (px && w > 0 && h > 0) {
      static_cast<GvProbeCamera*>(self)->render(px, w, h);
    }
  }

  /// The probe by its signed distance d (px, negative inside): the intersection of the two side
  /// half-planes |s| <= hw and the two point half-planes; grey = background - contrast * cover(d).
  void render(std::uint8_t* px, int w, int h) {
    const Eigen::Vector2d tip = truthTipPx();
    const double ca = std::cos(m_look.axis_angle_rad), sa = std::sin(m_look.axis_angle_rad);
    const double hw = m_look.half_width_px, len = m_look.point_length_px;
    const double norm = std::hypot(hw, len);
    const double contrast = m_look.background - m_look.probe;
    const auto& noise = m_noise[m_frames.load() % kNoiseFrames];
    for (int y = 0; y < h; ++y) {
      for (int x = 0; x < w; ++x) {
        const double du = x - tip.x(), dv = y - tip.y();
        const double t = du * ca + dv * sa;  // along the axis, 0 at the tip, negative behind it
        const double s = std::abs(-du * sa + dv * ca);
        const double d = std::max(s - hw, (hw * t + len * s) / norm);
        const double cover = std::clamp(0.5 - d / m_look.edge_px, 0.0, 1.0);
        const std::size_t i =
            static_cast<std::size_t>(y) * static_cast<std::size_t>(w) + static_cast<std::size_t>(x);
        const double g = m_look.background - contrast * cover + noise[i % kNoisePixels];
        px[i] = static_cast<std::uint8_t>(std::clamp(std::lround(g), 0L, 255L));
      }
    }
    m_frames.fetch_add(1);
  }

  pigcs::test::GcsPeer& m_peer;
  const CameraModel m_model;
  const ProbeLook m_look;
  const std::string m_serial;
  std::vector<std::vector<std::int8_t>> m_noise;
  ArvGvFakeCamera* m_sim = nullptr;
  std::atomic<std::uint64_t> m_frames{0};
};

}  // namespace umanip::test
