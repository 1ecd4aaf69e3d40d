// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/WindowSettings.h"

#include <QFileInfo>
#include <QMainWindow>

namespace umanip {

namespace {
// Bumped when the docks change so much that an old layout would misplace them.
constexpr int kLayoutVersion = 1;
}  // namespace

WindowSettings::WindowSettings(const QString& file)
    : m_settings(file.isEmpty() ? std::make_unique<QSettings>(QStringLiteral("micromanip"),
                                                              QStringLiteral("micromanip"))
                                : std::make_unique<QSettings>(file, QSettings::IniFormat)) {}

void WindowSettings::saveLayout(const QMainWindow& window) {
  m_settings->setValue(QStringLiteral("window/geometry"), window.saveGeometry());
  m_settings->setValue(QStringLiteral("window/state"), window.saveState(kLayoutVersion));
  m_settings->sync();
}

bool WindowSettings::restoreLayout(QMainWindow& window) const {
  const QByteArray geometry = m_settings->value(QStringLiteral("window/geometry")).toByteArray();
  const QByteArray state = m_settings->value(QStringLiteral("window/state")).toByteArray();
  if (state.isEmpty()) {
    return false;
  }
  if (!geometry.isEmpty()) {
    window.restoreGeometry(geometry);
  }
  return window.restoreState(state, kLayoutVersion);
}

QStringList WindowSettings::recentConfigs() const {
  QStringList out;
  for (const QString& p : m_settings->value(QStringLiteral("configs/recent")).toStringList()) {
    if (QFileInfo::exists(p) && !out.contains(p)) {
      out << p;
    }
  }
  return out.mid(0, kMaxRecent);
}

void WindowSettings::addRecentConfig(const QString& path) {
  const QString abs = QFileInfo(path).absoluteFilePath();
  QStringList list = m_settings->value(QStringLiteral("configs/recent")).toStringList();
  list.removeAll(abs);
  list.prepend(abs);
  m_settings->setValue(QStringLiteral("configs/recent"), list.mid(0, kMaxRecent));
  m_settings->sync();
}

}  // namespace umanip
