// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/tasks/ImageStageMap.h"

#include <algorithm>
#include <cmath>
#include <sstream>

#include <Eigen/LU>

namespace umanip {

namespace {

bool usable(const ImageJacobian& j) {
  return j.cols() >= 3 && j.allFinite() && std::abs(j.leftCols<2>().determinant()) >= 1e-9;
}

}  // namespace

Expected<ImageStageMap> ImageStageMap::fromContext(const TaskContext& ctx,
                                                   const std::string& camera,
                                                   const std::string& stage,
                                                   const std::string& who) {
  auto jit = ctx.jacobians.find({camera, stage});
  if (jit == ctx.jacobians.end() || jit->second.cols() < 3) {
    return makeError(ErrorCode::InvalidArgument,
                     who + ": no 2x3 image-to-stage jacobian for camera '" + camera +
                         "' and stage '" + stage + "' (calibrate first)");
  }
  if (!usable(jit->second)) {
    return makeError(ErrorCode::InvalidArgument, who + ": the jacobian's x-y block is singular");
  }
  ImageStageMap m;
  m.m_camera = camera;
  m.m_stage = stage;
  m.m_j = jit->second;
  m.m_a = jit->second.leftCols<2>();
  m.m_jz = jit->second.col(2);
  return m;
}

void ImageStageMap::anchor(const TaskContext& ctx, const Eigen::Vector2d& tip_px,
                           const Eigen::Vector3d& p0_um, double z_um) {
  if (auto it = ctx.jacobians.find({m_camera, m_stage});
      it != ctx.jacobians.end() && usable(it->second)) {
    m_j = it->second;
    m_a = it->second.leftCols<2>();
    m_jz = it->second.col(2);
  }
  m_p0 = p0_um.head<2>();
  m_z_um = z_um;
  m_base = tip_px + m_jz * (z_um - p0_um.z());
  if (auto f = ctx.frames.find(m_camera); f != ctx.frames.end() && f->second) {
    m_width = f->second->image.cols;
    m_height = f->second->image.rows;
  }
  m_centre = {0.5 * (m_width - 1), 0.5 * (m_height - 1)};
  m_zoom.reset();
  if (ctx.optics) {
    m_zoom = ctx.optics->zoom;
  }
}

bool ImageStageMap::follow(const TaskContext& ctx) {
  auto it = ctx.jacobians.find({m_camera, m_stage});
  if (it == ctx.jacobians.end() || !usable(it->second) || it->second.cols() != m_j.cols() ||
      it->second.isApprox(m_j, 1e-12)) {
    return false;
  }
  const Eigen::Matrix2d a1 = it->second.leftCols<2>();
  const Eigen::Matrix2d s = a1 * m_a.inverse();
  m_base = m_centre + s * (m_base - m_centre);
  m_a = a1;
  m_jz = it->second.col(2);
  m_j = it->second;
  if (ctx.optics && !ctx.optics->zoom_moving) {
    m_zoom = ctx.optics->zoom;
  }
  return true;
}

bool ImageStageMap::current(const TaskContext& ctx) const {
  if (!ctx.optics || !m_zoom) {
    return true;
  }
  return !ctx.optics->zoom_moving &&
         std::abs(ctx.optics->zoom - *m_zoom) <= 1e-3 * std::max(std::abs(*m_zoom), 1e-6);
}

std::string ImageStageMap::staleReason(const TaskContext& ctx) const {
  std::ostringstream s;
  if (ctx.optics && ctx.optics->zoom_moving) {
    s << "the zoom is turning";
  } else if (ctx.optics && m_zoom) {
    s << "the zoom moved from " << *m_zoom << "x to " << ctx.optics->zoom
      << "x: waiting for its jacobian";
  }
  return s.str();
}

Eigen::Vector2d ImageStageMap::toStage(const PointPx& p) const {
  return m_p0 + m_a.inverse() * (Eigen::Vector2d(p.u_px, p.v_px) - m_base);
}

PointPx ImageStageMap::toImage(const Eigen::Vector2d& xy_um) const {
  const Eigen::Vector2d q = m_base + m_a * (xy_um - m_p0);
  return {q.x(), q.y()};
}

double ImageStageMap::pxPerUm() const {
  return std::sqrt(std::abs(m_a.determinant()));
}

std::optional<Eigen::AlignedBox2d> ImageStageMap::viewBox(double margin_px) const {
  if (m_width <= 0 || m_height <= 0) {
    return std::nullopt;
  }
  const double lo_u = margin_px, hi_u = m_width - 1 - margin_px;
  const double lo_v = margin_px, hi_v = m_height - 1 - margin_px;
  if (lo_u >= hi_u || lo_v >= hi_v) {
    return std::nullopt;
  }
  const Eigen::Vector2d c = toStage({m_centre.x(), m_centre.y()});
  Eigen::AlignedBox2d bound;
  for (const Eigen::Vector2d& q : {Eigen::Vector2d(lo_u, lo_v), Eigen::Vector2d(hi_u, lo_v),
                                   Eigen::Vector2d(hi_u, hi_v), Eigen::Vector2d(lo_u, hi_v)}) {
    bound.extend(toStage({q.x(), q.y()}));
  }
  const Eigen::Vector2d half = 0.5 * bound.sizes();
  const auto fits = [&](double f) {
    for (int sx : {-1, 1}) {
      for (int sy : {-1, 1}) {
        const PointPx q = toImage(c + f * Eigen::Vector2d(sx * half.x(), sy * half.y()));
        if (q.u_px < lo_u - 1e-9 || q.u_px > hi_u + 1e-9 || q.v_px < lo_v - 1e-9 ||
            q.v_px > hi_v + 1e-9) {
          return false;
        }
      }
    }
    return true;
  };
  double lo = 0.0, hi = 1.0;
  for (int k = 0; k < 40; ++k) {
    const double mid = 0.5 * (lo + hi);
    (fits(mid) ? lo : hi) = mid;
  }
  if (lo <= 0.0) {
    return std::nullopt;
  }
  return Eigen::AlignedBox2d(c - lo * half, c + lo * half);
}

}  // namespace umanip
