// SPDX-License-Identifier: GPL-3.0-or-later
// What the window remembers between sessions, in QSettings: the docks' layout and the window's
// geometry, and the configs opened (most recent first). The default store is the user's
// (~/.config/micromanip/micromanip.conf); a file may be named instead (tests, a shared station).
#pragma once

#include <memory>

#include <QSettings>
#include <QString>
#include <QStringList>

class QMainWindow;

namespace umanip {

/// GUI thread only.
class WindowSettings {
 public:
  /// file: an INI file; empty: the user's settings of this application.
  explicit WindowSettings(const QString& file = QString());

  /// Saves the window's geometry and its docks' and toolbars' state (they need object names).
  void saveLayout(const QMainWindow& window);
  /// Restores what saveLayout saved; false when there is nothing saved or it does not fit.
  bool restoreLayout(QMainWindow& window) const;

  /// The configs opened, most recent first (at most kMaxRecent, existing files only).
  QStringList recentConfigs() const;
  /// Puts path first in the recent configs.
  void addRecentConfig(const QString& path);
  static constexpr int kMaxRecent = 8;

  QString fileName() const { return m_settings->fileName(); }
  void sync() { m_settings->sync(); }

 private:
  std::unique_ptr<QSettings> m_settings;
};

}  // namespace umanip
