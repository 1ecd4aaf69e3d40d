// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/CompressionPanel.h"

#include <cmath>

#include <QCheckBox>
#include <QComboBox>
#include <QDir>
#include <QDoubleSpinBox>
#include <QFile>
#include <QFormLayout>
#include <QHBoxLayout>
#include <QLabel>
#include <QPushButton>
#include <QTextStream>
#include <QVBoxLayout>
#include <qcustomplot.h>

#include "ui/EngineBridge.h"

namespace umanip {

namespace {

QDoubleSpinBox* spin(QWidget* parent, const char* name, double lo, double hi, double value,
                     int decimals, const QString& suffix) {
  auto* s = new QDoubleSpinBox(parent);
  s->setObjectName(QString::fromLatin1(name));
  s->setRange(lo, hi);
  s->setDecimals(decimals);
  s->setValue(value);
  s->setSuffix(suffix);
  return s;
}

QCustomPlot* makePlot(QWidget* parent, const char* name, const QString& x, const QString& y) {
  auto* p = new QCustomPlot(parent);
  p->setObjectName(QString::fromLatin1(name));
  p->setMinimumSize(320, 180);
  p->setInteractions(QCP::iRangeDrag | QCP::iRangeZoom);
  p->xAxis->setLabel(x);
  p->yAxis->setLabel(y);
  p->legend->setVisible(true);
  p->legend->setFont(QFont(QStringLiteral("sans"), 7));
  return p;
}

/// "1.234 ± 0.005 unit" (4 significant digits without an error); "unobservable" for a parameter
/// the fit could not see (no unit).
QString withError(double v, double se, const char* unit) {
  if (!std::isfinite(v)) {
    return QStringLiteral("unobservable");
  }
  const QString u = QString::fromLatin1(unit);
  if (!std::isfinite(se) || se <= 0.0) {
    return QStringLiteral("%1 %2").arg(v, 0, 'g', 4).arg(u);
  }
  return QStringLiteral("%1 ± %2 %3").arg(v, 0, 'g', 5).arg(se, 0, 'g', 2).arg(u);
}

}  // namespace

CompressionPanel::CompressionPanel(EngineBridge* bridge, QString record_dir, QWidget* parent)
    : QDockWidget(tr("Compression"), parent),
      m_bridge(bridge),
      m_record_dir(std::move(record_dir)) {
  setObjectName(QStringLiteral("compression_dock"));
  auto* body = new QWidget(this);
  auto* lay = new QVBoxLayout(body);
  auto* form = new QFormLayout;
  m_speed = spin(body, "compress_speed", 0.1, 100.0, 5.0, 1, tr(" um/s"));
  m_force = spin(body, "compress_force_limit", 1.0, 1e4, 1000.0, 0, tr(" uN"));
  m_indent = spin(body, "compress_indentation_limit", 1.0, 700.0, 300.0, 0, tr(" um"));
  m_speed->setToolTip(tr("The probe's speed along its axis while it loads the membrane"));
  m_force->setToolTip(
      tr("The force the compression must not pass: the probe turns back there "
         "(with force-safe control it slows down before it)"));
  m_indent->setToolTip(tr("The deepest deformation allowed: the probe turns back there"));
  m_variant = new QComboBox(body);
  m_variant->setObjectName(QStringLiteral("compress_variant"));
  m_variant->addItem(tr("whole cycle"), QStringLiteral("full"));
  m_variant->addItem(tr("loading / unloading apart (b = 0 unloading)"), QStringLiteral("split"));
  m_variant->addItem(tr("loading only"), QStringLiteral("loading"));
  m_variant->addItem(tr("offset correction (5.2)"), QStringLiteral("offset"));
  m_safe = new QCheckBox(tr("force-safe (never past the limit)"), body);
  m_safe->setObjectName(QStringLiteral("compress_force_safe"));
  m_safe->setChecked(true);
  m_safe->setToolTip(
      tr("The live model predicts the force ahead and slows the probe so that the "
         "force never passes the limit; off, the probe turns back at the limit"));
  m_variant->setToolTip(tr("Which fit of thesis 5.2.3 the membrane model (4.40) is fitted by"));
  m_align = new QCheckBox(tr("align with the embryo's centre first"), body);
  m_align->setObjectName(QStringLiteral("compress_align"));
  // On by default (issue 13: Start aligns, then compresses). It failed in the window on the shipped
  // embryo workstation ("the ring's points (0) do not make a circle") because that workstation was
  // focused on the glass, 665 um below the chorion's equator, where the 2 um ring is blurred away;
  // embryo.sim.json now focuses at the equator, as the panel's vision test always did.
  m_align->setChecked(true);
  m_align->setToolTip(
      tr("Find the chorion in the top and side views and move the probe onto the line "
         "through the embryo's centre along its axis before pressing"));
  m_deformation = new QComboBox(body);
  m_deformation->setObjectName(QStringLiteral("compress_deformation"));
  m_deformation->addItem(tr("encoders"), QStringLiteral("encoders"));
  m_deformation->addItem(tr("vision (Lucas-Kanade)"), QStringLiteral("vision"));
  m_deformation->setToolTip(
      tr("What the fit takes as the deformation: the probe stage's travel since contact, or the "
         "contact point less the body tracked in the top view (needs the alignment)"));
  connect(m_deformation, &QComboBox::currentIndexChanged, this, [this](int) {
    const bool vision = m_deformation->currentData().toString() == QStringLiteral("vision");
    if (vision) {
      m_align->setChecked(true);
    }
    m_align->setEnabled(!vision);
  });
  form->addRow(tr("speed"), m_speed);
  form->addRow(tr("force limit"), m_force);
  form->addRow(tr("indentation limit"), m_indent);
  form->addRow(tr("fit"), m_variant);
  form->addRow(QString(), m_safe);
  form->addRow(tr("deformation"), m_deformation);
  form->addRow(QString(), m_align);
  lay->addLayout(form);

  auto* buttons = new QHBoxLayout;
  m_start = new QPushButton(tr("Start"), body);
  m_start->setObjectName(QStringLiteral("compress_start"));
  m_start->setToolTip(
      tr("Align the probe with the embryo's centre (unless turned off), compress along the "
         "probe's axis, then return and fit the membrane model"));
  m_stop = new QPushButton(tr("Stop"), body);
  m_stop->setObjectName(QStringLiteral("compress_stop"));
  m_stop->setToolTip(tr("Cancel: the probe returns to its start (a second Stop halts it)"));
  m_pause = new QPushButton(tr("Pause plots"), body);
  m_pause->setObjectName(QStringLiteral("compress_pause"));
  m_pause->setCheckable(true);
  m_pause->setToolTip(
      tr("Freeze the plots to pan and zoom them (drag, wheel); the record goes on"));
  m_export = new QPushButton(tr("Export"), body);
  m_export->setObjectName(QStringLiteral("compress_export"));
  m_export->setToolTip(tr("CSV of the record and PNG of both plots, into the run folder"));
  for (QPushButton* b : {m_start, m_stop, m_pause, m_export}) {
    buttons->addWidget(b);
  }
  lay->addLayout(buttons);

  m_params = new QLabel(tr("no compression yet"), body);
  m_params->setObjectName(QStringLiteral("compress_params"));
  m_params->setTextFormat(Qt::PlainText);
  m_params->setFont(QFont(QStringLiteral("monospace"), 9));
  m_status = new QLabel(body);
  m_status->setObjectName(QStringLiteral("compress_status"));
  m_status->setWordWrap(true);
  lay->addWidget(m_params);
  lay->addWidget(m_status);

  m_time_plot = makePlot(body, "compress_time_plot", tr("t (s)"), tr("force (uN)"));
  m_def_plot =
      makePlot(body, "compress_deformation_plot", tr("deformation (um)"), tr("force (uN)"));
  m_time_plot->addGraph()->setName(tr("measured"));
  m_time_plot->addGraph()->setName(tr("live model"));
  m_time_plot->graph(1)->setPen(QPen(QColor(0xd3, 0x2f, 0x2f), 1.5));
  m_time_plot->addGraph()->setName(tr("force limit"));
  m_time_plot->graph(2)->setPen(QPen(Qt::darkGray, 1, Qt::DashLine));
  auto* measured = new QCPCurve(m_def_plot->xAxis, m_def_plot->yAxis);
  measured->setName(tr("measured"));
  auto* model = new QCPCurve(m_def_plot->xAxis, m_def_plot->yAxis);
  model->setName(tr("live model"));
  model->setPen(QPen(QColor(0xd3, 0x2f, 0x2f), 1.5));
  m_def_plot->addGraph()->setName(tr("force limit"));
  m_def_plot->graph(0)->setPen(QPen(Qt::darkGray, 1, Qt::DashLine));
  // The measured force against the deformation from vision (plottable 3; empty with encoders).
  auto* vision = new QCPCurve(m_def_plot->xAxis, m_def_plot->yAxis);
  vision->setName(tr("measured, vision deformation"));
  vision->setPen(QPen(QColor(0x38, 0x8e, 0x3c), 1.0));
  lay->addWidget(m_time_plot, 1);
  lay->addWidget(m_def_plot, 1);
  setWidget(body);

  connect(m_start, &QPushButton::clicked, this, &CompressionPanel::start);
  connect(m_stop, &QPushButton::clicked, this, &CompressionPanel::stop);
  connect(m_pause, &QPushButton::toggled, this, &CompressionPanel::setPaused);
  connect(m_export, &QPushButton::clicked, this, [this] { (void)exportRecord(); });
  if (m_bridge) {
    connect(m_bridge, &EngineBridge::snapshotUpdated, this, &CompressionPanel::onSnapshot);
  } else {
    for (QPushButton* b : {m_start, m_stop}) {
      b->setEnabled(false);
    }
    m_status->setText(tr("no engine"));
  }
}

void CompressionPanel::start() {
  if (!m_bridge) {
    return;
  }
  const nlohmann::json params = {
      {"speed_um_s", m_speed->value()},
      {"max_force_uN", m_force->value()},
      {"max_indentation_um", m_indent->value()},
      {"variant", m_variant->currentData().toString().toStdString()},
      {"force_safe", m_safe->isChecked()},
      {"align", m_align->isChecked()},
      {"deformation", m_deformation->currentData().toString().toStdString()}};
  const TaskId id = m_bridge->startTask("compress", params);
  if (id == 0) {
    m_status->setText(tr("refused (see the status bar)"));
    return;
  }
  m_task = id;
  m_limit_uN = m_force->value();
  m_rows.clear();
  m_time_plot->graph(0)->data()->clear();
  m_time_plot->graph(1)->data()->clear();
  for (int i = 0; i < m_def_plot->plottableCount(); ++i) {
    if (auto* c = qobject_cast<QCPCurve*>(m_def_plot->plottable(i))) {
      c->data()->clear();
    }
  }
  m_params->setText(tr("waiting for contact"));
  m_status->setText(tr("compression %1 started").arg(id));
}

void CompressionPanel::stop() {
  if (m_bridge && m_task != 0) {
    m_bridge->cancelTask();
  }
}

void CompressionPanel::setPaused(bool paused) {
  m_paused = paused;
  if (!paused) {
    replot();
  }
}

void CompressionPanel::onSnapshot(SnapshotPtr snapshot) {
  if (!snapshot || m_task == 0 || snapshot->task.id != m_task) {
    return;
  }
  const TaskState& task = snapshot->task;
  const auto& tel = task.telemetry;
  const auto get = [&](const char* k) {
    auto it = tel.find(k);
    return it == tel.end() ? std::nan("") : it->second;
  };
  const double t = get("t_s");
  if (std::isfinite(t) && (m_rows.isEmpty() || t > m_rows.back().t_s)) {
    m_rows.push_back({t, get("force_uN"), get("x_um"), get("model_uN"), get("x_vision_um")});
    const Row& r = m_rows.back();
    m_time_plot->graph(0)->addData(r.t_s, r.force_uN);
    m_time_plot->graph(1)->addData(r.t_s, r.model_uN);
    auto* measured = qobject_cast<QCPCurve*>(m_def_plot->plottable(0));
    auto* model = qobject_cast<QCPCurve*>(m_def_plot->plottable(1));
    if (measured && model) {
      measured->addData(static_cast<double>(m_rows.size()), r.x_um, r.force_uN);
      model->addData(static_cast<double>(m_rows.size()), r.x_um, r.model_uN);
    }
    auto* vision = qobject_cast<QCPCurve*>(m_def_plot->plottable(3));
    if (vision && std::isfinite(r.x_vision_um)) {
      vision->addData(static_cast<double>(m_rows.size()), r.x_vision_um, r.force_uN);
    }
  }
  showParameters(task);
  const QString message = QString::fromStdString(task.message);
  if (task.phase == TaskPhase::Failed) {
    // The parameters' line said "waiting for contact" until now: a failure before contact (the
    // alignment's, say) must not leave it there.
    m_status->setText(tr("failed: %1").arg(message));
    if (!task.result.contains("params")) {
      m_params->setText(tr("no fit: %1").arg(message));
    }
  } else if (task.phase == TaskPhase::Cancelled && !task.result.contains("params")) {
    m_status->setText(message.isEmpty() ? tr("cancelled") : message);
    m_params->setText(tr("no fit: cancelled"));
  } else {
    m_status->setText(message);
  }
  if (!m_paused) {
    replot();
  }
}

void CompressionPanel::showParameters(const TaskState& task) {
  static const char* kNames[4] = {"m", "b", "k1", "k2"};
  static const char* kUnits[4] = {"uN s2/um", "uN s/um", "uN/um", "uN/um3"};
  static const char* kKeys[4] = {"m_uN_s2_per_um", "b_uN_s_per_um", "k1_uN_per_um",
                                 "k2_uN_per_um3"};
  QString text;
  const bool final_fit = task.phase == TaskPhase::Succeeded && task.result.contains("params");
  if (final_fit) {
    const auto& p = task.result["params"];
    const auto& se = task.result["se"];
    for (int j = 0; j < 4; ++j) {
      const double v = p[kKeys[j]].is_number() ? p[kKeys[j]].get<double>() : std::nan("");
      const double e = se[kKeys[j]].is_number() ? se[kKeys[j]].get<double>() : std::nan("");
      text += QStringLiteral("%1 = %2\n")
                  .arg(QString::fromLatin1(kNames[j]), -2)
                  .arg(withError(v, e, kUnits[j]));
    }
    const auto& fe = task.result["force_error_pct"];
    text += tr("fit error %1 % (%2, batch)")
                .arg(fe.is_number() ? fe.get<double>() : std::nan(""), 0, 'f', 2)
                .arg(QString::fromStdString(task.result.value("variant", std::string())));
    // Why the deformation carries no play model, when it does not (the operator calibrates).
    if (task.result.contains("play_note") && task.result["play_note"].is_string()) {
      text += QStringLiteral("\n") + QString::fromStdString(task.result["play_note"]);
    }
  } else {
    const auto& tel = task.telemetry;
    if (tel.find("k1") == tel.end()) {
      return;
    }
    for (int j = 0; j < 4; ++j) {
      auto v = tel.find(kNames[j]);
      auto e = tel.find(std::string("se_") + kNames[j]);
      text += QStringLiteral("%1 = %2\n")
                  .arg(QString::fromLatin1(kNames[j]), -2)
                  .arg(withError(v->second, e == tel.end() ? std::nan("") : e->second, kUnits[j]));
    }
    auto fe = tel.find("fit_error_pct");
    text += tr("fit error %1 % (live)").arg(fe == tel.end() ? std::nan("") : fe->second, 0, 'f', 2);
  }
  m_params->setText(text);
}

void CompressionPanel::replot() {
  if (m_rows.isEmpty()) {
    return;
  }
  const double t0 = m_rows.front().t_s, t1 = m_rows.back().t_s;
  QCPGraph* limit_t = m_time_plot->graph(2);
  limit_t->data()->clear();
  limit_t->addData(t0, m_limit_uN);
  limit_t->addData(t1, m_limit_uN);
  double xmax = 0.0;
  for (const Row& r : m_rows) {
    xmax = std::max(xmax, r.x_um);
  }
  QCPGraph* limit_x = m_def_plot->graph(0);
  limit_x->data()->clear();
  limit_x->addData(0.0, m_limit_uN);
  limit_x->addData(std::max(xmax, 1.0), m_limit_uN);
  for (QCustomPlot* p : {m_time_plot, m_def_plot}) {
    p->rescaleAxes();
    p->replot(QCustomPlot::rpQueuedReplot);
  }
}

QString CompressionPanel::exportRecord() {
  if (m_record_dir.isEmpty() || m_rows.isEmpty()) {
    m_status->setText(m_record_dir.isEmpty() ? tr("export: this session has no run folder")
                                             : tr("export: nothing recorded yet"));
    return {};
  }
  QDir dir(m_record_dir);
  const QString base = QStringLiteral("compression-%1").arg(m_task);
  const QString csv = dir.filePath(base + QStringLiteral(".csv"));
  QFile f(csv);
  if (!f.open(QIODevice::WriteOnly | QIODevice::Truncate | QIODevice::Text)) {
    m_status->setText(tr("export: cannot write %1: %2").arg(csv, f.errorString()));
    return {};
  }
  QTextStream out(&f);
  out << "t_s,force_uN,x_um,model_uN,x_vision_um\n";
  for (const Row& r : m_rows) {
    // QString::number is locale-free (C locale), as DESIGN.md asks of files.
    out << QString::number(r.t_s, 'g', 10) << ',' << QString::number(r.force_uN, 'g', 10) << ','
        << QString::number(r.x_um, 'g', 10) << ',' << QString::number(r.model_uN, 'g', 10) << ','
        << (std::isfinite(r.x_vision_um) ? QString::number(r.x_vision_um, 'g', 10) : QString())
        << '\n';
  }
  f.close();
  const bool ok =
      m_time_plot->savePng(dir.filePath(base + QStringLiteral("-time.png")), 800, 500) &&
      m_def_plot->savePng(dir.filePath(base + QStringLiteral("-deformation.png")), 800, 500);
  m_status->setText(ok ? tr("exported %1 (and the plots)").arg(csv)
                       : tr("exported %1; the plots could not be written").arg(csv));
  return csv;
}

}  // namespace umanip
