// SPDX-License-Identifier: GPL-3.0-or-later
// The device panel: one row per device of the workstation as the engine's snapshot reports it
// (DeviceHealth: lifecycle state, failed calls, faults, the last error's text) and, for a camera,
// its frame rate (frames the engine took per second of the session's clock, over the last second
// or more) and the frames it dropped. A device that is not active or has an error is drawn red.
// Reconnect reopens the selected device when it faulted (the engine's ReopenDeviceCommand:
// Device::reopen releases it, configures it again with its config and activates it; a camera
// streams again). A latched trip then still needs Reset safety.
#pragma once

#include <map>

#include <QString>
#include <QWidget>

#include "core/engine/Snapshot.h"
#include "ui/EngineBridge.h"  // Q_DECLARE_METATYPE(SnapshotPtr), before a slot takes one

class QPushButton;
class QTableWidget;

namespace umanip {

/// GUI thread only.
class DevicePanel : public QWidget {
  Q_OBJECT
 public:
  explicit DevicePanel(QWidget* parent = nullptr);
  /// The bridge Reconnect sends through (none: the button stays disabled).
  void setBridge(EngineBridge* bridge);
  /// Selects a device's row (Reconnect acts on it).
  void select(const QString& label);
  /// Reconnects the selected device (what the button does).
  void reconnectSelected();
  QPushButton* reconnectButton() const { return m_reconnect; }

  /// The row of a device ("kind state fps dropped errors faults last-error", space separated) or
  /// an empty string when the panel has none.
  QString rowText(const QString& label) const;
  /// Whether the device's row is marked faulty.
  bool isFaulty(const QString& label) const;
  /// The last measured frame rate of a camera (0 before a second has passed).
  double frameRateHz(const QString& camera) const;

 public slots:
  void showSnapshot(umanip::SnapshotPtr snapshot);

 private:
  int rowOf(const QString& label);
  struct Rate {
    double t0_s = -1.0;
    std::uint64_t frames0 = 0;
    double hz = 0.0;
  };
  void updateButton();
  void sortRows();
  bool m_sortPending = false;
  QTableWidget* m_table = nullptr;
  QPushButton* m_reconnect = nullptr;
  EngineBridge* m_bridge = nullptr;
  std::map<QString, Rate> m_rates;
  std::map<QString, bool> m_faulty;
};

}  // namespace umanip
