// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/DevicePanel.h"

#include <QHBoxLayout>
#include <QHeaderView>
#include <QItemSelectionModel>
#include <QPushButton>
#include <QTableWidget>
#include <QVBoxLayout>

namespace umanip {

namespace {
enum Column { kDevice, kKind, kState, kRate, kDropped, kErrors, kFaults, kLastError, kColumns };
}

DevicePanel::DevicePanel(QWidget* parent) : QWidget(parent) {
  // The table and, beside it, Reconnect: the dock is short, every row counts.
  auto* lay = new QHBoxLayout(this);
  m_table = new QTableWidget(0, kColumns, this);
  m_table->setObjectName(QStringLiteral("device_table"));
  m_table->setHorizontalHeaderLabels({tr("device"), tr("kind"), tr("state"), tr("fps"),
                                      tr("dropped"), tr("errors"), tr("faults"), tr("last error")});
  m_table->setEditTriggers(QAbstractItemView::NoEditTriggers);
  m_table->verticalHeader()->hide();
  m_table->verticalHeader()->setDefaultSectionSize(18);
  m_table->horizontalHeader()->setStretchLastSection(true);
  m_table->horizontalHeader()->setSectionResizeMode(QHeaderView::ResizeToContents);
  m_table->horizontalHeader()->setSectionResizeMode(kLastError, QHeaderView::Stretch);
  m_table->setToolTip(
      tr("Every device as the engine sees it: lifecycle state, failed calls, faults and the last "
         "error; cameras: frames taken per second and frames dropped"));
  m_table->setSelectionBehavior(QAbstractItemView::SelectRows);
  m_table->setSelectionMode(QAbstractItemView::SingleSelection);
  lay->addWidget(m_table);
  auto* buttons = new QVBoxLayout;
  m_reconnect = new QPushButton(tr("Reconnect"), this);
  m_reconnect->setObjectName(QStringLiteral("reconnect_device"));
  m_reconnect->setToolTip(
      tr("Reopen the selected device after a fault: release it, configure it again with its "
         "config and activate it (a camera streams again). Then Reset safety to move again"));
  m_reconnect->setEnabled(false);
  buttons->addWidget(m_reconnect);
  buttons->addStretch(1);
  lay->addLayout(buttons);
  connect(m_reconnect, &QPushButton::clicked, this, &DevicePanel::reconnectSelected);
  connect(m_table, &QTableWidget::itemSelectionChanged, this, &DevicePanel::updateButton);
}

void DevicePanel::setBridge(EngineBridge* bridge) {
  m_bridge = bridge;
  updateButton();
}

void DevicePanel::select(const QString& label) {
  for (int r = 0; r < m_table->rowCount(); ++r) {
    if (m_table->item(r, kDevice)->text() == label) {
      m_table->selectRow(r);
      return;
    }
  }
}

void DevicePanel::updateButton() {
  const auto rows = m_table->selectionModel()->selectedRows();
  const QString label =
      rows.isEmpty() ? QString() : m_table->item(rows.front().row(), kDevice)->text();
  m_reconnect->setEnabled(m_bridge && !label.isEmpty() && isFaulty(label));
  m_reconnect->setText(label.isEmpty() ? tr("Reconnect") : tr("Reconnect %1").arg(label));
}

void DevicePanel::reconnectSelected() {
  const auto rows = m_table->selectionModel()->selectedRows();
  if (!m_bridge || rows.isEmpty()) {
    return;
  }
  m_bridge->reopenDevice(m_table->item(rows.front().row(), kDevice)->text());
}

int DevicePanel::rowOf(const QString& label) {
  for (int r = 0; r < m_table->rowCount(); ++r) {
    if (m_table->item(r, kDevice)->text() == label) {
      return r;
    }
  }
  const int r = m_table->rowCount();
  m_table->insertRow(r);
  for (int c = 0; c < kColumns; ++c) {
    m_table->setItem(r, c, new QTableWidgetItem);
  }
  m_table->item(r, kDevice)->setText(label);
  m_sortPending = true;
  return r;
}

void DevicePanel::showSnapshot(umanip::SnapshotPtr snapshot) {
  if (!snapshot) {
    return;
  }
  const Snapshot& s = *snapshot;
  for (const DeviceHealth& d : s.devices) {
    const QString label = QString::fromStdString(d.label);
    const int r = rowOf(label);
    auto set = [&](int c, const QString& text) {
      if (m_table->item(r, c)->text() != text) {
        m_table->item(r, c)->setText(text);
      }
    };
    set(kKind, QString::fromStdString(d.kind));
    set(kState, QString::fromLatin1(lifecycleStateName(d.state).data()));
    set(kErrors, QString::number(d.errors));
    set(kFaults, QString::number(d.faults));
    set(kLastError, QString::fromStdString(d.last_error));
    m_table->item(r, kLastError)->setToolTip(QString::fromStdString(d.last_error));
    auto cam = s.cameras.find(d.label);
    if (cam != s.cameras.end()) {
      Rate& rate = m_rates[label];
      if (rate.t0_s < 0.0 || s.t_s < rate.t0_s) {
        rate = {s.t_s, cam->second.frames_received, 0.0};
      } else if (s.t_s - rate.t0_s >= 1.0) {
        rate.hz =
            static_cast<double>(cam->second.frames_received - rate.frames0) / (s.t_s - rate.t0_s);
        rate.t0_s = s.t_s;
        rate.frames0 = cam->second.frames_received;
      }
      set(kRate, rate.hz > 0.0 ? QString::number(rate.hz, 'f', 1) : QStringLiteral("-"));
      set(kDropped, QString::number(cam->second.frames_dropped));
    }
    const bool faulty = d.state != LifecycleState::Active || !d.last_error.empty();
    if (m_faulty[label] != faulty) {
      m_faulty[label] = faulty;
      for (int c = 0; c < kColumns; ++c) {
        m_table->item(r, c)->setForeground(faulty ? QColor(198, 40, 40) : QColor());
      }
      updateButton();
    }
  }
  if (m_sortPending) {
    sortRows();
  }
}

void DevicePanel::sortRows() {
  // Cameras first (their frame rate and drops are what changes), then force sensors, the light,
  // the stages and the zoom: by kind, then by name.
  m_table->sortItems(kDevice);
  m_table->sortItems(kKind);
  m_sortPending = false;
}

QString DevicePanel::rowText(const QString& label) const {
  for (int r = 0; r < m_table->rowCount(); ++r) {
    if (m_table->item(r, kDevice)->text() == label) {
      QStringList parts;
      for (int c = kKind; c < kColumns; ++c) {
        parts << m_table->item(r, c)->text();
      }
      return parts.join(QLatin1Char(' '));
    }
  }
  return {};
}

bool DevicePanel::isFaulty(const QString& label) const {
  auto it = m_faulty.find(label);
  return it != m_faulty.end() && it->second;
}

double DevicePanel::frameRateHz(const QString& camera) const {
  auto it = m_rates.find(camera);
  return it == m_rates.end() ? 0.0 : it->second.hz;
}

}  // namespace umanip
