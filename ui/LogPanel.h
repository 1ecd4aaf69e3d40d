// SPDX-License-Identifier: GPL-3.0-or-later
// The log dock: every engine event of the session as the bridge reports it (time, severity, type,
// message), newest last, filtered by a minimum severity and a text (type or message, case
// insensitive). The session record (events.jsonl) holds the same events on disk.
#pragma once

#include <QSortFilterProxyModel>
#include <QString>
#include <QWidget>

class QComboBox;
class QLabel;
class QLineEdit;
class QStandardItemModel;
class QTableView;

namespace umanip {

enum class Severity : int { Info = 0, Warning = 1, Error = 2 };
/// The severity of an engine event by its type: a trip, a fault or a failure is an error; a refused
/// or dropped command, a fallback, a warning or a stale input is a warning; the rest is news.
Severity eventSeverity(const QString& type);
QString severityName(Severity s);

/// GUI thread only.
class LogPanel : public QWidget {
  Q_OBJECT
 public:
  explicit LogPanel(QWidget* parent = nullptr);

  /// Rows held (all events) and rows shown (those the filter passes).
  int eventCount() const;
  int shownCount() const;
  /// Row (among all) as "type: message".
  QString eventText(int row) const;
  void setFilterText(const QString& text);
  void setMinimumSeverity(Severity s);

 public slots:
  void addEvent(double t_s, const QString& type, const QString& message);

 private:
  class Filter : public QSortFilterProxyModel {
   public:
    using QSortFilterProxyModel::QSortFilterProxyModel;
    void set(Severity min, const QString& text);

   protected:
    bool filterAcceptsRow(int row, const QModelIndex& parent) const override;

   private:
    Severity m_min = Severity::Info;
    QString m_text;
  };
  void applyFilter();

  QStandardItemModel* m_model = nullptr;
  Filter* m_filter = nullptr;
  QTableView* m_view = nullptr;
  QLineEdit* m_text = nullptr;
  QComboBox* m_severity = nullptr;
  QLabel* m_count = nullptr;
};

}  // namespace umanip
