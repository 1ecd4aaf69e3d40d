// SPDX-License-Identifier: GPL-3.0-or-later
// Snaps: a camera's frame of a snapshot written as a TIFF with its bit depth kept (8 or 16 bits,
// uncompressed, libtiff) and the metadata a user of Fiji or napari reads: an ImageJ-style
// ImageDescription (unit=micron, and micromanip.* lines: camera, time, exposure, gain, zoom, pixel
// size, every stage's position), the pixel size also in XResolution/YResolution (pixels per
// micron), the date and the software. The pixel size is the image Jacobian's the engine holds for
// the camera (a calibration, or the bootstrap's measurement): absent when it holds none.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <QString>
#include <QStringList>

#include "core/engine/Snapshot.h"

namespace umanip {

struct SnapInfo {
  QString camera;
  double t_s = 0.0;  ///< the frame's mid-exposure time on the session's clock
  std::uint64_t sequence = 0;
  double exposure_us = 0.0;
  double gain_db = 0.0;
  std::optional<double> zoom;       ///< the zoom drive's, when the workstation has one
  std::optional<double> um_per_px;  ///< at the object, from the image Jacobian
  QString pixel_size_source;        ///< "image Jacobian fine/probe"
  std::vector<std::pair<std::string, std::vector<double>>> stages_um;
  QString utc;  ///< when the snap was taken, ISO 8601
};

/// The pixel size at the object of camera (um per px) from the image Jacobian the engine holds for
/// it (the probe stage's first): its xy block scales areas by 1 / pixel size^2 whatever the
/// rotation. nullopt without one; *source says which ("image Jacobian fine/probe").
std::optional<double> pixelSizeUm(const Snapshot& s, const std::string& camera,
                                  QString* source = nullptr);
/// What a snap of camera records from snapshot s; nullopt when s has no frame of camera.
std::optional<SnapInfo> snapInfo(const Snapshot& s, const std::string& camera);
/// The ImageJ-style description (key=value lines).
QString imageJDescription(const SnapInfo& info);
/// Writes frame to path; the error's text (naming the path) or an empty string.
QString writeSnapTiff(const QString& path, const Frame& frame, const SnapInfo& info);

/// Snaps the given cameras of snapshot s into dir (created when missing) as
/// <camera>-<t_s>s-<sequence>.tif; the files written, and the errors in *errors.
QStringList snapCameras(const Snapshot& s, const QStringList& cameras, const QString& dir,
                        QStringList* errors);

}  // namespace umanip
