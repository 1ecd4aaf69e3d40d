// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/PlotPanel.h"

#include <algorithm>
#include <cmath>

#include <QDir>
#include <QFile>
#include <QSaveFile>
#include <QTextStream>
#include <QVBoxLayout>
#include <qcustomplot.h>

namespace umanip {

namespace {

// Raw and smoothed colours per sensor, in the snapshot's order (gripper, probe, ...).
const QColor kColours[] = {QColor(21, 101, 192), QColor(46, 125, 50), QColor(106, 27, 154)};

QCPItemStraightLine* thresholdLine(QCustomPlot* plot, const QColor& c, Qt::PenStyle style) {
  auto* l = new QCPItemStraightLine(plot);
  QPen pen(c);
  pen.setStyle(style);
  pen.setWidthF(1.2);
  l->setPen(pen);
  l->setVisible(false);
  return l;
}

void placeHorizontal(QCPItemStraightLine* l, double y) {
  l->point1->setCoords(0.0, y);
  l->point2->setCoords(1.0, y);
  l->setVisible(true);
}

bool writeCsv(const QString& path, const QString& text, QStringList* errors) {
  QSaveFile f(path);
  if (!f.open(QIODevice::WriteOnly | QIODevice::Text)) {
    if (errors) {
      *errors << QObject::tr("%1: %2").arg(path, f.errorString());
    }
    return false;
  }
  f.write(text.toUtf8());
  if (!f.commit()) {
    if (errors) {
      *errors << QObject::tr("%1: %2").arg(path, f.errorString());
    }
    return false;
  }
  return true;
}

}  // namespace

PlotPanel::PlotPanel(QWidget* parent) : QWidget(parent) {
  auto* lay = new QVBoxLayout(this);
  lay->setContentsMargins(0, 0, 0, 0);
  m_force = new QCustomPlot(this);
  m_force->setObjectName(QStringLiteral("force_plot"));
  m_force->setMinimumSize(300, 180);
  m_force->xAxis->setLabel(tr("t (s)"));
  m_force->yAxis->setLabel(tr("force (uN)"));
  m_force->legend->setVisible(true);
  m_force->legend->setFont(QFont(font().family(), 7));
  m_force->axisRect()->insetLayout()->setInsetAlignment(0, Qt::AlignTop | Qt::AlignLeft);
  m_force->setToolTip(
      tr("Force of each sensor: raw samples (light) and smoothed (%1 ms), with the safety "
         "supervisor's warn (dashed: velocity reduced) and stop (dotted: halt and retract) "
         "thresholds")
          .arg(kSmoothingS * 1e3));
  m_limitsText = new QCPItemText(m_force);
  m_limitsText->setPositionAlignment(Qt::AlignTop | Qt::AlignRight);
  m_limitsText->position->setType(QCPItemPosition::ptAxisRectRatio);
  m_limitsText->position->setCoords(0.98, 0.02);
  m_limitsText->setFont(QFont(font().family(), 7));
  m_limitsText->setVisible(false);
  lay->addWidget(m_force, 2);
  m_focus = new QCustomPlot(this);
  m_focus->setObjectName(QStringLiteral("focus_plot"));
  m_focus->setMinimumSize(300, 130);
  m_focus->xAxis->setLabel(tr("focus (um)"));
  m_focus->yAxis->setLabel(tr("focus measure"));
  m_focus->addGraph();
  m_focus->graph(0)->setLineStyle(QCPGraph::lsLine);
  m_focus->graph(0)->setScatterStyle(QCPScatterStyle(QCPScatterStyle::ssCircle, 5));
  m_focus->setToolTip(
      tr("The last autofocus: the measure at every focus it tried, the best one "
         "marked"));
  m_focus->setVisible(false);  // until an autofocus has run
  lay->addWidget(m_focus, 1);
}

QStringList PlotPanel::sensors() const {
  return m_order;
}

QCPGraph* PlotPanel::rawGraph(const QString& sensor) const {
  auto it = m_traces.find(sensor);
  return it == m_traces.end() ? nullptr : it->second.raw;
}

QCPGraph* PlotPanel::smoothGraph(const QString& sensor) const {
  auto it = m_traces.find(sensor);
  return it == m_traces.end() ? nullptr : it->second.smooth;
}

double PlotPanel::warnLevel(const QString& sensor) const {
  auto it = m_traces.find(sensor);
  return it == m_traces.end() ? 0.0 : it->second.warn_uN;
}

double PlotPanel::stopLevel(const QString& sensor) const {
  auto it = m_traces.find(sensor);
  return it == m_traces.end() ? 0.0 : it->second.stop_uN;
}

PlotPanel::Trace& PlotPanel::traceFor(const std::string& sensor, int index) {
  const QString name = QString::fromStdString(sensor);
  auto it = m_traces.find(name);
  if (it != m_traces.end()) {
    return it->second;
  }
  const QColor c = kColours[static_cast<std::size_t>(index) % std::size(kColours)];
  Trace t;
  t.raw = m_force->addGraph();
  QColor light = c;
  light.setAlpha(70);
  t.raw->setPen(QPen(light));
  t.raw->setName(tr("%1 raw").arg(name));
  t.smooth = m_force->addGraph();
  QPen pen(c);
  pen.setWidthF(1.8);
  t.smooth->setPen(pen);
  t.smooth->setName(tr("%1 smoothed").arg(name));
  for (int k = 0; k < 2; ++k) {
    t.warn[k] = thresholdLine(m_force, c, Qt::DashLine);
    t.stop[k] = thresholdLine(m_force, c, Qt::DotLine);
  }
  m_order << name;
  return m_traces.emplace(name, t).first->second;
}

void PlotPanel::setThresholds(Trace& t, double warn_uN, double stop_uN) {
  if (t.warn_uN == warn_uN && t.stop_uN == stop_uN) {
    return;
  }
  t.warn_uN = warn_uN;
  t.stop_uN = stop_uN;
  QStringList parts;
  for (const QString& name : m_order) {
    const Trace& o = m_traces.count(name) ? m_traces.at(name) : t;
    if (o.warn_uN > 0.0 || o.stop_uN > 0.0) {
      parts << tr("%1 %2 / %3").arg(name).arg(o.warn_uN, 0, 'f', 0).arg(o.stop_uN, 0, 'f', 0);
    }
  }
  m_limitsText->setText(tr("warn / stop (uN): %1").arg(parts.join(QStringLiteral(", "))));
  m_limitsText->setVisible(!parts.isEmpty());
  for (int k = 0; k < 2; ++k) {
    const double sign = k == 0 ? 1.0 : -1.0;  // the supervisor compares |F|
    if (warn_uN > 0.0) {
      placeHorizontal(t.warn[k], sign * warn_uN);
    } else {
      t.warn[k]->setVisible(false);
    }
    if (stop_uN > 0.0) {
      placeHorizontal(t.stop[k], sign * stop_uN);
    } else {
      t.stop[k]->setVisible(false);
    }
  }
}

void PlotPanel::showSnapshot(umanip::SnapshotPtr snapshot) {
  if (!snapshot) {
    return;
  }
  const Snapshot& s = *snapshot;
  if (s.task.name == "autofocus" && s.task.phase == TaskPhase::Succeeded &&
      s.task.id != m_focusTask && s.task.result.contains("history")) {
    m_focusTask = s.task.id;
    showFocusCurve(s.task.result);
  }
  bool any = false;
  double t1 = s.t_s;
  int index = 0;
  for (const auto& [name, f] : s.forces) {
    Trace& t = traceFor(name, index++);
    setThresholds(t, f.warn_uN, f.stop_uN);
    for (const ForceSample& fs : f.samples) {
      const double ts = toSeconds(fs.t);
      if (!std::isfinite(fs.force_uN)) {
        continue;
      }
      // Exponential moving average with the weight of the time since the last sample.
      if (!t.has_smooth) {
        t.smooth_uN = fs.force_uN;
        t.has_smooth = true;
      } else {
        const double a = 1.0 - std::exp(-std::max(0.0, ts - t.smooth_t) / kSmoothingS);
        t.smooth_uN += a * (fs.force_uN - t.smooth_uN);
      }
      t.smooth_t = ts;
      t.raw->addData(ts, fs.force_uN);
      t.smooth->addData(ts, t.smooth_uN);
      any = true;
    }
    if (!f.samples.empty()) {
      t1 = std::max(t1, toSeconds(f.samples.back().t));
    }
  }
  if (!any) {
    return;
  }
  // The view: the data, and a sensor's thresholds (on the side its force is on) once its force
  // passes half its warn level, so the operator sees how near the stop is; until then they are
  // off the scale and the text in the corner says them.
  double lo = 0.0, hi = 0.0;
  bool have = false;
  for (auto& [name, t] : m_traces) {
    t.raw->data()->removeBefore(t1 - kWindowS);
    t.smooth->data()->removeBefore(t1 - kWindowS);
    bool found = false;
    const QCPRange r = t.raw->data()->valueRange(found);
    if (!found) {
      continue;
    }
    double tlo = r.lower, thi = r.upper;
    const double peak = std::max(std::abs(tlo), std::abs(thi));
    const double limit = t.stop_uN > 0.0 ? 1.05 * t.stop_uN : t.warn_uN;
    if (t.warn_uN > 0.0 && limit > 0.0 && peak >= 0.5 * t.warn_uN) {
      if (std::abs(thi) >= std::abs(tlo)) {
        thi = std::max(thi, limit);
      } else {
        tlo = std::min(tlo, -limit);
      }
    }
    lo = have ? std::min(lo, tlo) : tlo;
    hi = have ? std::max(hi, thi) : thi;
    have = true;
  }
  const double margin = 0.05 * (hi - lo);
  lo -= margin;
  hi += margin;
  if (hi - lo < 2.0) {
    const double mid = (lo + hi) / 2.0;
    lo = mid - 1.0;
    hi = mid + 1.0;
  }
  m_force->xAxis->setRange(t1 - kWindowS, t1);
  m_force->yAxis->setRange(lo, hi);
  m_force->replot(QCustomPlot::rpQueuedReplot);
}

void PlotPanel::showFocusCurve(const nlohmann::json& result) {
  m_curve.clear();
  for (const auto& p : result["history"]) {
    if (p.is_array() && p.size() == 2 && p[0].is_number() && p[1].is_number()) {
      m_curve.emplace_back(p[0].get<double>(), p[1].get<double>());
    }
  }
  std::sort(m_curve.begin(), m_curve.end());
  QVector<double> x, y;
  for (const auto& [f, v] : m_curve) {
    x << f;
    y << v;
  }
  m_focus->graph(0)->setData(x, y, true);
  m_focus->graph(0)->setName(QString::fromStdString(result.value("measure", std::string())));
  m_focus->clearItems();
  if (result.contains("best_focus_um") && result["best_focus_um"].is_number()) {
    auto* best = new QCPItemStraightLine(m_focus);
    QPen pen(QColor(198, 40, 40));
    pen.setStyle(Qt::DashLine);
    best->setPen(pen);
    const double b = result["best_focus_um"].get<double>();
    best->point1->setCoords(b, 0.0);
    best->point2->setCoords(b, 1.0);
    m_focus->xAxis->setLabel(tr("focus (um); best %1 um").arg(b, 0, 'f', 1));
  }
  m_focus->rescaleAxes();
  m_focus->setVisible(!m_curve.empty());
  m_focus->replot();
}

QStringList PlotPanel::exportTo(const QString& dir, QStringList* errors) const {
  QStringList written;
  if (!QDir().mkpath(dir)) {
    if (errors) {
      *errors << tr("cannot create %1").arg(dir);
    }
    return written;
  }
  const QDir d(dir);
  auto images = [&](QCustomPlot* plot, const QString& base) {
    // The size on screen, or a readable default for a plot never laid out (offscreen).
    const int w = std::max(plot->width(), 640), h = std::max(plot->height(), 400);
    const QString png = d.filePath(base + QStringLiteral(".png"));
    const QString pdf = d.filePath(base + QStringLiteral(".pdf"));
    if (plot->savePng(png, w, h)) {
      written << png;
    } else if (errors) {
      *errors << tr("%1: QCustomPlot could not write it").arg(png);
    }
    if (plot->savePdf(pdf, w, h)) {
      written << pdf;
    } else if (errors) {
      *errors << tr("%1: QCustomPlot could not write it").arg(pdf);
    }
  };
  images(m_force, QStringLiteral("force"));
  QString csv = QStringLiteral("t_s,sensor,raw_uN,smoothed_uN\n");
  for (const QString& name : m_order) {
    const Trace& t = m_traces.at(name);
    auto raw = t.raw->data();
    auto smooth = t.smooth->data();
    const int n = std::min(raw->size(), smooth->size());
    for (int i = 0; i < n; ++i) {
      csv += QStringLiteral("%1,%2,%3,%4\n")
                 .arg(raw->at(i)->key, 0, 'f', 6)
                 .arg(name)
                 .arg(raw->at(i)->value, 0, 'g', 10)
                 .arg(smooth->at(i)->value, 0, 'g', 10);
    }
  }
  const QString forceCsv = d.filePath(QStringLiteral("force.csv"));
  if (writeCsv(forceCsv, csv, errors)) {
    written << forceCsv;
  }
  if (!m_curve.empty()) {
    images(m_focus, QStringLiteral("focus"));
    QString fc = QStringLiteral("focus_um,measure\n");
    for (const auto& [f, v] : m_curve) {
      fc += QStringLiteral("%1,%2\n").arg(f, 0, 'g', 10).arg(v, 0, 'g', 10);
    }
    const QString focusCsv = d.filePath(QStringLiteral("focus.csv"));
    if (writeCsv(focusCsv, fc, errors)) {
      written << focusCsv;
    }
  }
  return written;
}

}  // namespace umanip
