// SPDX-License-Identifier: GPL-3.0-or-later
// Small synthetic backlit scenes for the vision tests and benchmarks, drawn here (not by
// core/vision) so detection is measured against an independent truth: supersampled anti-aliased
// spheres (dark rim, bright lens-effect centre) on a ~235 gray background, a probe (two parallel
// edges converging into a tip), dust and touching pairs, Gaussian blur and seeded noise.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

namespace umanip::vision::testing {

struct SynthSphere {
  double u_px = 0.0;
  double v_px = 0.0;
  double radius_px = 0.0;
};

/// Float canvas in gray levels; compose, then finish() to CV_8UC1.
class SynthCanvas {
 public:
  SynthCanvas(int width, int height, double background = 235.0)
      : m_img(height, width, CV_32F, cv::Scalar(background)), m_bg(background) {}

  /// Backlit sphere: dark rim (gray ~60) fading to a bright centre (gray ~250) inside 0.45 r,
  /// area-sampled with 4x4 subpixels so the edge is anti-aliased at the exact sub-pixel radius.
  void sphere(double u, double v, double r) {
    const int x0 = std::max(0, static_cast<int>(std::floor(u - r - 2)));
    const int x1 = std::min(m_img.cols - 1, static_cast<int>(std::ceil(u + r + 2)));
    const int y0 = std::max(0, static_cast<int>(std::floor(v - r - 2)));
    const int y1 = std::min(m_img.rows - 1, static_cast<int>(std::ceil(v + r + 2)));
    constexpr int ss = 4;
    for (int y = y0; y <= y1; ++y) {
      float* row = m_img.ptr<float>(y);
      for (int x = x0; x <= x1; ++x) {
        double acc = 0.0;
        int inside = 0;
        for (int j = 0; j < ss; ++j) {
          for (int i = 0; i < ss; ++i) {
            const double px = x - 0.5 + (i + 0.5) / ss;
            const double py = y - 0.5 + (j + 0.5) / ss;
            const double rho = std::hypot(px - u, py - v) / r;
            if (rho <= 1.0) {
              ++inside;
              acc += rho < 0.45 ? 250.0 - 120.0 * (rho / 0.45) * (rho / 0.45)
                                : 130.0 - 70.0 * (rho - 0.45) / 0.55;
            }
          }
        }
        if (inside > 0) {
          const double f = static_cast<double>(inside) / (ss * ss);
          row[x] = static_cast<float>((1.0 - f) * row[x] + acc / (ss * ss));
        }
      }
    }
  }

  /// Uniformly dark blob (dust): an ellipse, gray `level`.
  void dust(double u, double v, double a, double b, double angle_deg, double level = 70.0) {
    cv::Mat mask = cv::Mat::zeros(m_img.size(), CV_8U);
    cv::ellipse(mask,
                cv::RotatedRect(cv::Point2f(static_cast<float>(u), static_cast<float>(v)),
                                cv::Size2f(static_cast<float>(2 * a), static_cast<float>(2 * b)),
                                static_cast<float>(angle_deg)),
                cv::Scalar(255), cv::FILLED, cv::LINE_AA);
    blendMask(mask, level);
  }

  /// Probe in the top view: a dark strip of `width_px` along angle_rad ending at the tip
  /// (tip_u, tip_v) with a taper of `taper_px` length (0: a flat end), extending back `length_px`.
  void probe(double tip_u, double tip_v, double angle_rad, double width_px, double length_px,
             double taper_px, double level = 40.0) {
    constexpr int ss = 4;
    const double ax = std::cos(angle_rad);
    const double ay = std::sin(angle_rad);
    for (int y = 0; y < m_img.rows; ++y) {
      float* row = m_img.ptr<float>(y);
      for (int x = 0; x < m_img.cols; ++x) {
        // Quick reject
        const double dx0 = x - tip_u;
        const double dy0 = y - tip_v;
        const double t0 = dx0 * ax + dy0 * ay;
        const double s0 = -dx0 * ay + dy0 * ax;
        if (t0 > 2.0 || t0 < -length_px - 2.0 || std::abs(s0) > width_px / 2 + 2.0) {
          continue;
        }
        int inside = 0;
        for (int j = 0; j < ss; ++j) {
          for (int i = 0; i < ss; ++i) {
            const double px = x - 0.5 + (i + 0.5) / ss - tip_u;
            const double py = y - 0.5 + (j + 0.5) / ss - tip_v;
            const double t = px * ax + py * ay;  // <= 0 behind the tip
            const double s = -px * ay + py * ax;
            if (t > 0.0 || t < -length_px) {
              continue;
            }
            double half = width_px / 2;
            if (taper_px > 0.0 && -t < taper_px) {
              half *= -t / taper_px;
            }
            if (std::abs(s) <= half) {
              ++inside;
            }
          }
        }
        if (inside > 0) {
          const double f = static_cast<double>(inside) / (ss * ss);
          row[x] = static_cast<float>((1.0 - f) * row[x] + f * level);
        }
      }
    }
  }

