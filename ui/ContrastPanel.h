// SPDX-License-Identifier: GPL-3.0-or-later
// Display contrast of the camera views: per camera, auto (the levels at two percentiles of each
// frame's histogram) or manual (black and white levels typed or dragged), with a small histogram of
// the selected camera's frame and its levels. render() is what a view paints: the frame mapped to
// 8 bits by those levels (ImageConvert's toDisplayImage), so a 12-bit camera's Mono16 frames fill
// the grey range. The recorded data are never touched: only the screen image.
#pragma once

#include <map>

#include <QImage>
#include <QMap>
#include <QString>
#include <QStringList>
#include <QWidget>

#include "ui/ImageConvert.h"

class QCheckBox;
class QComboBox;
class QDoubleSpinBox;

namespace umanip {

/// A histogram with the display levels drawn over it. GUI thread only.
class HistogramWidget : public QWidget {
  Q_OBJECT
 public:
  explicit HistogramWidget(QWidget* parent = nullptr);
  void setHistogram(std::vector<double> bins, int full_scale, DisplayLevels levels);
  QSize sizeHint() const override { return {260, 70}; }

 protected:
  void paintEvent(QPaintEvent* event) override;

 private:
  std::vector<double> m_bins;
  int m_full = 255;
  DisplayLevels m_levels;
};

/// GUI thread only.
class ContrastPanel : public QWidget {
  Q_OBJECT
 public:
  struct Settings {
    bool automatic = true;
    double low_pct = 0.1;
    double high_pct = 99.9;
    DisplayLevels manual{0.0, 255.0};
  };

  ContrastPanel(const QStringList& cameras, QWidget* parent = nullptr);

  /// The screen image of camera's frame by its settings (the last one again for the same frame and
  /// settings).
  QImage render(const QString& camera, const FramePtr& frame);
  /// The levels the last render of camera used.
  DisplayLevels levels(const QString& camera) const;
  Settings settings(const QString& camera) const { return m_settings.value(camera); }
  void setSettings(const QString& camera, const Settings& s);
  void selectCamera(const QString& camera);

 private:
  void showSelected();
  void fromControls();

  struct Cache {
    FramePtr frame;
    QImage image;
    DisplayLevels levels;
    PixelHistogram histogram;
  };
  QMap<QString, Settings> m_settings;
  std::map<QString, Cache> m_cache;
  QComboBox* m_camera = nullptr;
  QCheckBox* m_auto = nullptr;
  QDoubleSpinBox* m_low = nullptr;
  QDoubleSpinBox* m_high = nullptr;
  QDoubleSpinBox* m_black = nullptr;
  QDoubleSpinBox* m_white = nullptr;
  HistogramWidget* m_hist = nullptr;
  bool m_fromCode = false;
};

}  // namespace umanip
