// SPDX-License-Identifier: GPL-3.0-or-later
// The session's calibration keeper: an engine estimator (core/engine/Estimator.h) that keeps the
// engine's image-to-stage Jacobians those of the zoom now. At the first tick, and whenever the zoom
// drive has come to rest at another zoom, it looks up the calibration store for each (camera,
// stage) it keeps:
//   a calibration made at this zoom        -> installed ("calibration_loaded");
//   only one made at another zoom          -> installed scaled by the ratio of the zooms, and it
//                                             says so ("calibration_fallback": approximate,
//                                             recalibrate); a zoom microscope's magnification is
//                                             proportional to its zoom setting;
//   none, but a Jacobian from another zoom -> that one scaled the same way ("jacobian_scaled");
//   none at all                            -> nothing (a servo task bootstraps one).
// A Jacobian installed by someone else (a calibration task, a bootstrap, the operator) belongs to
// the zoom it was installed at. Accepted calibrations are saved through accept() (the virtual-
// pattern task calls it on the engine thread). The store is shared with the window (its listing)
// through SharedCalibrationStore's mutex.
#pragma once

#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "core/calibration/CalibrationStore.h"
#include "core/calibration/WeakPerspective.h"
#include "core/engine/Estimator.h"

namespace umanip {

/// A CalibrationStore behind a mutex: any thread.
class SharedCalibrationStore {
 public:
  explicit SharedCalibrationStore(calib::CalibrationStore store) : m_store(std::move(store)) {}
  std::optional<calib::NearestCalibration> nearest(const std::string& camera,
                                                   const std::string& stage, double zoom) const;
  Expected<calib::StoredCalibration> save(calib::CalibrationRecord record);
  nlohmann::json toJson() const;
  std::filesystem::path directory() const;
  std::vector<calib::RefusedCalibrationFile> problems() const;

 private:
  mutable std::mutex m_mutex;
  calib::CalibrationStore m_store;
};

class CalibrationKeeper final : public Estimator {
 public:
  struct Key {
    std::string camera;     ///< the role ("fine")
    std::string camera_id;  ///< the store's camera id (role and device identity)
    std::string stage;
  };
  /// zoomed: cameras whose magnification follows the zoom drive (the top microscope's). store may
  /// be null (no store: only the scaling after a zoom change).
  CalibrationKeeper(std::shared_ptr<SharedCalibrationStore> store, std::vector<Key> keys,
                    std::vector<std::string> zoomed, std::string program_version);

  std::string name() const override { return "calibration"; }
  EstimatorStep update(const TaskContext& ctx) override;

  /// Saves an accepted calibration of (camera role, stage) made at zoom (engine thread: the
  /// calibration task's accept callback). The stored file's path, or why it was not saved.
  Expected<std::string> accept(const std::string& camera, const std::string& stage,
                               const std::string& method, const calib::CalibrationResult& result,
                               const ImageJacobian& j, std::optional<double> zoom,
                               const nlohmann::json& notes);

 private:
  struct State {
    std::optional<ImageJacobian> installed;  ///< what the engine holds, as this keeper last saw it
    std::optional<double> zoom;              ///< the zoom that Jacobian belongs to
  };
  const Key* find(const std::string& camera, const std::string& stage) const;
  bool zoomed(const std::string& camera) const;

  std::shared_ptr<SharedCalibrationStore> m_store;
  std::vector<Key> m_keys;
  std::vector<std::string> m_zoomed;
  std::string m_version;
  std::map<std::pair<std::string, std::string>, State> m_state;
};

/// The store's camera id for a camera role and its device: "<role>@<vendor>-<model>-<serial>",
/// reduced to letters, digits, '.', '_', '-' and '@' (a file-name part).
std::string calibrationCameraId(const std::string& role, const std::string& vendor,
                                const std::string& model, const std::string& serial);

}  // namespace umanip
