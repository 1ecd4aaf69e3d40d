// SPDX-License-Identifier: GPL-3.0-or-later
// The status dock's plots. The force plot: every force sensor of the snapshot (probe, gripper), its
// raw samples in a light colour and a smoothed trace over them (an exponential moving average of
// time constant kSmoothingS, time-correct for unevenly spaced samples), over the last kWindowS
// seconds, with the safety supervisor's configured warn and stop thresholds of each sensor drawn as
// dashed and dotted lines (ForceView::warn_uN, stop_uN), in view once the force passes half the
// warn level (written in the corner always). The focus plot: after an autofocus task succeeds, its
// focus curve (the measure at every focus it evaluated, from the task's result "history") with the
// best focus marked. export() writes each plot as PNG and PDF (QCustomPlot) and its data as CSV
// into a folder (the run folder's plots/ from the toolbar).
#pragma once

#include <map>
#include <vector>

#include <QString>
#include <QStringList>
#include <QWidget>

#include "core/engine/Snapshot.h"
#include "ui/EngineBridge.h"  // Q_DECLARE_METATYPE(SnapshotPtr), before a slot takes one

class QCustomPlot;
class QCPGraph;
class QCPItemStraightLine;
class QCPItemText;

namespace umanip {

/// GUI thread only.
class PlotPanel : public QWidget {
  Q_OBJECT
 public:
  explicit PlotPanel(QWidget* parent = nullptr);

  static constexpr double kWindowS = 10.0;     ///< the force plot's time span
  static constexpr double kSmoothingS = 0.05;  ///< the smoothed trace's time constant

  QCustomPlot* forcePlot() const { return m_force; }
  QCustomPlot* focusPlot() const { return m_focus; }
  /// The sensors drawn (in the order of the snapshot).
  QStringList sensors() const;
  /// The raw and smoothed traces and the threshold lines of a sensor (null when not drawn).
  QCPGraph* rawGraph(const QString& sensor) const;
  QCPGraph* smoothGraph(const QString& sensor) const;
  /// The warn and stop lines' level (uN) as drawn; 0 when the sensor has no such limit.
  double warnLevel(const QString& sensor) const;
  double stopLevel(const QString& sensor) const;
  /// The last autofocus curve drawn: (focus um, measure), sorted by focus; empty before one.
  const std::vector<std::pair<double, double>>& focusCurve() const { return m_curve; }

  /// Writes force.png, force.pdf, force.csv (t_s,sensor,raw_uN,smoothed_uN) and, after an
  /// autofocus, focus.png, focus.pdf, focus.csv (focus_um,measure) into dir (created); the files
  /// written. errors gets what failed.
  QStringList exportTo(const QString& dir, QStringList* errors = nullptr) const;

 public slots:
  void showSnapshot(umanip::SnapshotPtr snapshot);

 private:
  struct Trace {
    QCPGraph* raw = nullptr;
    QCPGraph* smooth = nullptr;
    QCPItemStraightLine* warn[2] = {nullptr, nullptr};  ///< +warn, -warn
    QCPItemStraightLine* stop[2] = {nullptr, nullptr};
    double warn_uN = 0.0, stop_uN = 0.0;
    bool has_smooth = false;
    double smooth_uN = 0.0, smooth_t = 0.0;
  };
  Trace& traceFor(const std::string& sensor, int index);
  void setThresholds(Trace& t, double warn_uN, double stop_uN);
  void showFocusCurve(const nlohmann::json& result);

  QCustomPlot* m_force = nullptr;
  QCustomPlot* m_focus = nullptr;
  QCPItemText* m_limitsText = nullptr;  ///< the thresholds, in the force plot's corner
  std::map<QString, Trace> m_traces;
  QStringList m_order;
  std::vector<std::pair<double, double>> m_curve;
  std::uint64_t m_focusTask = 0;  ///< the autofocus task whose curve is drawn
};

}  // namespace umanip
