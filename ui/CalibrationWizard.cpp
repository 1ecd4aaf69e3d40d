// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/CalibrationWizard.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <iterator>

#include <QAbstractButton>
#include <QComboBox>
#include <QDoubleSpinBox>
#include <QFormLayout>
#include <QHBoxLayout>
#include <QHeaderView>
#include <QLabel>
#include <QProgressBar>
#include <QSpinBox>
#include <QTableWidget>
#include <QVBoxLayout>
#include <QWizardPage>
#include <qcustomplot.h>

#include "ui/EngineBridge.h"

namespace umanip {

namespace {

/// A page whose completeness is a function (the run page: complete once the run succeeded).
class FnPage : public QWizardPage {
 public:
  explicit FnPage(std::function<bool()> complete = {}) : m_complete(std::move(complete)) {}
  bool isComplete() const override { return m_complete ? m_complete() : QWizardPage::isComplete(); }
  void refresh() { emit completeChanged(); }

 private:
  std::function<bool()> m_complete;
};

QString number(double v, int decimals) {
  return QString::number(v, 'f', decimals);
}

double jnum(const nlohmann::json& j, const char* key, double fallback = 0.0) {
  return j.contains(key) && j[key].is_number() ? j[key].get<double>() : fallback;
}

}  // namespace

CalibrationWizard::CalibrationWizard(EngineBridge* bridge, QWidget* parent)
    : QWizard(parent), m_bridge(bridge) {
  setObjectName(QStringLiteral("calibration_wizard"));
  setWindowTitle(tr("Calibration wizard"));
  setOption(QWizard::HaveCustomButton1, true);
  setButtonText(QWizard::CustomButton1, tr("Redo"));
  setButtonText(QWizard::FinishButton, tr("Accept"));
  button(QWizard::CustomButton1)->setToolTip(tr("Discard this result and run the pattern again"));
  button(QWizard::FinishButton)
      ->setToolTip(tr("Save the calibration to the store and use it at once"));

  // 1. Camera.
  auto* cameraPage = new FnPage;
  cameraPage->setTitle(tr("Camera"));
  cameraPage->setSubTitle(tr("The camera to calibrate."));
  m_camera = new QComboBox;
  m_camera->setObjectName(QStringLiteral("wizard_camera"));
  m_camera->setToolTip(
      tr("fine and coarse: the top views (their magnification follows the zoom); "
         "side: the side view (the x-z plane)"));
  QStringList cameras;
  if (m_bridge && m_bridge->snapshot()) {
    for (const auto& [name, view] : m_bridge->snapshot()->cameras) {
      cameras << QString::fromStdString(name);
    }
  }
  if (cameras.isEmpty()) {
    cameras = {QStringLiteral("fine"), QStringLiteral("coarse"), QStringLiteral("side")};
  }
  // The fine view first: the one servoing uses.
  std::sort(cameras.begin(), cameras.end(), [](const QString& a, const QString& b) {
    const QStringList order = {QStringLiteral("fine"), QStringLiteral("coarse"),
                               QStringLiteral("side")};
    const auto ia = order.indexOf(a), ib = order.indexOf(b);
    return (ia < 0 ? 99 : ia) < (ib < 0 ? 99 : ib);
  });
  m_camera->addItems(cameras);
  auto* cl = new QFormLayout(cameraPage);
  cl->addRow(tr("Camera"), m_camera);
  setPage(CameraPage, cameraPage);

  // 2. Method.
  auto* methodPage = new FnPage;
  methodPage->setTitle(tr("Method"));
  methodPage->setSubTitle(
      tr("A virtual pattern traced by a tool (its stage is calibrated), or a "
         "glass grid under the camera, in focus."));
  m_method = new QComboBox;
  m_method->setObjectName(QStringLiteral("wizard_method"));
  m_method->setToolTip(
      tr("Virtual pattern: the tool visits a grid and the model maps its stage to "
         "the image. Glass: one look at a lithographic grid of known pitch."));
  auto* ml = new QFormLayout(methodPage);
  ml->addRow(tr("Method"), m_method);
  setPage(MethodPage, methodPage);
  updateMethodChoices();
  connect(m_camera, &QComboBox::currentIndexChanged, this, [this] { updateMethodChoices(); });

  // 3. Pattern.
  auto* patternPage = new FnPage;
  patternPage->setTitle(tr("Pattern"));
  patternPage->setSubTitle(
      tr("Grid size, pitch and layers. The choice is checked before anything "
         "moves."));
  m_grid = new QSpinBox;
  m_grid->setObjectName(QStringLiteral("wizard_grid"));
  m_grid->setRange(4, 15);
  m_grid->setValue(5);
  m_grid->setToolTip(tr("Grid points per side (4 to 15)"));
  m_pitch = new QDoubleSpinBox;
  m_pitch->setObjectName(QStringLiteral("wizard_pitch"));
  m_pitch->setRange(0.0, 5000.0);
  m_pitch->setDecimals(1);
  m_pitch->setSuffix(QStringLiteral(" um"));
  m_pitch->setToolTip(
      tr("Virtual pattern: the grid's pitch on the stage (0: the grid spans 60 % of "
         "the view). Glass: the glass's feature pitch."));
  m_feature = new QDoubleSpinBox;
  m_feature->setObjectName(QStringLiteral("wizard_feature"));
  m_feature->setRange(0.0, 5000.0);
  m_feature->setDecimals(1);
  m_feature->setSuffix(QStringLiteral(" um"));
  m_feature->setToolTip(tr("Glass: disc diameter or square side (0: half the pitch)"));
  m_layers = new QSpinBox;
  m_layers->setObjectName(QStringLiteral("wizard_layers"));
  m_layers->setRange(1, 3);
  m_layers->setToolTip(
      tr("Virtual pattern: grid layers along the stage's third axis (2 or 3 make "
         "the pattern non-coplanar: the tilt's sign is observed)"));
  m_layerStep = new QDoubleSpinBox;
  m_layerStep->setObjectName(QStringLiteral("wizard_layer_step"));
  m_layerStep->setRange(0.0, 500.0);
  m_layerStep->setValue(20.0);
  m_layerStep->setSuffix(QStringLiteral(" um"));
  m_layerStep->setToolTip(tr("Virtual pattern: the step between layers"));
  m_heldout = new QSpinBox;
  m_heldout->setObjectName(QStringLiteral("wizard_heldout"));
  m_heldout->setRange(0, 50);
  m_heldout->setValue(4);
  m_heldout->setToolTip(
      tr("Virtual pattern: points measured between the grid's points and never "
         "used in the fit (the held-out error)"));
  m_patternProblem = new QLabel;
  m_patternProblem->setObjectName(QStringLiteral("wizard_pattern_problem"));
  m_patternProblem->setWordWrap(true);
  m_patternProblem->setStyleSheet(QStringLiteral("color: #c62828"));
  auto* pl = new QFormLayout(patternPage);
  pl->addRow(tr("Grid"), m_grid);
  pl->addRow(tr("Pitch"), m_pitch);
  pl->addRow(tr("Feature"), m_feature);
  pl->addRow(tr("Layers"), m_layers);
  pl->addRow(tr("Layer step"), m_layerStep);
  pl->addRow(tr("Held-out points"), m_heldout);
  pl->addRow(m_patternProblem);
  setPage(PatternPage, patternPage);
  connect(m_method, &QComboBox::currentIndexChanged, this, [this] { updatePatternFields(); });
  updatePatternFields();

  // 4. Run.
  auto* runPage = new FnPage([this] { return m_run_done && !m_result.is_null(); });
  runPage->setTitle(tr("Run"));
  runPage->setSubTitle(
      tr("The pattern is measured; each point appears as it is collected (and on "
         "the camera's view)."));
  m_progress = new QProgressBar;
  m_progress->setObjectName(QStringLiteral("wizard_progress"));
  m_progress->setRange(0, 1000);
  m_progress->setToolTip(tr("The calibration task's progress"));
  m_runMessage = new QLabel;
  m_runMessage->setObjectName(QStringLiteral("wizard_run_message"));
  m_runMessage->setWordWrap(true);
  m_livePlot = new QCustomPlot;
  m_livePlot->setObjectName(QStringLiteral("wizard_live_plot"));
  m_livePlot->setMinimumSize(360, 260);
  m_livePlot->setToolTip(
      tr("The points collected so far, in image pixels (green: fit, orange: "
         "held out)"));
  m_livePlot->xAxis->setLabel(tr("u (px)"));
  m_livePlot->yAxis->setLabel(tr("v (px)"));
  m_livePlot->yAxis->setRangeReversed(true);
  for (const QColor& c : {QColor(40, 170, 80), QColor(230, 150, 20)}) {
    QCPGraph* g = m_livePlot->addGraph();
    g->setLineStyle(QCPGraph::lsNone);
    g->setScatterStyle(QCPScatterStyle(QCPScatterStyle::ssCircle, c, c, 6));
  }
  auto* rl = new QVBoxLayout(runPage);
  rl->addWidget(m_progress);
  rl->addWidget(m_runMessage);
  rl->addWidget(m_livePlot, 1);
  setPage(RunPage, runPage);

  // 5. Review.
  auto* reviewPage = new FnPage;
  reviewPage->setTitle(tr("Review"));
  reviewPage->setSubTitle(
      tr("Accept saves the calibration to the store and uses it at once; Redo "
         "measures again."));
  reviewPage->setFinalPage(true);
  m_params = new QTableWidget(0, 3);
  m_params->setObjectName(QStringLiteral("wizard_parameters"));
  m_params->setToolTip(
      tr("The model's parameters with one standard deviation (from the fit's "
         "covariance)"));
  m_params->setHorizontalHeaderLabels({tr("value"), tr("+- 1 sigma"), tr("unit")});
  m_params->horizontalHeader()->setSectionResizeMode(QHeaderView::Stretch);
  m_params->setEditTriggers(QAbstractItemView::NoEditTriggers);
  m_errors = new QLabel;
  m_errors->setObjectName(QStringLiteral("wizard_errors"));
  m_errors->setWordWrap(true);
  m_errors->setTextInteractionFlags(Qt::TextSelectableByMouse);
  m_residualPlot = new QCustomPlot;
  m_residualPlot->setObjectName(QStringLiteral("wizard_residual_plot"));
  m_residualPlot->setMinimumSize(360, 260);
  m_residualPlot->setToolTip(
      tr("Residual vectors (observed minus model), magnified, over the image: "
         "green used, orange held out, red outliers"));
  m_residualPlot->xAxis->setLabel(tr("u (px)"));
  m_residualPlot->yAxis->setLabel(tr("v (px)"));
  m_residualPlot->yAxis->setRangeReversed(true);
  auto* vl = new QVBoxLayout(reviewPage);
  auto* top = new QHBoxLayout;
  top->addWidget(m_params, 1);
  top->addWidget(m_residualPlot, 1);
  vl->addLayout(top, 1);
  vl->addWidget(m_errors);
  setPage(ReviewPage, reviewPage);

  connect(this, &QWizard::currentIdChanged, this,
          [this](int id) { button(QWizard::CustomButton1)->setVisible(id == ReviewPage); });
  button(QWizard::CustomButton1)->setVisible(false);
  connect(this, &QWizard::customButtonClicked, this, [this](int which) {
    if (which == QWizard::CustomButton1) {
      while (currentId() != PatternPage && currentId() != -1 && currentId() != CameraPage) {
        back();
      }
    }
  });
  if (m_bridge) {
    connect(m_bridge, &EngineBridge::snapshotUpdated, this, &CalibrationWizard::onSnapshot);
    connect(m_bridge, &EngineBridge::commandRefused, this,
            [this](const QString& why) { m_problem = why; });
  }
  resize(820, 560);
}

bool CalibrationWizard::glass() const {
  const QString m = m_method->currentData().toString();
  return m == QStringLiteral("circles") || m == QStringLiteral("squares");
}

void CalibrationWizard::updateMethodChoices() {
  const QString keep = m_method->currentData().toString();
  m_method->clear();
  m_method->addItem(tr("Virtual pattern: probe"), QStringLiteral("probe"));
  m_method->addItem(tr("Virtual pattern: gripper"), QStringLiteral("gripper"));
  m_method->addItem(tr("Virtual pattern: sample stage (a sphere on it)"), QStringLiteral("sample"));
  m_method->addItem(tr("Glass grid: circles"), QStringLiteral("circles"));
  m_method->addItem(tr("Glass grid: squares"), QStringLiteral("squares"));
  const int i = m_method->findData(keep);
  m_method->setCurrentIndex(i >= 0 ? i : 0);
}

void CalibrationWizard::updatePatternFields() {
  if (!m_grid) {
    return;
  }
  const bool g = glass();
  m_grid->setEnabled(!g);
  m_layers->setEnabled(!g);
  m_layerStep->setEnabled(!g);
  m_heldout->setEnabled(!g);
  m_feature->setEnabled(g);
  if (g && m_pitch->value() == 0.0) {
    m_pitch->setValue(100.0);
  }
}

nlohmann::json CalibrationWizard::taskRequest() const {
  const std::string camera = m_camera->currentText().toStdString();
  const std::string method = m_method->currentData().toString().toStdString();
  if (glass()) {
    nlohmann::json p = {
        {"camera", camera}, {"kind", method}, {"pitch_um", m_pitch->value()}, {"save", false}};
    if (m_feature->value() > 0.0) {
      p["feature_um"] = m_feature->value();
    }
    return {{"task", "calibrate-glass"}, {"params", p}};
  }
  return {{"task", "calibrate"},
          {"params",
           {{"camera", camera},
            {"tool", method},
            {"grid", m_grid->value()},
            {"pitch_um", m_pitch->value()},
            {"layers", m_layers->value()},
            {"layer_step_um", m_layerStep->value()},
            {"heldout", m_heldout->value()},
            {"save", false}}}};
}

bool CalibrationWizard::validateCurrentPage() {
  if (currentId() == PatternPage && m_bridge) {
    // The factory checks the whole choice (a combination that cannot work, a bad value) now.
    const nlohmann::json req = taskRequest();
    auto made = m_bridge->tasks().make(req["task"].get<std::string>(), req["params"]);
    if (!made) {
      m_problem = QString::fromStdString(made.error().message());
      m_patternProblem->setText(m_problem);
      return false;
    }
    m_patternProblem->clear();
    m_problem.clear();
  }
  if (currentId() == ReviewPage) {
    if (!m_bridge || m_result.is_null()) {
      return false;
    }
    m_problem.clear();
    m_accept_id = m_bridge->startTask("accept-calibration", {{"result", m_result}});
    if (m_accept_id == 0) {
      m_errors->setText(tr("Not accepted: %1").arg(m_problem));
      return false;
    }
    emit acceptStarted(m_accept_id);
  }
  return QWizard::validateCurrentPage();
}

void CalibrationWizard::initializePage(int id) {
  if (id == RunPage) {
    startRun();
  } else if (id == ReviewPage) {
    showReview();
  }
  QWizard::initializePage(id);
}

void CalibrationWizard::cleanupPage(int id) {
  if (id == RunPage && m_run_id != 0 && !m_run_done && m_bridge) {
    m_bridge->cancelTask();  // back while it runs: stop it
  }
  if (id == RunPage) {
    m_run_id = 0;
    m_run_done = false;
    m_result = nullptr;
  }
  QWizard::cleanupPage(id);
}

void CalibrationWizard::done(int result) {
  if (result != QDialog::Accepted && m_run_id != 0 && !m_run_done && m_bridge) {
    m_bridge->cancelTask();
  }
  QWizard::done(result);
}

void CalibrationWizard::startRun() {
  m_run_done = false;
  m_result = nullptr;
  m_problem.clear();
  m_progress->setValue(0);
  for (int g = 0; g < m_livePlot->graphCount(); ++g) {
    m_livePlot->graph(g)->data()->clear();
  }
  m_livePlot->replot();
  const nlohmann::json req = taskRequest();
  m_run_id = m_bridge ? m_bridge->startTask(req["task"].get<std::string>(), req["params"]) : 0;
  m_runMessage->setStyleSheet(QString());
  if (m_run_id == 0) {
    m_runMessage->setStyleSheet(QStringLiteral("color: #c62828"));
    m_runMessage->setText(tr("Not started: %1").arg(m_problem));
  } else {
    m_runMessage->setText(
        tr("Started (%1)").arg(QString::fromStdString(req["task"].get<std::string>())));
  }
  static_cast<FnPage*>(page(RunPage))->refresh();
}

void CalibrationWizard::onSnapshot(SnapshotPtr s) {
  if (!s || m_run_id == 0 || currentId() != RunPage || s->task.id != m_run_id || m_run_done) {
    return;
  }
  m_progress->setValue(static_cast<int>(std::lround(1000.0 * s->task.progress)));
  m_runMessage->setText(QString::fromStdString(s->task.message));
  // The points collected so far: the task's overlays on this camera.
  const std::string camera = m_camera->currentText().toStdString();
  QVector<double> u[2], v[2];
  for (const Overlay& o : s->overlays) {
    if (o.camera != camera || o.points.empty()) {
      continue;
    }
    const int g = o.label == "pattern" ? 0 : o.label == "heldout" ? 1 : -1;
    if (g >= 0) {
      u[g] << o.points[0].u_px;
      v[g] << o.points[0].v_px;
    }
  }
  auto view = s->cameras.find(camera);
  if (view != s->cameras.end() && view->second.frame) {
    m_livePlot->xAxis->setRange(0, view->second.frame->image.cols - 1);
    m_livePlot->yAxis->setRange(0, view->second.frame->image.rows - 1);
  }
  for (int g = 0; g < 2; ++g) {
    m_livePlot->graph(g)->setData(u[g], v[g]);
  }
  m_livePlot->replot(QCustomPlot::rpQueuedReplot);
  if (s->task.phase == TaskPhase::Running) {
    return;
  }
  m_run_done = true;
  if (s->task.phase == TaskPhase::Succeeded && s->task.result.contains("calibration")) {
    m_result = s->task.result;
    m_progress->setValue(1000);
    m_runMessage->setText(QString::fromStdString(s->task.message) + tr(" (review it: Next)"));
    emit resultReady();
  } else {
    m_problem = QString::fromStdString(s->task.message);
    m_runMessage->setStyleSheet(QStringLiteral("color: #c62828"));
    m_runMessage->setText(
        tr("Failed, nothing stored: %1 (Back to change the pattern)").arg(m_problem));
  }
  static_cast<FnPage*>(page(RunPage))->refresh();
}

void CalibrationWizard::showReview() {
  if (m_result.is_null()) {
    return;
  }
  const nlohmann::json& cal = m_result["calibration"];
  const nlohmann::json& model = cal["model"];
  const nlohmann::json unc = cal.contains("uncertainty") && cal["uncertainty"].is_object()
                                 ? cal["uncertainty"]
                                 : nlohmann::json::object();
  struct Row {
    const char* key;
    QString name, unit;
    double scale;
    int decimals;
  };
  const Row rows[] = {
      {"M", tr("M (magnification)"), QString(), 1.0, 5},
      {"kappa1_per_um2", tr("kappa1 (radial distortion)"), tr("1e-10 /um^2"), 1e10, 4},
      {"alpha_deg", tr("alpha (about the optical axis)"), tr("deg"), 1.0, 4},
      {"beta_deg", tr("beta (tilt)"), tr("deg"), 1.0, 4},
      {"gamma_deg", tr("gamma (tilt)"), tr("deg"), 1.0, 4},
      {"tx_um", tr("t_x"), tr("um"), 1.0, 3},
      {"ty_um", tr("t_y"), tr("um"), 1.0, 3}};
  m_params->setRowCount(static_cast<int>(std::size(rows)));
  QStringList names;
  int r = 0;
  for (const Row& row : rows) {
    names << row.name;
    m_params->setItem(r, 0,
                      new QTableWidgetItem(number(jnum(model, row.key) * row.scale, row.decimals)));
    const bool known = unc.contains(row.key) && unc[row.key].is_number();
    m_params->setItem(r, 1,
                      new QTableWidgetItem(
                          known ? number(unc[row.key].get<double>() * row.scale, row.decimals + 1)
                                : tr("not observed")));
    m_params->setItem(r, 2, new QTableWidgetItem(row.unit));
    ++r;
  }
  m_params->setVerticalHeaderLabels(names);

  // The residual vectors over the image, magnified so that the largest is a tenth of the width.
  m_residualPlot->clearItems();
  m_residualPlot->clearGraphs();
  const QColor colours[] = {QColor(40, 170, 80), QColor(230, 150, 20), QColor(200, 40, 40)};
  QVector<double> pu[3], pv[3];
  double largest = 0.0, umax = 1.0, vmax = 1.0;
  const nlohmann::json corr = m_result.value("correspondences", nlohmann::json::array());
  for (const auto& c : corr) {
    const double du = c["image_px"][0].get<double>() - c["predicted_px"][0].get<double>();
    const double dv = c["image_px"][1].get<double>() - c["predicted_px"][1].get<double>();
    largest = std::max(largest, std::hypot(du, dv));
    umax = std::max(umax, c["image_px"][0].get<double>());
    vmax = std::max(vmax, c["image_px"][1].get<double>());
  }
  const double gain =
      largest > 0.0 ? std::pow(10.0, std::floor(std::log10(0.1 * umax / largest))) : 1.0;
  for (const auto& c : corr) {
    const std::string role = c.value("role", "used");
    const int k = role == "used" ? 0 : role == "heldout" ? 1 : 2;
    const double u0 = c["image_px"][0].get<double>(), v0 = c["image_px"][1].get<double>();
    const double du = u0 - c["predicted_px"][0].get<double>();
    const double dv = v0 - c["predicted_px"][1].get<double>();
    pu[k] << u0;
    pv[k] << v0;
    auto* line = new QCPItemLine(m_residualPlot);
    line->start->setCoords(u0, v0);
    line->end->setCoords(u0 + gain * du, v0 + gain * dv);
    line->setHead(QCPLineEnding::esSpikeArrow);
    line->setPen(QPen(colours[k], 1.2));
  }
  for (int k = 0; k < 3; ++k) {
    QCPGraph* g = m_residualPlot->addGraph();
    g->setLineStyle(QCPGraph::lsNone);
    g->setScatterStyle(QCPScatterStyle(QCPScatterStyle::ssDisc, colours[k], colours[k], 4));
    g->setData(pu[k], pv[k]);
  }
  m_residualPlot->xAxis->setRange(-0.05 * umax, 1.1 * umax);
  m_residualPlot->yAxis->setRange(-0.05 * vmax, 1.1 * vmax);
  m_residualPlot->xAxis->setLabel(tr("u (px); residuals x %1").arg(gain));
  m_residualPlot->replot();

  const nlohmann::json rep = cal.value("reprojection", nlohmann::json::object());
  const int points = m_result.value("points", 0), dropped = m_result.value("dropped", 0);
  const int held = m_result.value("heldout_points", 0);
  QString text = tr("Reprojection: %1 px mean, %2 px max over %3 points used.")
                     .arg(number(jnum(rep, "mean_px"), 3), number(jnum(rep, "max_px"), 3))
                     .arg(points - dropped);
  if (m_result.contains("heldout_rms_px") && m_result["heldout_rms_px"].is_number()) {
    text += tr(" Held out (never in the fit): %1 px rms, %2 px max over %3 points.")
                .arg(number(m_result["heldout_rms_px"].get<double>(), 3),
                     number(jnum(m_result, "heldout_max_px"), 3))
                .arg(held);
  } else {
    text += tr(" No held-out points.");
  }
  text += tr(" Outliers dropped: %1 (%2).")
              .arg(dropped)
              .arg(QString::fromStdString(m_result.value("outlier_rule", "")));
  if (cal.value("coplanar", false)) {
    text += tr(" One plane: the tilt's sign is not observed (use 2 or 3 layers).");
  }
  m_errors->setText(text);
}

}  // namespace umanip
