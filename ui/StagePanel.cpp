// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/StagePanel.h"

#include <algorithm>
#include <cmath>

#include <nlohmann/json.hpp>

#include <QCheckBox>
#include <QComboBox>
#include <QDoubleSpinBox>
#include <QFile>
#include <QGridLayout>
#include <QGroupBox>
#include <QHBoxLayout>
#include <QKeySequence>
#include <QLabel>
#include <QLineEdit>
#include <QListWidget>
#include <QMessageBox>
#include <QPushButton>
#include <QSaveFile>
#include <QShortcut>
#include <QStackedWidget>
#include <QVBoxLayout>

#include "devices/api/Stage.h"
#include "ui/EngineBridge.h"

namespace umanip {

QVector<StageInfo> describeStages(const Workstation& workstation) {
  QVector<StageInfo> out;
  for (const auto& [label, stage] : workstation.stages) {
    if (!stage) {
      continue;
    }
    StageInfo s;
    s.name = QString::fromStdString(label);
    for (const AxisInfo& a : stage->axes()) {
      s.axes.push_back({QString::fromStdString(a.name), a.min_um, a.max_um, a.rotary});
    }
    out.push_back(std::move(s));
  }
  return out;
}

namespace {

QString unit(const StageAxisInfo& a) {
  return a.rotary ? QStringLiteral("deg") : QStringLiteral("um");
}

}  // namespace

StagePanel::StagePanel(QVector<StageInfo> stages, EngineBridge* bridge, QString positions_file,
                       QWidget* parent)
    : QWidget(parent),
      m_stages(std::move(stages)),
      m_bridge(bridge),
      m_file(std::move(positions_file)) {
  auto* lay = new QVBoxLayout(this);

  // Every axis of every stage, live.
  auto* readout = new QGroupBox(tr("Positions (encoders)"), this);
  auto* rg = new QGridLayout(readout);
  rg->setHorizontalSpacing(10);
  for (int i = 0; i < m_stages.size(); ++i) {
    const StageInfo& st = m_stages[i];
    rg->addWidget(new QLabel(QStringLiteral("<b>%1</b>").arg(st.name), readout), i, 0);
    for (int k = 0; k < st.axes.size(); ++k) {
      auto* l = new QLabel(QStringLiteral("%1 -").arg(st.axes[k].name), readout);
      l->setObjectName(QStringLiteral("pos_%1_%2").arg(st.name, st.axes[k].name));
      l->setFont(QFont(QStringLiteral("monospace"), 9));
      l->setToolTip(tr("%1 axis %2: encoder position (%3), travel %4 to %5")
                        .arg(st.name, st.axes[k].name, unit(st.axes[k]))
                        .arg(st.axes[k].min_um, 0, 'f', 1)
                        .arg(st.axes[k].max_um, 0, 'f', 1));
      rg->addWidget(l, i, k + 1);
      m_readout[st.name].push_back(l);
    }
  }
  lay->addWidget(readout);

  // Jog and go-to of the selected stage.
  auto* jog = new QGroupBox(tr("Move"), this);
  auto* jl = new QVBoxLayout(jog);
  auto* top = new QHBoxLayout;
  m_stageBox = new QComboBox(jog);
  m_stageBox->setObjectName(QStringLiteral("stage_select"));
  m_stageBox->setToolTip(tr("The stage the jog buttons, the arrow keys and go-to move"));
  m_step = new QComboBox(jog);
  m_step->setObjectName(QStringLiteral("jog_step"));
  for (double s : {0.1, 0.5, 1.0, 5.0, 10.0, 50.0, 100.0, 500.0}) {
    m_step->addItem(QStringLiteral("%1 um").arg(s), s);
  }
  m_step->setCurrentIndex(4);
  m_step->setToolTip(tr("Jog step of the linear axes (Shift with a key: ten steps)"));
  m_stepDeg = new QComboBox(jog);
  m_stepDeg->setObjectName(QStringLiteral("jog_step_deg"));
  for (double s : {0.01, 0.1, 0.5, 1.0, 5.0}) {
    m_stepDeg->addItem(QStringLiteral("%1 deg").arg(s), s);
  }
  m_stepDeg->setCurrentIndex(2);
  m_stepDeg->setToolTip(tr("Jog step of the rotary axes"));
  top->addWidget(m_stageBox);
  top->addWidget(m_step);
  top->addWidget(m_stepDeg);
  jl->addLayout(top);
  m_pages = new QStackedWidget(jog);
  for (int i = 0; i < m_stages.size(); ++i) {
    m_stageBox->addItem(m_stages[i].name);
    m_pages->addWidget(buildJogPage(m_stages[i], i));
  }
  connect(m_stageBox, &QComboBox::currentIndexChanged, m_pages, &QStackedWidget::setCurrentIndex);
  jl->addWidget(m_pages);
  m_keys = new QCheckBox(tr("Arrow keys jog"), jog);
  m_keys->setObjectName(QStringLiteral("keys_jog"));
  m_keys->setToolTip(
      tr("Left/Right: x -/+; Up/Down: y -/+ (up on the top views); PgUp/PgDn: z +/-; with Shift: "
         "ten steps. Off while typing in other boxes."));
  jl->addWidget(m_keys);
  lay->addWidget(jog);

  // Saved positions.
  auto* saved = new QGroupBox(tr("Saved positions"), this);
  auto* sl = new QVBoxLayout(saved);
  m_list = new QListWidget(saved);
  m_list->setObjectName(QStringLiteral("saved_positions"));
  m_list->setToolTip(tr("Double-click to visit; edit a name in place (F2)"));
  m_list->setMinimumHeight(80);
  sl->addWidget(m_list);
  auto* row = new QHBoxLayout;
  m_name = new QLineEdit(saved);
  m_name->setObjectName(QStringLiteral("position_name"));
  m_name->setPlaceholderText(tr("name"));
  m_name->setToolTip(tr("Name of the position to save (empty: P1, P2, ...)"));
  auto* save = new QPushButton(tr("Save here"), saved);
  save->setObjectName(QStringLiteral("save_position"));
  save->setToolTip(tr("Save the selected stage's position now under the name"));
  auto* visitB = new QPushButton(tr("Visit"), saved);
  visitB->setObjectName(QStringLiteral("visit_position"));
  visitB->setToolTip(tr("Move the stage of the selected entry to its position"));
  auto* remove = new QPushButton(tr("Remove"), saved);
  remove->setObjectName(QStringLiteral("remove_position"));
  remove->setToolTip(tr("Remove the selected entry"));
  row->addWidget(m_name, 1);
  row->addWidget(save);
  row->addWidget(visitB);
  row->addWidget(remove);
  sl->addLayout(row);
  auto* where = new QLabel(m_file.isEmpty() ? tr("not recorded: kept for this session only")
                                            : tr("kept in %1").arg(m_file),
                           saved);
  where->setWordWrap(true);
  where->setStyleSheet(QStringLiteral("color:gray;"));
  sl->addWidget(where);
  lay->addWidget(saved, 1);
  connect(save, &QPushButton::clicked, this, [this] {
    savePosition(m_name->text().trimmed());
    m_name->clear();
  });
  connect(m_name, &QLineEdit::returnPressed, save, &QPushButton::click);
  connect(visitB, &QPushButton::clicked, this, [this] { visit(m_list->currentRow()); });
  connect(remove, &QPushButton::clicked, this, [this] { removePosition(m_list->currentRow()); });
  connect(m_list, &QListWidget::itemDoubleClicked, this,
          [this](QListWidgetItem* it) { visit(m_list->row(it)); });
  connect(m_list, &QListWidget::itemChanged, this, [this](QListWidgetItem* it) {
    const int i = m_list->row(it);
    if (m_listFromCode || i < 0 || i >= m_saved.size()) {
      return;
    }
    QString name = it->text().section(QStringLiteral("  ("), 0, 0).trimmed();
    if (!name.isEmpty()) {
      m_saved[i].name = name;
    }
    storePositions();
    refreshList();
  });

  setCurrentStage(QStringLiteral("probe"));  // the stage moved most, when there is one
  buildShortcuts();
  if (m_bridge) {
    // A refused or dropped move leaves the stage where it is: the next jog starts from the
    // encoders again.
    connect(m_bridge, &EngineBridge::engineEvent, this,
            [this](const QString& type, const QString&) {
              if (type.endsWith(QStringLiteral("refused")) ||
                  type == QStringLiteral("command_dropped") || type == QStringLiteral("trip")) {
                m_target.clear();
              }
            });
  }
  loadPositions();
}

QWidget* StagePanel::buildJogPage(const StageInfo& st, int stage_index) {
  auto* page = new QWidget(m_pages);
  auto* g = new QGridLayout(page);
  g->setContentsMargins(0, 0, 0, 0);
  for (int k = 0; k < st.axes.size(); ++k) {
    const StageAxisInfo& a = st.axes[k];
    auto* minus = new QPushButton(QStringLiteral("%1 -").arg(a.name), page);
    minus->setObjectName(QStringLiteral("jog_%1_%2_minus").arg(st.name, a.name));
    minus->setToolTip(tr("Jog %1 %2 by one step in -").arg(st.name, a.name));
    minus->setAutoRepeat(true);
    minus->setAutoRepeatDelay(400);
    minus->setAutoRepeatInterval(250);
    auto* plus = new QPushButton(QStringLiteral("%1 +").arg(a.name), page);
    plus->setObjectName(QStringLiteral("jog_%1_%2_plus").arg(st.name, a.name));
    plus->setToolTip(tr("Jog %1 %2 by one step in +").arg(st.name, a.name));
    plus->setAutoRepeat(true);
    plus->setAutoRepeatDelay(400);
    plus->setAutoRepeatInterval(250);
    auto* box = new QDoubleSpinBox(page);
    box->setObjectName(QStringLiteral("goto_%1_%2").arg(st.name, a.name));
    box->setDecimals(3);
    box->setRange(a.min_um, a.max_um);
    box->setSuffix(QStringLiteral(" ") + unit(a));
    box->setKeyboardTracking(false);
    box->setToolTip(tr("Go-to target of %1 %2 (travel %3 to %4 %5)")
                        .arg(st.name, a.name)
                        .arg(a.min_um, 0, 'f', 1)
                        .arg(a.max_um, 0, 'f', 1)
                        .arg(unit(a)));
    g->addWidget(minus, k, 0);
    g->addWidget(plus, k, 1);
    g->addWidget(box, k, 2);
    m_goto[st.name].push_back(box);
    connect(minus, &QPushButton::clicked, this, [this, stage_index, k] {
      setCurrentStage(m_stages[stage_index].name);
      jog(k, -1);
    });
    connect(plus, &QPushButton::clicked, this, [this, stage_index, k] {
      setCurrentStage(m_stages[stage_index].name);
      jog(k, +1);
    });
  }
  auto* here = new QPushButton(tr("Here"), page);
  here->setObjectName(QStringLiteral("goto_here_%1").arg(st.name));
  here->setToolTip(tr("Fill the go-to boxes with where %1 is now").arg(st.name));
  auto* go = new QPushButton(tr("Go to"), page);
  go->setObjectName(QStringLiteral("goto_%1").arg(st.name));
  go->setToolTip(
      tr("Move %1 to the go-to boxes' target (checked against the soft limits)").arg(st.name));
  auto* ref = new QPushButton(tr("Reference"), page);
  ref->setObjectName(QStringLiteral("reference_%1").arg(st.name));
  ref->setToolTip(
      tr("Reference move of %1: every axis drives to its reference switch (GCS FRF), ignoring the "
         "soft limits; asks first. Refused while a task runs or a trip is latched.")
          .arg(st.name));
  const int n = static_cast<int>(st.axes.size());
  g->addWidget(here, n, 0);
  g->addWidget(go, n, 1);
  g->addWidget(ref, n, 2);
  connect(ref, &QPushButton::clicked, this, [this, name = st.name] {
    const bool yes = m_confirmReference
                         ? m_confirmReference(name)
                         : QMessageBox::question(
                               this, tr("Reference %1").arg(name),
                               tr("Reference %1? Every axis drives to its reference switch, "
                                  "ignoring the soft limits: keep the tool clear of the sample.")
                                   .arg(name)) == QMessageBox::Yes;
    if (yes) {
      reference(name);
    }
  });
  connect(here, &QPushButton::clicked, this, [this, name = st.name] {
    if (!m_last) {
      return;
    }
    auto it = m_last->stages.find(name.toStdString());
    if (it == m_last->stages.end()) {
      return;
    }
    auto& boxes = m_goto[name];
    for (std::size_t k = 0; k < boxes.size() && k < it->second.position_um.size(); ++k) {
      boxes[k]->setValue(it->second.position_um[k]);
    }
  });
  connect(go, &QPushButton::clicked, this, [this, name = st.name] {
    setCurrentStage(name);
    goTo();
  });
  return page;
}

void StagePanel::buildShortcuts() {
  struct Key {
    int key;
    const char* axis;
    int sign;
  };
  const Key keys[] = {{Qt::Key_Left, "x", -1},   {Qt::Key_Right, "x", +1},
                      {Qt::Key_Up, "y", -1},     {Qt::Key_Down, "y", +1},
                      {Qt::Key_PageUp, "z", +1}, {Qt::Key_PageDown, "z", -1}};
  for (const Key& k : keys) {
    for (int steps : {1, 10}) {
      const QKeySequence seq(steps == 1 ? k.key : (Qt::SHIFT | k.key));
      auto* sc = new QShortcut(seq, this);
      sc->setContext(Qt::WindowShortcut);
      sc->setEnabled(false);
      connect(m_keys, &QCheckBox::toggled, sc, &QShortcut::setEnabled);
      connect(sc, &QShortcut::activated, this,
              [this, axis = QString::fromLatin1(k.axis), sign = k.sign, steps] {
                const StageInfo* st = info(currentStage());
                if (!st) {
                  return;
                }
                for (int i = 0; i < st->axes.size(); ++i) {
                  if (st->axes[i].name == axis) {
                    jog(i, sign, steps);
                    return;
                  }
                }
                emit message(tr("%1 has no %2 axis").arg(st->name, axis));
              });
    }
  }
}

double StagePanel::stepUm() const {
  return m_step->currentData().toDouble();
}
double StagePanel::stepDeg() const {
  return m_stepDeg->currentData().toDouble();
}
QString StagePanel::currentStage() const {
  return m_stageBox->currentText();
}
void StagePanel::setCurrentStage(const QString& stage) {
  const int i = m_stageBox->findText(stage);
  if (i >= 0) {
    m_stageBox->setCurrentIndex(i);
  }
}

const StageInfo* StagePanel::info(const QString& stage) const {
  for (const StageInfo& s : m_stages) {
    if (s.name == stage) {
      return &s;
    }
  }
  return nullptr;
}

void StagePanel::moveTo(const QString& stage, const std::vector<double>& target) {
  if (!m_bridge) {
    emit message(tr("no engine: cannot move %1").arg(stage));
    return;
  }
  m_target[stage] = target;
  m_bridge->moveStage(stage, target);
}

void StagePanel::jog(int axis, int sign, int steps) {
  const QString stage = currentStage();
  const StageInfo* st = info(stage);
  if (!st || axis < 0 || axis >= st->axes.size()) {
    return;
  }
  if (!m_last || !m_last->stages.contains(stage.toStdString())) {
    emit message(tr("jog: no position of %1 yet").arg(stage));
    return;
  }
  const std::vector<double>& enc = m_last->stages.at(stage.toStdString()).position_um;
  auto t = m_target.find(stage);
  std::vector<double> target =
      t != m_target.end() && t->second.size() == enc.size() ? t->second : enc;
  if (static_cast<std::size_t>(axis) >= target.size()) {
    return;
  }
  const double step = st->axes[axis].rotary ? stepDeg() : stepUm();
  target[static_cast<std::size_t>(axis)] += sign * steps * step;
  moveTo(stage, target);
}

void StagePanel::reference(const QString& stage) {
  if (!m_bridge) {
    emit message(tr("no engine: cannot reference %1").arg(stage));
    return;
  }
  m_target.erase(stage);
  m_bridge->referenceStage(stage);
  emit message(tr("referencing %1").arg(stage));
}

void StagePanel::goTo() {
  const QString stage = currentStage();
  auto it = m_goto.find(stage);
  if (it == m_goto.end()) {
    return;
  }
  std::vector<double> target;
  for (QDoubleSpinBox* b : it->second) {
    target.push_back(b->value());
  }
  moveTo(stage, target);
}

void StagePanel::savePosition(const QString& name) {
  const QString stage = currentStage();
  if (!m_last || !m_last->stages.contains(stage.toStdString())) {
    emit message(tr("save: no position of %1 yet").arg(stage));
    return;
  }
  SavedPosition p;
  p.name = name.isEmpty() ? QStringLiteral("P%1").arg(m_saved.size() + 1) : name;
  p.stage = stage;
  p.position_um = m_last->stages.at(stage.toStdString()).position_um;
  m_saved.push_back(std::move(p));
  storePositions();
  refreshList();
  m_list->setCurrentRow(static_cast<int>(m_saved.size()) - 1);
}

void StagePanel::visit(int index) {
  if (index < 0 || index >= m_saved.size()) {
    emit message(tr("visit: select a saved position first"));
    return;
  }
  const SavedPosition& p = m_saved[index];
  const StageInfo* st = info(p.stage);
  if (!st || static_cast<std::size_t>(st->axes.size()) != p.position_um.size()) {
    emit message(tr("visit '%1': this workstation has no stage '%2' with %3 axes")
                     .arg(p.name, p.stage)
                     .arg(p.position_um.size()));
    return;
  }
  setCurrentStage(p.stage);
  moveTo(p.stage, p.position_um);
  emit message(tr("moving %1 to '%2'").arg(p.stage, p.name));
}

void StagePanel::removePosition(int index) {
  if (index < 0 || index >= m_saved.size()) {
    return;
  }
  m_saved.remove(index);
  storePositions();
  refreshList();
}

void StagePanel::refreshList() {
  m_listFromCode = true;
  m_list->clear();
  for (const SavedPosition& p : m_saved) {
    QStringList v;
    for (double x : p.position_um) {
      v << QString::number(x, 'f', 2);
    }
    // One text for display and editing (a list item has one): a renamed entry keeps the part
    // before "  (".
    auto* it = new QListWidgetItem(
        QStringLiteral("%1  (%2: %3)").arg(p.name, p.stage, v.join(QStringLiteral(", "))), m_list);
    it->setFlags(it->flags() | Qt::ItemIsEditable);
  }
  m_listFromCode = false;
}

void StagePanel::storePositions() {
  if (m_file.isEmpty()) {
    return;
  }
  nlohmann::json arr = nlohmann::json::array();
  for (const SavedPosition& p : m_saved) {
    arr.push_back({{"name", p.name.toStdString()},
                   {"stage", p.stage.toStdString()},
                   {"position_um", p.position_um}});
  }
  const std::string text = nlohmann::json{{"positions", arr}}.dump(2) + "\n";
  QSaveFile f(m_file);  // written beside, then renamed: a crash leaves the old file whole
  if (!f.open(QIODevice::WriteOnly) ||
      f.write(text.data(), static_cast<qint64>(text.size())) != static_cast<qint64>(text.size()) ||
      !f.commit()) {
    m_fileError = tr("cannot write %1: %2").arg(m_file, f.errorString());
    emit message(m_fileError);
    return;
  }
  m_fileError.clear();
}

void StagePanel::loadPositions() {
  if (m_file.isEmpty() || !QFile::exists(m_file)) {
    return;
  }
  QFile f(m_file);
  if (!f.open(QIODevice::ReadOnly)) {
    m_fileError = tr("cannot read %1: %2").arg(m_file, f.errorString());
    return;
  }
  const QByteArray bytes = f.readAll();
  nlohmann::json j =
      nlohmann::json::parse(bytes.constData(), bytes.constData() + bytes.size(), nullptr, false);
  if (j.is_discarded() || !j.is_object() || !j.contains("positions") ||
      !j["positions"].is_array()) {
    m_fileError = tr("%1: not a positions file ({\"positions\": [...]})").arg(m_file);
    return;
  }
  for (const auto& e : j["positions"]) {
    if (!e.is_object() || !e.contains("name") || !e["name"].is_string() || !e.contains("stage") ||
        !e["stage"].is_string() || !e.contains("position_um") || !e["position_um"].is_array()) {
      m_fileError = tr("%1: an entry needs name, stage and position_um: %2")
                        .arg(m_file, QString::fromStdString(e.dump()));
      continue;
    }
    SavedPosition p;
    p.name = QString::fromStdString(e["name"].get<std::string>());
    p.stage = QString::fromStdString(e["stage"].get<std::string>());
    bool ok = true;
    for (const auto& x : e["position_um"]) {
      ok = ok && x.is_number() && std::isfinite(x.get<double>());
      if (ok) {
        p.position_um.push_back(x.get<double>());
      }
    }
    if (!ok) {
      m_fileError = tr("%1: position_um of '%2' must be finite numbers").arg(m_file, p.name);
      continue;
    }
    m_saved.push_back(std::move(p));
  }
  refreshList();
}

void StagePanel::showSnapshot(umanip::SnapshotPtr snapshot) {
  if (!snapshot) {
    return;
  }
  m_last = snapshot;
  const Snapshot& s = *snapshot;
  // Something other than the operator's last move may be driving a stage (a task, a trip): the
  // next jog starts from its encoders.
  if (s.task.phase == TaskPhase::Running || s.safety.latched || s.safety.emergency_stop) {
    m_target.clear();
  }
  for (const StageInfo& st : m_stages) {
    auto it = s.stages.find(st.name.toStdString());
    auto& labels = m_readout[st.name];
    if (it == s.stages.end()) {
      for (std::size_t k = 0; k < labels.size(); ++k) {
        labels[k]->setText(
            QStringLiteral("%1 (no reading)").arg(st.axes[static_cast<int>(k)].name));
      }
      continue;
    }
    const StageView& v = it->second;
    if (!m_gotoFilled.contains(st.name)) {  // the go-to boxes start where the stage is
      m_gotoFilled.insert(st.name);
      auto& boxes = m_goto[st.name];
      for (std::size_t k = 0; k < boxes.size() && k < v.position_um.size(); ++k) {
        boxes[k]->setValue(v.position_um[k]);
      }
    }
    if (std::any_of(v.command_v_um_s.begin(), v.command_v_um_s.end(),
                    [](double x) { return x != 0.0; })) {
      m_target.erase(st.name);
    }
    for (std::size_t k = 0; k < labels.size() && k < v.position_um.size(); ++k) {
      const StageAxisInfo& a = st.axes[static_cast<int>(k)];
      labels[k]->setText(QStringLiteral("%1 %2 %3")
                             .arg(a.name)
                             .arg(v.position_um[k], 10, 'f', a.rotary ? 4 : 3)
                             .arg(unit(a)));
    }
  }
}

}  // namespace umanip
