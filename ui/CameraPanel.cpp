// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/CameraPanel.h"

#include <cmath>

#include <QDoubleSpinBox>
#include <QGridLayout>
#include <QGroupBox>
#include <QLabel>
#include <QVBoxLayout>

namespace umanip {

namespace {

QDoubleSpinBox* makeBox(QWidget* parent, const QString& name, const QString& suffix, int decimals,
                        const QString& tip) {
  auto* b = new QDoubleSpinBox(parent);
  b->setObjectName(name);
  b->setSuffix(suffix);
  b->setDecimals(decimals);
  b->setRange(0.0, 1e9);
  b->setKeyboardTracking(false);  // one command when the value is entered, not per digit
  b->setEnabled(false);           // until the snapshot says what the device accepts
  b->setToolTip(tip);
  return b;
}

}  // namespace

CameraPanel::CameraPanel(const QStringList& cameras, EngineBridge* bridge, QWidget* parent)
    : QWidget(parent), m_bridge(bridge) {
  auto* lay = new QVBoxLayout(this);
  auto* camBox = new QGroupBox(tr("Cameras"), this);
  auto* grid = new QGridLayout(camBox);
  grid->addWidget(new QLabel(tr("exposure"), camBox), 0, 1);
  grid->addWidget(new QLabel(tr("gain"), camBox), 0, 2);
  grid->addWidget(new QLabel(tr("frame rate"), camBox), 0, 3);
  int r = 1;
  for (const QString& cam : cameras) {
    Row row;
    auto* name = new QLabel(cam, camBox);
    name->setToolTip(tr("Camera '%1'").arg(cam));
    grid->addWidget(name, r, 0);
    row.exposure = makeBox(camBox, QStringLiteral("exposure_%1").arg(cam), tr(" us"), 0,
                           tr("Exposure time of camera '%1' in us (at most its frame period): "
                              "the image's brightness and its shot noise follow it")
                               .arg(cam));
    row.exposure->setSingleStep(500.0);
    row.gain = makeBox(camBox, QStringLiteral("gain_%1").arg(cam), tr(" dB"), 1,
                       tr("Analog gain of camera '%1' in dB: brighter, with the noise amplified "
                          "too (6 dB doubles both)")
                           .arg(cam));
    row.gain->setSingleStep(1.0);
    row.rate = makeBox(camBox, QStringLiteral("fps_%1").arg(cam), tr(" Hz"), 1,
                       tr("Frame rate of camera '%1'. The fine camera's sets the engine's tick: "
                          "it can be changed only while no task runs")
                           .arg(cam));
    row.rate->setSingleStep(1.0);
    grid->addWidget(row.exposure, r, 1);
    grid->addWidget(row.gain, r, 2);
    grid->addWidget(row.rate, r, 3);
    m_rows[cam] = row;
    connect(row.exposure, &QDoubleSpinBox::valueChanged, this, [this, cam](double v) {
      if (!m_fromCode && m_bridge) {
        m_bridge->setCameraExposure(cam, v);
      }
    });
    connect(row.gain, &QDoubleSpinBox::valueChanged, this, [this, cam](double v) {
      if (!m_fromCode && m_bridge) {
        m_bridge->setCameraGain(cam, v);
      }
    });
    connect(row.rate, &QDoubleSpinBox::valueChanged, this, [this, cam](double v) {
      if (!m_fromCode && m_bridge) {
        m_bridge->setCameraFrameRate(cam, v);
      }
    });
    ++r;
  }
  lay->addWidget(camBox);

  auto* lightBox = new QGroupBox(tr("Backlight"), this);
  auto* ll = new QGridLayout(lightBox);
  ll->addWidget(new QLabel(tr("intensity"), lightBox), 0, 0);
  m_light = makeBox(lightBox, QStringLiteral("light"), tr(" %"), 0,
                    tr("Backlight intensity, 0 (off) to 100 % (full): every top view's brightness "
                       "follows it"));
  m_light->setSingleStep(5.0);
  ll->addWidget(m_light, 0, 1);
  lay->addWidget(lightBox);
  lay->addStretch(1);
  connect(m_light, &QDoubleSpinBox::valueChanged, this, [this](double v) {
    if (!m_fromCode && m_bridge) {
      m_bridge->setLight(v / 100.0);
    }
  });
}

QDoubleSpinBox* CameraPanel::exposureBox(const QString& camera) const {
  auto it = m_rows.find(camera);
  return it == m_rows.end() ? nullptr : it->second.exposure;
}

QDoubleSpinBox* CameraPanel::gainBox(const QString& camera) const {
  auto it = m_rows.find(camera);
  return it == m_rows.end() ? nullptr : it->second.gain;
}

QDoubleSpinBox* CameraPanel::frameRateBox(const QString& camera) const {
  auto it = m_rows.find(camera);
  return it == m_rows.end() ? nullptr : it->second.rate;
}

void CameraPanel::show(QDoubleSpinBox* box, double value, double min, double max) {
  if (box->hasFocus() || !std::isfinite(value) || !(max >= min)) {
    return;  // the operator is typing: the device's value waits
  }
  m_fromCode = true;
  box->setEnabled(true);
  const double resolution = std::pow(10.0, -box->decimals());
  if (std::abs(box->minimum() - min) > resolution || std::abs(box->maximum() - max) > resolution) {
    box->setRange(min, max);
  }
  if (std::abs(box->value() - value) > 0.5 * resolution) {
    box->setValue(value);
  }
  m_fromCode = false;
}

void CameraPanel::showSnapshot(umanip::SnapshotPtr snapshot) {
  if (!snapshot) {
    return;
  }
  for (auto& [cam, row] : m_rows) {
    auto it = snapshot->cameras.find(cam.toStdString());
    if (it == snapshot->cameras.end()) {
      row.exposure->setEnabled(false);
      row.gain->setEnabled(false);
      row.rate->setEnabled(false);
      continue;
    }
    const CameraView& v = it->second;
    show(row.exposure, v.exposure_us, v.exposure_range_us.min, v.exposure_range_us.max);
    show(row.gain, v.gain_db, v.gain_range_db.min, v.gain_range_db.max);
    show(row.rate, v.frame_rate_hz, v.frame_rate_range_hz.min, v.frame_rate_range_hz.max);
  }
  if (snapshot->light) {
    show(m_light, snapshot->light->intensity * 100.0, 0.0, 100.0);
  } else {
    m_light->setEnabled(false);
  }
}

}  // namespace umanip