  /// Blur (sigma px), add Gaussian noise (sigma gray levels, seeded), round to CV_8UC1.
  cv::Mat finish(double blur_sigma_px, double noise_gray, std::uint64_t seed) const {
    cv::Mat f = m_img.clone();
    if (blur_sigma_px > 0.0) {
      cv::GaussianBlur(f, f, cv::Size(0, 0), blur_sigma_px);
    }
    if (noise_gray > 0.0) {
      std::mt19937_64 rng(seed);
      std::normal_distribution<float> nd(0.0F, static_cast<float>(noise_gray));
      for (int y = 0; y < f.rows; ++y) {
        float* row = f.ptr<float>(y);
        for (int x = 0; x < f.cols; ++x) {
          row[x] += nd(rng);
        }
      }
    }
    cv::Mat out;
    f.convertTo(out, CV_8U);  // saturate_cast rounds and clips
    return out;
  }

  double background() const { return m_bg; }

 private:
  void blendMask(const cv::Mat& mask, double level) {
    for (int y = 0; y < m_img.rows; ++y) {
      float* row = m_img.ptr<float>(y);
      const std::uint8_t* m = mask.ptr<std::uint8_t>(y);
      for (int x = 0; x < m_img.cols; ++x) {
        if (m[x] != 0) {
          const double f = m[x] / 255.0;
          row[x] = static_cast<float>((1.0 - f) * row[x] + f * level);
        }
      }
    }
  }

  cv::Mat m_img;
  double m_bg;
};

/// A 1024x768 scene with `n` isolated spheres of radius r (random sub-pixel centres, at least
/// 3 r apart and 2 r from the border), a few touching pairs and dust specks; returns the isolated
/// spheres' truth.
inline std::vector<SynthSphere> clutteredScene(SynthCanvas& c, int n, double r, std::uint64_t seed,
                                               int pairs = 3, int specks = 8) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> uu(2 * r + 4, 1024 - 2 * r - 4);
  std::uniform_real_distribution<double> vv(2 * r + 4, 768 - 2 * r - 4);
  std::vector<SynthSphere> truth;
  std::vector<SynthSphere> all;  // including pair members, for spacing
  auto free_at = [&](double u, double v, double need) {
    for (const auto& s : all) {
      if (std::hypot(s.u_px - u, s.v_px - v) < need) {
        return false;
      }
    }
    return true;
  };
  for (int k = 0; k < pairs; ++k) {
    for (int tries = 0; tries < 200; ++tries) {
      const double u = uu(rng);
      const double v = vv(rng);
      if (u + 2 * r > 1024 - 2 * r || !free_at(u, v, 5 * r) || !free_at(u + 2 * r, v, 5 * r)) {
        continue;
      }
      c.sphere(u, v, r);
      c.sphere(u + 2 * r, v, r);
      all.push_back({u, v, r});
      all.push_back({u + 2 * r, v, r});
      break;
    }
  }
  for (int k = 0; k < specks; ++k) {
    for (int tries = 0; tries < 200; ++tries) {
      const double u = uu(rng);
      const double v = vv(rng);
      if (!free_at(u, v, 4 * r)) {
        continue;
      }
      if (k % 2 == 0) {
        c.dust(u, v, std::max(1.0, 0.3 * r), std::max(0.8, 0.2 * r), 30.0 * k);  // small speck
      } else {
        c.dust(u, v, 2.2 * r, 0.5 * r, 20.0 * k);  // elongated fibre
      }
      all.push_back({u, v, 2 * r});
      break;
    }
  }
  for (int k = 0; k < n; ++k) {
    for (int tries = 0; tries < 500; ++tries) {
      const double u = uu(rng);
      const double v = vv(rng);
      if (!free_at(u, v, 3.5 * r)) {
        continue;
      }
      c.sphere(u, v, r);
      all.push_back({u, v, r});
      truth.push_back({u, v, r});
      break;
    }
  }
  return truth;
}

}  // namespace umanip::vision::testing
