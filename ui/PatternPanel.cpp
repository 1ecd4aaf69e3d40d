// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/PatternPanel.h"

#include <cmath>
#include <string>

#include <QAction>
#include <QComboBox>
#include <QContextMenuEvent>
#include <QDoubleSpinBox>
#include <QFormLayout>
#include <QHBoxLayout>
#include <QKeyEvent>
#include <QLabel>
#include <QListWidget>
#include <QMouseEvent>
#include <QProgressBar>
#include <QPushButton>
#include <QShortcut>
#include <QSpinBox>
#include <QVBoxLayout>

#include "ui/CameraWidget.h"

namespace umanip {

namespace {

constexpr double kSphereUm = 70.0;  // the marker's size: the task's default sphere diameter

}  // namespace

PatternPanel::PatternPanel(EngineBridge* bridge, CameraWidget* view, QVector<QAction*> exclusive,
                           QWidget* parent)
    : QDockWidget(tr("Pattern"), parent),
      m_bridge(bridge),
      m_view(view),
      m_exclusive(std::move(exclusive)) {
  setObjectName(QStringLiteral("pattern_dock"));
  auto* w = new QWidget(this);
  auto* lay = new QVBoxLayout(w);

  m_pick = new QPushButton(tr("Pick targets"), w);
  m_pick->setObjectName(QStringLiteral("pattern_pick"));
  m_pick->setCheckable(true);
  m_pick->setToolTip(
      tr("Pattern mode: click the fine view to add a target, drag one to move it, right-click it "
         "to remove it"));
  lay->addWidget(m_pick);

  auto* form = new QFormLayout;
  m_shape = new QComboBox(w);
  m_shape->setObjectName(QStringLiteral("pattern_shape"));
  m_shape->addItems({tr("line"), tr("square"), tr("circle"), tr("grid")});
  m_shape->setToolTip(
      tr("A predefined pattern: line and circle of N, a square of 4, a grid of "
         "k x k (k the smallest with k^2 >= N)"));
  m_count = new QSpinBox(w);
  m_count->setObjectName(QStringLiteral("pattern_count"));
  m_count->setRange(1, 25);
  m_count->setValue(3);
  m_count->setToolTip(tr("N: how many targets the predefined pattern has"));
  m_spacing = new QDoubleSpinBox(w);
  m_spacing->setObjectName(QStringLiteral("pattern_spacing"));
  m_spacing->setRange(75.0, 2000.0);
  m_spacing->setValue(140.0);
  m_spacing->setSuffix(tr(" um"));
  m_spacing->setToolTip(
      tr("Distance between neighbouring targets of the predefined pattern "
         "(at least a sphere diameter)"));
  m_place = new QPushButton(tr("Place at next click"), w);
  m_place->setObjectName(QStringLiteral("pattern_place"));
  m_place->setToolTip(
      tr("The next click on the fine view lays the predefined pattern centred "
         "there (added to the targets)"));
  form->addRow(tr("Shape"), m_shape);
  form->addRow(tr("Count"), m_count);
  form->addRow(tr("Spacing"), m_spacing);
  form->addRow(m_place);
  m_planner = new QComboBox(w);
  m_planner->setObjectName(QStringLiteral("pattern_planner"));
  m_planner->addItems({QStringLiteral("ours"), QStringLiteral("thesis")});
  m_planner->setToolTip(tr("ours: minimum total travel assignment; thesis: closest sphere first"));
  form->addRow(tr("Assignment"), m_planner);
  lay->addLayout(form);

  m_list = new QListWidget(w);
  m_list->setObjectName(QStringLiteral("pattern_targets"));
  m_list->setToolTip(
      tr("The targets (fine view px, and um from the image corner); Delete "
         "removes the selected one"));
  lay->addWidget(m_list, 1);
  auto* del = new QShortcut(QKeySequence::Delete, m_list, nullptr, nullptr, Qt::WidgetShortcut);
  connect(del, &QShortcut::activated, this, [this] { removeTarget(m_list->currentRow()); });

  auto* row = new QHBoxLayout;
  auto* clear = new QPushButton(tr("Clear"), w);
  clear->setObjectName(QStringLiteral("pattern_clear"));
  clear->setToolTip(tr("Remove every target"));
  m_start = new QPushButton(tr("Start"), w);
  m_start->setObjectName(QStringLiteral("pattern_start"));
  m_start->setToolTip(tr("Push the spheres in view into the targets (the pattern task)"));
  m_cancel = new QPushButton(tr("Cancel"), w);
  m_cancel->setObjectName(QStringLiteral("pattern_cancel"));
  m_cancel->setToolTip(tr("Stop the probe; the spheres already placed stay where they are"));
  row->addWidget(clear);
  row->addWidget(m_start);
  row->addWidget(m_cancel);
  lay->addLayout(row);
  m_progress = new QProgressBar(w);
  m_progress->setObjectName(QStringLiteral("pattern_progress"));
  m_progress->setRange(0, 1000);
  m_progress->setToolTip(tr("The pattern task's progress: spheres placed of the targets"));
  lay->addWidget(m_progress);
  m_status = new QLabel(tr("no targets"), w);
  m_status->setObjectName(QStringLiteral("pattern_status"));
  m_status->setWordWrap(true);
  m_status->setToolTip(tr("What the pattern task is doing, or why it stopped"));
  lay->addWidget(m_status);
  setWidget(w);

  connect(m_pick, &QPushButton::toggled, this, &PatternPanel::setPicking);
  connect(m_place, &QPushButton::clicked, this, [this] {
    m_placeNext = true;
    setPicking(true);
    m_status->setText(tr("click the fine view where the pattern's centre goes"));
  });
  connect(clear, &QPushButton::clicked, this, &PatternPanel::clearTargets);
  connect(m_start, &QPushButton::clicked, this, &PatternPanel::start);
  connect(m_cancel, &QPushButton::clicked, this, &PatternPanel::cancel);
  for (QAction* a : m_exclusive) {
    connect(a, &QAction::toggled, this, [this](bool on) {
      if (on) {
        m_pick->setChecked(false);
      }
    });
  }
  if (m_view) {
    m_view->installEventFilter(this);
  }
  if (m_bridge) {
    connect(m_bridge, &EngineBridge::snapshotUpdated, this, &PatternPanel::onSnapshot);
  }
}

bool PatternPanel::picking() const noexcept {
  return m_pick->isChecked();
}

void PatternPanel::setPicking(bool on) {
  if (m_pick->isChecked() != on) {
    m_pick->setChecked(on);  // emits toggled, which comes back here
    return;
  }
  if (on) {
    for (QAction* a : m_exclusive) {
      a->setChecked(false);
    }
  } else {
    m_placeNext = false;
  }
  bool other = false;  // a picking mode of the window's own keeps the view picking
  for (QAction* a : m_exclusive) {
    other = other || a->isChecked();
  }
  if (m_view) {
    m_view->setPicking(on || other);
  }
}

int PatternPanel::targetNear(QPointF p) const {
  const double um = m_view ? m_view->pixelSizeUm() : 0.0;
  const double r = um > 0.0 ? 0.5 * kSphereUm / um : 10.0;
  int best = -1;
  double best_d = std::max(r, 6.0);
  for (int i = 0; i < m_targets.size(); ++i) {
    const double d = std::hypot(m_targets[i].x() - p.x(), m_targets[i].y() - p.y());
    if (d <= best_d) {
      best_d = d;
      best = i;
    }
  }
  return best;
}

bool PatternPanel::eventFilter(QObject* watched, QEvent* event) {
  if (watched != m_view || !picking() || !m_view->hasImage()) {
    return QDockWidget::eventFilter(watched, event);
  }
  const auto inImage = [this](QPointF ip) {
    return ip.x() >= 0 && ip.y() >= 0 && ip.x() < m_view->image().width() &&
           ip.y() < m_view->image().height();
  };
  switch (event->type()) {
    case QEvent::MouseButtonPress: {
      auto* e = static_cast<QMouseEvent*>(event);
      if (e->button() != Qt::LeftButton) {
        break;
      }
      const QPointF ip = m_view->imageFromWidget(e->position());
      if (!inImage(ip)) {
        return true;
      }
      if (m_placeNext) {
        placePattern(ip);
        return true;
      }
      const int k = targetNear(ip);
      if (k >= 0) {
        m_dragging = k;
      } else {
        addTarget(ip);
      }
      return true;  // the window's own click (servo) does not see it
    }
    case QEvent::MouseMove:
      if (m_dragging >= 0 && m_dragging < m_targets.size()) {
        const QPointF ip = m_view->imageFromWidget(static_cast<QMouseEvent*>(event)->position());
        if (inImage(ip)) {
          m_targets[m_dragging] = ip;
          refresh();
        }
      }
      break;
    case QEvent::MouseButtonRelease:
      m_dragging = -1;
      break;
    case QEvent::ContextMenu: {
      const int k =
          targetNear(m_view->imageFromWidget(static_cast<QContextMenuEvent*>(event)->pos()));
      if (k >= 0) {
        removeTarget(k);
        return true;
      }
      break;
    }
    default:
      break;
  }
  return QDockWidget::eventFilter(watched, event);
}

void PatternPanel::addTarget(QPointF p) {
  m_targets.push_back(p);
  refresh();
}

void PatternPanel::removeTarget(int index) {
  if (index >= 0 && index < m_targets.size()) {
    m_targets.removeAt(index);
    refresh();
  }
}

void PatternPanel::clearTargets() {
  m_targets.clear();
  refresh();
}

void PatternPanel::placePattern(QPointF c) {
  m_placeNext = false;
  const double um = m_view ? m_view->pixelSizeUm() : 0.0;
  if (um <= 0.0) {
    m_status->setText(tr("no pixel size yet: calibrate, or let a servo measure the Jacobian"));
    return;
  }
  const double s = m_spacing->value() / um;
  const int n = m_count->value();
  QVector<QPointF> pts;
  switch (m_shape->currentIndex()) {
    case 0:  // line
      for (int i = 0; i < n; ++i) {
        pts.push_back(c + QPointF((i - 0.5 * (n - 1)) * s, 0.0));
      }
      break;
    case 1:  // square
      for (QPointF q : {QPointF(-1, -1), QPointF(1, -1), QPointF(1, 1), QPointF(-1, 1)}) {
        pts.push_back(c + 0.5 * s * q);
      }
      break;
    case 2: {  // circle, neighbours s apart
      const double r = n > 1 ? s / (2.0 * std::sin(M_PI / n)) : 0.0;
      for (int i = 0; i < n; ++i) {
        pts.push_back(c + QPointF(r * std::cos(2 * M_PI * i / n), r * std::sin(2 * M_PI * i / n)));
      }
      break;
    }
    default: {  // grid
      const int k = static_cast<int>(std::ceil(std::sqrt(static_cast<double>(n))));
      for (int i = 0; i < k; ++i) {
        for (int j = 0; j < k; ++j) {
          pts.push_back(c + QPointF((i - 0.5 * (k - 1)) * s, (j - 0.5 * (k - 1)) * s));
        }
      }
      break;
    }
  }
  for (const QPointF& p : pts) {
    m_targets.push_back(p);
  }
  refresh();
}

void PatternPanel::refresh() {
  const double um = m_view ? m_view->pixelSizeUm() : 0.0;
  m_list->clear();
  QVector<ViewOverlay> marks;
  const double r = um > 0.0 ? 0.5 * kSphereUm / um : 10.0;
  for (int i = 0; i < m_targets.size(); ++i) {
    const QPointF& p = m_targets[i];
    QString line = tr("%1: (%2, %3) px").arg(i + 1).arg(p.x(), 0, 'f', 1).arg(p.y(), 0, 'f', 1);
    if (um > 0.0) {
      line += tr("  (%1, %2) um").arg(p.x() * um, 0, 'f', 1).arg(p.y() * um, 0, 'f', 1);
    }
    m_list->addItem(line);
    marks.push_back({ViewOverlay::Kind::Circle, {p}, r, QColor(255, 0, 200), {}});
    marks.push_back({ViewOverlay::Kind::Point, {p}, 0.4 * r, QColor(255, 0, 200), {}});
    marks.push_back({ViewOverlay::Kind::Text,
                     {p + QPointF(r, -r)},
                     0.0,
                     QColor(255, 0, 200),
                     QString::number(i + 1)});
  }
  if (m_view) {
    m_view->setExtraOverlays(marks);
  }
  if (m_task == 0) {
    m_status->setText(m_targets.isEmpty() ? tr("no targets")
                                          : tr("%n target(s)", nullptr, m_targets.size()));
  }
}

void PatternPanel::start() {
  if (!m_bridge) {
    return;
  }
  if (m_targets.isEmpty()) {
    m_status->setText(tr("click targets on the fine view first"));
    return;
  }
  nlohmann::json t = nlohmann::json::array();
  for (const QPointF& p : m_targets) {
    t.push_back({p.x(), p.y()});
  }
  setPicking(false);
  m_task = m_bridge->startTask(
      "pattern", {{"targets", t}, {"planner", m_planner->currentText().toStdString()}});
  m_status->setText(m_task ? tr("starting the pattern") : tr("refused (see the status bar)"));
  m_progress->setValue(0);
}

void PatternPanel::cancel() {
  if (m_bridge && m_task != 0) {
    m_bridge->cancelTask();
  }
}

void PatternPanel::onSnapshot(umanip::SnapshotPtr snapshot) {
  if (!snapshot || m_task == 0 || snapshot->task.id != m_task) {
    return;
  }
  const TaskState& t = snapshot->task;
  m_progress->setValue(static_cast<int>(std::lround(1000.0 * t.progress)));
  const QString msg = QString::fromStdString(t.message);
  switch (t.phase) {
    case TaskPhase::Running:
      m_status->setText(msg);
      break;
    case TaskPhase::Succeeded:
      m_status->setText(tr("done: %1").arg(msg));
      break;
    default:
      m_status->setText(
          tr("%1: %2").arg(QString::fromStdString(std::string(taskPhaseName(t.phase))), msg));
      break;
  }
}

}  // namespace umanip
