// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/LogPanel.h"

#include <QComboBox>
#include <QHBoxLayout>
#include <QHeaderView>
#include <QLabel>
#include <QLineEdit>
#include <QScrollBar>
#include <QStandardItemModel>
#include <QTableView>
#include <QVBoxLayout>

namespace umanip {

Severity eventSeverity(const QString& type) {
  static const QStringList kError = {QStringLiteral("trip"), QStringLiteral("fault"),
                                     QStringLiteral("failed"), QStringLiteral("error"),
                                     QStringLiteral("emergency_stop")};
  static const QStringList kWarning = {QStringLiteral("refused"),  QStringLiteral("dropped"),
                                       QStringLiteral("fallback"), QStringLiteral("warning"),
                                       QStringLiteral("stale"),    QStringLiteral("not_saved"),
                                       QStringLiteral("lost"),     QStringLiteral("scaled")};
  if (type == QStringLiteral("emergency_stop_reset")) {
    return Severity::Info;
  }
  for (const QString& k : kError) {
    if (type.contains(k)) {
      return Severity::Error;
    }
  }
  for (const QString& k : kWarning) {
    if (type.contains(k)) {
      return Severity::Warning;
    }
  }
  return Severity::Info;
}

QString severityName(Severity s) {
  switch (s) {
    case Severity::Info:
      return QStringLiteral("info");
    case Severity::Warning:
      return QStringLiteral("warning");
    case Severity::Error:
      return QStringLiteral("error");
  }
  return QStringLiteral("info");
}

void LogPanel::Filter::set(Severity min, const QString& text) {
  m_min = min;
  m_text = text;
  invalidateFilter();
}

bool LogPanel::Filter::filterAcceptsRow(int row, const QModelIndex& parent) const {
  const QAbstractItemModel* m = sourceModel();
  const int sev = m->data(m->index(row, 1, parent), Qt::UserRole).toInt();
  if (sev < static_cast<int>(m_min)) {
    return false;
  }
  if (m_text.isEmpty()) {
    return true;
  }
  return m->data(m->index(row, 2, parent)).toString().contains(m_text, Qt::CaseInsensitive) ||
         m->data(m->index(row, 3, parent)).toString().contains(m_text, Qt::CaseInsensitive);
}

LogPanel::LogPanel(QWidget* parent) : QWidget(parent) {
  auto* lay = new QVBoxLayout(this);
  auto* top = new QHBoxLayout;
  m_text = new QLineEdit(this);
  m_text->setObjectName(QStringLiteral("log_filter"));
  m_text->setPlaceholderText(tr("filter (type or message)"));
  m_text->setClearButtonEnabled(true);
  m_text->setToolTip(tr("Show only the events whose type or message contains this text"));
  m_severity = new QComboBox(this);
  m_severity->setObjectName(QStringLiteral("log_severity"));
  m_severity->addItem(tr("all"), static_cast<int>(Severity::Info));
  m_severity->addItem(tr("warnings and errors"), static_cast<int>(Severity::Warning));
  m_severity->addItem(tr("errors"), static_cast<int>(Severity::Error));
  m_severity->setToolTip(tr("The least severe events shown"));
  m_count = new QLabel(this);
  top->addWidget(m_text, 1);
  top->addWidget(m_severity);
  top->addWidget(m_count);
  lay->addLayout(top);
  m_model = new QStandardItemModel(0, 4, this);
  m_model->setHorizontalHeaderLabels({tr("t (s)"), tr("severity"), tr("type"), tr("message")});
  m_filter = new Filter(this);
  m_filter->setSourceModel(m_model);
  m_view = new QTableView(this);
  m_view->setObjectName(QStringLiteral("log_view"));
  m_view->setModel(m_filter);
  m_view->setEditTriggers(QAbstractItemView::NoEditTriggers);
  m_view->setSelectionBehavior(QAbstractItemView::SelectRows);
  m_view->verticalHeader()->hide();
  m_view->verticalHeader()->setDefaultSectionSize(18);
  m_view->horizontalHeader()->setStretchLastSection(true);
  for (int c = 0; c < 3; ++c) {
    m_view->horizontalHeader()->setSectionResizeMode(c, QHeaderView::ResizeToContents);
  }
  m_view->setWordWrap(false);
  m_view->setToolTip(tr("Every engine event of this session, newest last"));
  lay->addWidget(m_view, 1);
  connect(m_text, &QLineEdit::textChanged, this, [this] { applyFilter(); });
  connect(m_severity, &QComboBox::currentIndexChanged, this, [this] { applyFilter(); });
  applyFilter();
}

void LogPanel::applyFilter() {
  m_filter->set(static_cast<Severity>(m_severity->currentData().toInt()), m_text->text());
  m_count->setText(tr("%1 of %2").arg(shownCount()).arg(eventCount()));
}

void LogPanel::setFilterText(const QString& text) {
  m_text->setText(text);
}
void LogPanel::setMinimumSeverity(Severity s) {
  m_severity->setCurrentIndex(m_severity->findData(static_cast<int>(s)));
}
int LogPanel::eventCount() const {
  return m_model->rowCount();
}
int LogPanel::shownCount() const {
  return m_filter->rowCount();
}
QString LogPanel::eventText(int row) const {
  return m_model->item(row, 2)->text() + QStringLiteral(": ") + m_model->item(row, 3)->text();
}

void LogPanel::addEvent(double t_s, const QString& type, const QString& message) {
  const Severity sev = eventSeverity(type);
  auto* t = new QStandardItem(QString::number(t_s, 'f', 3));
  auto* s = new QStandardItem(severityName(sev));
  s->setData(static_cast<int>(sev), Qt::UserRole);
  const QColor colour = sev == Severity::Error     ? QColor(198, 40, 40)
                        : sev == Severity::Warning ? QColor(230, 140, 0)
                                                   : QColor();
  QList<QStandardItem*> row = {t, s, new QStandardItem(type), new QStandardItem(message)};
  if (colour.isValid()) {
    for (QStandardItem* it : row) {
      it->setForeground(colour);
    }
  }
  row.back()->setToolTip(message);
  QScrollBar* bar = m_view->verticalScrollBar();
  const bool atEnd = bar->value() == bar->maximum();
  m_model->appendRow(row);
  if (atEnd) {
    m_view->scrollToBottom();  // follow the newest unless the operator scrolled back
  }
  m_count->setText(tr("%1 of %2").arg(shownCount()).arg(eventCount()));
}

}  // namespace umanip
