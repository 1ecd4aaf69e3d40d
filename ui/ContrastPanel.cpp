// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/ContrastPanel.h"

#include <algorithm>
#include <cmath>

#include <QCheckBox>
#include <QComboBox>
#include <QDoubleSpinBox>
#include <QFormLayout>
#include <QHBoxLayout>
#include <QPainter>
#include <QVBoxLayout>

namespace umanip {

HistogramWidget::HistogramWidget(QWidget* parent) : QWidget(parent) {
  setMinimumHeight(60);
  setSizePolicy(QSizePolicy::Expanding, QSizePolicy::Fixed);
}

void HistogramWidget::setHistogram(std::vector<double> bins, int full_scale, DisplayLevels levels) {
  m_bins = std::move(bins);
  m_full = std::max(1, full_scale);
  m_levels = levels;
  update();
}

void HistogramWidget::paintEvent(QPaintEvent* /*event*/) {
  QPainter p(this);
  p.fillRect(rect(), QColor(24, 24, 28));
  if (m_bins.empty()) {
    return;
  }
  // Counts on a log scale: a backlit image is mostly one grey, and its tails matter.
  double top = 0.0;
  for (double b : m_bins) {
    top = std::max(top, std::log1p(b));
  }
  const double w = static_cast<double>(width()) / static_cast<double>(m_bins.size());
  p.setPen(Qt::NoPen);
  p.setBrush(QColor(180, 180, 190));
  for (std::size_t i = 0; i < m_bins.size(); ++i) {
    const double h = top > 0 ? std::log1p(m_bins[i]) / top * (height() - 4) : 0.0;
    p.drawRect(QRectF(i * w, height() - h, std::max(w, 1.0), h));
  }
  auto x = [&](double v) { return v / (m_full + 1.0) * width(); };
  p.setPen(QPen(QColor(90, 160, 255), 1.5));
  p.drawLine(QPointF(x(m_levels.black), 0), QPointF(x(m_levels.black), height()));
  p.setPen(QPen(QColor(255, 200, 60), 1.5));
  p.drawLine(QPointF(x(m_levels.white), 0), QPointF(x(m_levels.white), height()));
  p.setPen(QColor(200, 200, 200));
  p.drawText(rect().adjusted(4, 2, -4, -2), Qt::AlignRight | Qt::AlignTop,
             QStringLiteral("0-%1").arg(m_full));
}

ContrastPanel::ContrastPanel(const QStringList& cameras, QWidget* parent) : QWidget(parent) {
  auto* lay = new QVBoxLayout(this);
  auto* top = new QHBoxLayout;
  m_camera = new QComboBox(this);
  m_camera->setObjectName(QStringLiteral("contrast_camera"));
  m_camera->addItems(cameras);
  m_camera->setToolTip(tr("The view whose display contrast the controls below set"));
  m_auto = new QCheckBox(tr("Auto"), this);
  m_auto->setObjectName(QStringLiteral("contrast_auto"));
  m_auto->setChecked(true);
  m_auto->setToolTip(
      tr("Black and white at two percentiles of every frame's histogram; off: the levels below"));
  top->addWidget(m_camera, 1);
  top->addWidget(m_auto);
  lay->addLayout(top);
  m_hist = new HistogramWidget(this);
  m_hist->setObjectName(QStringLiteral("contrast_histogram"));
  m_hist->setToolTip(tr("Histogram of the view's frame (log counts); blue: black, orange: white"));
  lay->addWidget(m_hist);
  auto* form = new QFormLayout;
  auto box = [this](const QString& name, double lo, double hi, int decimals, const QString& tip) {
    auto* b = new QDoubleSpinBox(this);
    b->setObjectName(name);
    b->setRange(lo, hi);
    b->setDecimals(decimals);
    b->setKeyboardTracking(false);
    b->setToolTip(tip);
    return b;
  };
  m_low = box(QStringLiteral("contrast_low_pct"), 0.0, 100.0, 2,
              tr("Auto: the percentile of the frame's pixels shown black"));
  m_high = box(QStringLiteral("contrast_high_pct"), 0.0, 100.0, 2,
               tr("Auto: the percentile of the frame's pixels shown white"));
  m_black = box(QStringLiteral("contrast_black"), 0.0, 65535.0, 0,
                tr("The grey level shown black (editing it turns Auto off)"));
  m_white = box(QStringLiteral("contrast_white"), 1.0, 65535.0, 0,
                tr("The grey level shown white (editing it turns Auto off)"));
  auto* pct = new QHBoxLayout;
  pct->addWidget(m_low);
  pct->addWidget(m_high);
  auto* lv = new QHBoxLayout;
  lv->addWidget(m_black);
  lv->addWidget(m_white);
  form->addRow(tr("auto %"), pct);
  form->addRow(tr("levels"), lv);
  lay->addLayout(form);
  lay->addStretch(1);
  for (const QString& c : cameras) {
    m_settings[c] = Settings{};
  }
  connect(m_camera, &QComboBox::currentTextChanged, this, [this] { showSelected(); });
  connect(m_auto, &QCheckBox::toggled, this, [this] { fromControls(); });
  for (QDoubleSpinBox* b : {m_low, m_high}) {
    connect(b, &QDoubleSpinBox::valueChanged, this, [this] { fromControls(); });
  }
  for (QDoubleSpinBox* b : {m_black, m_white}) {
    connect(b, &QDoubleSpinBox::valueChanged, this, [this] {
      if (m_fromCode) {
        return;
      }
      m_fromCode = true;
      m_auto->setChecked(false);  // typing a level is a manual setting
      m_fromCode = false;
      fromControls();
    });
  }
  showSelected();
}

void ContrastPanel::selectCamera(const QString& camera) {
  m_camera->setCurrentText(camera);
}

void ContrastPanel::setSettings(const QString& camera, const Settings& s) {
  m_settings[camera] = s;
  m_cache.erase(camera);
  if (camera == m_camera->currentText()) {
    showSelected();
  }
}

DisplayLevels ContrastPanel::levels(const QString& camera) const {
  auto it = m_cache.find(camera);
  return it == m_cache.end() ? m_settings.value(camera).manual : it->second.levels;
}

void ContrastPanel::fromControls() {
  if (m_fromCode) {
    return;
  }
  const QString cam = m_camera->currentText();
  Settings& s = m_settings[cam];
  s.automatic = m_auto->isChecked();
  s.low_pct = m_low->value();
  s.high_pct = m_high->value();
  if (!s.automatic) {
    s.manual = {m_black->value(), std::max(m_white->value(), m_black->value() + 1.0)};
  }
  m_low->setEnabled(s.automatic);
  m_high->setEnabled(s.automatic);
  auto it = m_cache.find(cam);
  if (it != m_cache.end()) {
    it->second.image = QImage();  // re-render the same frame with the new settings
  }
}

void ContrastPanel::showSelected() {
  const QString cam = m_camera->currentText();
  const Settings s = m_settings.value(cam);
  m_fromCode = true;
  m_auto->setChecked(s.automatic);
  m_low->setValue(s.low_pct);
  m_high->setValue(s.high_pct);
  const DisplayLevels l = levels(cam);
  m_black->setValue(l.black);
  m_white->setValue(l.white);
  m_low->setEnabled(s.automatic);
  m_high->setEnabled(s.automatic);
  m_fromCode = false;
  auto it = m_cache.find(cam);
  if (it != m_cache.end()) {
    m_hist->setHistogram(displayBins(it->second.histogram, 128), it->second.histogram.fullScale(),
                         it->second.levels);
  }
}

QImage ContrastPanel::render(const QString& camera, const FramePtr& frame) {
  if (!frame) {
    return {};
  }
  Cache& c = m_cache[camera];
  if (c.frame == frame && !c.image.isNull()) {
    return c.image;
  }
  const Settings s = m_settings.value(camera);
  // Every second pixel in both directions: the percentiles of a 1024 x 768 frame to well under a
  // grey level, at a quarter of the cost.
  c.histogram = pixelHistogram(frame->image, 2);
  c.levels = s.automatic ? percentileLevels(c.histogram, s.low_pct, s.high_pct) : s.manual;
  c.frame = frame;
  c.image = toDisplayImage(frame, c.levels);
  if (camera == m_camera->currentText()) {
    m_hist->setHistogram(displayBins(c.histogram, 128), c.histogram.fullScale(), c.levels);
    if (s.automatic && !m_black->hasFocus() && !m_white->hasFocus()) {
      m_fromCode = true;
      m_black->setValue(c.levels.black);
      m_white->setValue(c.levels.white);
      m_fromCode = false;
    }
  }
  return c.image;
}

}  // namespace umanip
