// SPDX-License-Identifier: GPL-3.0-or-later
// Helpers of the simulator tests: a workstation on a manual clock, stepping, image measures that
// are deliberately NOT the renderer's formulas (moments, finite-difference gradients).
#pragma once

#include <cmath>
#include <memory>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>

#include "devices/sim/SimWorld.h"

namespace umanip::sim::test {

struct Rig {
  std::shared_ptr<ManualClock> clock = std::make_shared<ManualClock>();
  SimWorkstation ws;
  SimWorld& world() { return *ws.world; }
  Stage& stage(const char* name) { return *ws.devices.stages.at(name); }
  Camera& camera(const char* name) { return *ws.devices.cameras.at(name); }
  ForceSensor& force(const char* name) { return *ws.devices.forceSensors.at(name); }
  /// Advances the clock and the world by dt_s in ticks of tick_s.
  void run(double dt_s, double tick_s = 1.0 / 30.0) {
    int n = static_cast<int>(std::llround(dt_s / tick_s));
    for (int i = 0; i < n; ++i) {
      ASSERT_TRUE(clock->advanceSeconds(tick_s).ok());
      ASSERT_TRUE(ws.devices.advanceTo(clock->now()).ok());
    }
  }
  void stopCameras() {
    for (auto& [_, c] : ws.devices.cameras) {
      ASSERT_TRUE(c->stopStream().ok());
    }
  }
};

/// A rig with the given "sim" config; cameras stopped unless `streaming` (physics tests are fast).
inline std::unique_ptr<Rig> makeRig(const nlohmann::json& sim = nlohmann::json::object(),
                                    std::uint64_t seed = 7, bool streaming = false) {
  auto r = std::make_unique<Rig>();
  auto ws = makeSimWorkstation({{"sim", sim}}, seed, r->clock);
  EXPECT_TRUE(ws.hasValue()) << (ws ? "" : ws.error().toString());
  if (!ws) {
    return nullptr;
  }
  r->ws = std::move(*ws);
  if (!streaming) {
    r->stopCameras();
  }
  return r;
}

/// Gradient energy (Tenengrad-like, central differences) of a window.
inline double gradientEnergy(const cv::Mat& img, cv::Rect roi) {
  roi &= cv::Rect(1, 1, img.cols - 2, img.rows - 2);
  double e = 0;
  for (int y = roi.y; y < roi.y + roi.height; ++y) {
    for (int x = roi.x; x < roi.x + roi.width; ++x) {
      double gx = 0.5 * (img.at<std::uint8_t>(y, x + 1) - img.at<std::uint8_t>(y, x - 1));
      double gy = 0.5 * (img.at<std::uint8_t>(y + 1, x) - img.at<std::uint8_t>(y - 1, x));
      e += gx * gx + gy * gy;
    }
  }
  return e;
}

/// Laplacian energy of a window.
inline double laplacianEnergy(const cv::Mat& img, cv::Rect roi) {
  roi &= cv::Rect(1, 1, img.cols - 2, img.rows - 2);
  double e = 0;
  for (int y = roi.y; y < roi.y + roi.height; ++y) {
    for (int x = roi.x; x < roi.x + roi.width; ++x) {
      double l = img.at<std::uint8_t>(y, x + 1) + img.at<std::uint8_t>(y, x - 1) +
                 img.at<std::uint8_t>(y + 1, x) + img.at<std::uint8_t>(y - 1, x) -
                 4.0 * img.at<std::uint8_t>(y, x);
      e += l * l;
    }
  }
  return e;
}

/// Normalised variance of a window.
inline double normalizedVariance(const cv::Mat& img, cv::Rect roi) {
  roi &= cv::Rect(0, 0, img.cols, img.rows);
  cv::Scalar mean, sd;
  cv::meanStdDev(img(roi), mean, sd);
  return sd[0] * sd[0] / mean[0];
}

/// True when the sequence rises (weakly) to one maximum and then falls (weakly).
inline bool unimodal(const std::vector<double>& v) {
  std::size_t peak = 0;
  for (std::size_t i = 1; i < v.size(); ++i) {
    if (v[i] > v[peak]) {
      peak = i;
    }
  }
  for (std::size_t i = 1; i <= peak; ++i) {
    if (v[i] < v[i - 1]) {
      return false;
    }
  }
  for (std::size_t i = peak + 1; i < v.size(); ++i) {
    if (v[i] > v[i - 1]) {
      return false;
    }
  }
  return true;
}

}  // namespace umanip::sim::test
