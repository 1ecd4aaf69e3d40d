// SPDX-License-Identifier: GPL-3.0-or-later
// The calibration store: every calibration the operator accepts (a virtual pattern traced by an
// end effector, a glass grid, ...) is kept on disk, so it outlives the window, and the next session
// finds it at start and after every zoom change.
//
// One JSON file per accepted calibration, never overwritten and never replaced:
//   <dir>/<camera>-<stage>-z<zoom, 3 decimals>-<YYYYMMDDTHHMMSSZ>[-<n>].json
// written atomically (a temporary file in the same directory, fsync, then renameat2 with
// RENAME_NOREPLACE, or link(2) where the file system has no such rename, then fsync of the
// directory): a crash leaves either the whole file or none. The name is only a label; the record
// inside is the truth. A file that is not valid JSON, not a calibration, of a newer version or with
// a bad field is refused with its path (and line and column, or the field) and left alone: the
// store reports it in problems() and never writes to its name.
//
// On disk, {"format": "micromanip-calibration", "version": 1, "camera", "stage", "zoom", "method",
// "date", "program_version", "model" (WeakPerspectiveModel::toJson), "jacobian_px_per_um" (2x3 or
// null), "residuals": {"reprojection_mean_px", "reprojection_std_px", "reprojection_max_px",
// "heldout_rms_px" (or null), "points_used", "points_dropped"}, "notes": {...}}. Unknown extra
// fields are ignored (a later version 1 writer may add some); a different format or a version
// other than 1 is refused.
//
// Threads: not synchronised. One thread owns a CalibrationStore (the session's); the const
// queries may run concurrently with each other, never with save() or reload(). Several stores
// (or processes) on one directory never overwrite each other's files, but each sees the others'
// only after reload().
#pragma once

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>

#include "core/calibration/WeakPerspective.h"
#include "devices/api/Status.h"

namespace umanip::calib {

/// How well the calibration fits its points (reprojection error, 5.1), in pixels.
struct CalibrationResiduals {
  double reprojection_mean_px = 0.0, reprojection_std_px = 0.0, reprojection_max_px = 0.0;
  std::optional<double> heldout_rms_px;  ///< rms on points left out of the fit, when known
  int points_used = 0;                   ///< correspondences the fit used
  int points_dropped = 0;                ///< correspondences rejected (not detected, outliers)
};

/// One accepted calibration of one camera for one stage frame at one zoom.
struct CalibrationRecord {
  std::string camera;  ///< the camera's role: "fine", "coarse", "side"
  std::string stage;   ///< the frame the model maps: "probe", "gripper", "sample", "glass"
  double zoom = 0.0;   ///< the zoom drive's setting it was made at (> 0)
  std::string method;  ///< how: "virtual-pattern", "glass-circles", "glass-squares", ...
  /// ISO 8601 UTC to the second, "2026-12-18T13:46:08Z"; save() sets it to now when empty.
  std::string date;
  WeakPerspectiveModel model;
  /// Image-to-stage Jacobian d(u, v)/d(x, y, z) in px per um, when the calibration gave one.
  std::optional<Eigen::Matrix<double, 2, 3>> jacobian_px_per_um;
  CalibrationResiduals residuals;
  nlohmann::json notes = nlohmann::json::object();  ///< free-form (pattern size, operator, ...)
  std::string program_version;                      ///< of the program that made it (kVersion)

  /// The on-disk object described above (with "format" and "version").
  nlohmann::json toJson() const;
  /// The inverse of toJson. Errors (InvalidArgument) name the field: "field 'zoom' is not a
  /// number", "field 'residuals.points_used' is missing", or the format or version refused.
  /// The record is also checked as save() checks it (checkCalibrationRecord).
  static Expected<CalibrationRecord> fromJson(const nlohmann::json& j);
};

/// Ok, or InvalidArgument naming the field and its value: camera, stage or method empty; zoom not
/// finite or <= 0; a date that is neither empty nor "YYYY-MM-DDTHH:MM:SSZ"; a model field not
/// finite, M or pixel_um <= 0, R not a rotation; a Jacobian entry not finite; a residual not
/// finite or < 0; points_used or points_dropped < 0; notes not an object.
Status checkCalibrationRecord(const CalibrationRecord& record);

/// A record and the file it lives in.
struct StoredCalibration {
  CalibrationRecord record;
  std::filesystem::path file;
};

/// The answer of nearest(): the record, and how far its zoom is from the one asked for
/// (record zoom - asked zoom), so the session can say "falling back to the calibration made at
/// 2.00x".
struct NearestCalibration {
  StoredCalibration stored;
  double zoom_difference = 0.0;
};

/// A file in the store's directory that was refused, and why (the message names the path).
struct RefusedCalibrationFile {
  std::filesystem::path file;
  std::string message;
};

/// $XDG_DATA_HOME/micromanip/calibrations, else $HOME/.local/share/micromanip/calibrations (XDG
/// base directory specification: a relative XDG_DATA_HOME is ignored). InvalidArgument when
/// neither gives an absolute path.
Expected<std::filesystem::path> defaultStoreDirectory();

class CalibrationStore {
 public:
  /// Loads every *.json file of dir (not its subdirectories). A missing dir is an empty store (it
  /// is created by the first save). Errors (Io): dir exists but is not a directory, or cannot be
  /// listed. Files that cannot be read or are refused do not fail open(): see problems().
  static Expected<CalibrationStore> open(std::filesystem::path dir);

  /// Loads the directory again (records saved by another store or process appear).
  Status reload();

  /// Checks the record (checkCalibrationRecord; nothing is written on error), sets its date to
  /// now when empty, and writes it to a new file in the directory (created if missing). Returns
  /// the record as stored and its path. Errors: InvalidArgument (bad record, named field and
  /// value), Io (naming the path and the system's reason; no file is left behind).
  Expected<StoredCalibration> save(CalibrationRecord record);

  /// The newest record of that camera and stage with |zoom - record zoom| <= zoom_tolerance.
  std::optional<StoredCalibration> latest(const std::string& camera, const std::string& stage,
                                          double zoom, double zoom_tolerance = 1e-3) const;
  /// latest() when there is one; else the record of that camera and stage whose zoom is nearest,
  /// zooms within zoom_tolerance of each other counting as the same (the newest of them wins).
  /// nullopt when there is no record for that camera and stage, or zoom is not finite.
  std::optional<NearestCalibration> nearest(const std::string& camera, const std::string& stage,
                                            double zoom, double zoom_tolerance = 1e-3) const;

  /// Every loaded or saved record, oldest first (by date, then file name).
  const std::vector<StoredCalibration>& list() const noexcept { return m_records; }
  /// The files refused by the last open() or reload(), in file name order.
  const std::vector<RefusedCalibrationFile>& problems() const noexcept { return m_problems; }
  const std::filesystem::path& directory() const noexcept { return m_dir; }

  /// {"directory": "...", "calibrations": [{"file": "...", "calibration": {record}}, ...],
  ///  "problems": [{"file": "...", "message": "..."}, ...]}: the listing of micromanip-cli.
  nlohmann::json toJson() const;

 private:
  explicit CalibrationStore(std::filesystem::path dir) : m_dir(std::move(dir)) {}

  std::filesystem::path m_dir;
  std::vector<StoredCalibration> m_records;        // sorted: date, then file name
  std::vector<RefusedCalibrationFile> m_problems;  // sorted by file name
};

}  // namespace umanip::calib
