// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/Snap.h"

#include <cmath>
#include <tiffio.h>

#include <QCoreApplication>
#include <QDateTime>
#include <QDir>
#include <QFile>

namespace umanip {

std::optional<double> pixelSizeUm(const Snapshot& s, const std::string& camera, QString* source) {
  const ImageJacobian* j = nullptr;
  std::string stage;
  if (auto it = s.jacobians.find({camera, "probe"}); it != s.jacobians.end()) {
    j = &it->second;
    stage = "probe";
  } else {
    for (const auto& [key, jac] : s.jacobians) {
      if (key.first == camera) {
        j = &jac;
        stage = key.second;
        break;
      }
    }
  }
  if (!j || j->cols() < 2) {
    return std::nullopt;
  }
  const double det = (*j)(0, 0) * (*j)(1, 1) - (*j)(0, 1) * (*j)(1, 0);
  if (!std::isfinite(det) || det == 0.0) {
    return std::nullopt;
  }
  if (source) {
    *source = QStringLiteral("image Jacobian %1/%2")
                  .arg(QString::fromStdString(camera), QString::fromStdString(stage));
  }
  return 1.0 / std::sqrt(std::abs(det));
}

std::optional<SnapInfo> snapInfo(const Snapshot& s, const std::string& camera) {
  auto cam = s.cameras.find(camera);
  if (cam == s.cameras.end() || !cam->second.frame) {
    return std::nullopt;
  }
  const Frame& f = *cam->second.frame;
  SnapInfo info;
  info.camera = QString::fromStdString(camera);
  info.t_s = toSeconds(f.timestamp);
  info.sequence = f.sequence;
  info.exposure_us = f.exposure_us;
  info.gain_db = f.gain_db;
  if (s.optics) {
    info.zoom = s.optics->zoom;
  }
  info.um_per_px = pixelSizeUm(s, camera, &info.pixel_size_source);
  for (const auto& [label, sv] : s.stages) {
    info.stages_um.emplace_back(label, sv.position_um);
  }
  info.utc = QDateTime::currentDateTimeUtc().toString(Qt::ISODateWithMs);
  return info;
}

namespace {
QString num(double v) {
  return QString::number(v, 'g', 10);  // locale-free
}
}  // namespace

QString imageJDescription(const SnapInfo& info) {
  QStringList l;
  l << QStringLiteral("ImageJ=1.54f") << QStringLiteral("images=1");
  if (info.um_per_px) {
    l << QStringLiteral("unit=micron");
  }
  l << QStringLiteral("micromanip.camera=%1").arg(info.camera)
    << QStringLiteral("micromanip.t_s=%1").arg(num(info.t_s))
    << QStringLiteral("micromanip.sequence=%1").arg(info.sequence)
    << QStringLiteral("micromanip.exposure_us=%1").arg(num(info.exposure_us))
    << QStringLiteral("micromanip.gain_db=%1").arg(num(info.gain_db));
  if (info.zoom) {
    l << QStringLiteral("micromanip.zoom=%1").arg(num(*info.zoom));
  }
  if (info.um_per_px) {
    l << QStringLiteral("micromanip.pixel_size_um=%1").arg(num(*info.um_per_px))
      << QStringLiteral("micromanip.pixel_size_source=%1").arg(info.pixel_size_source);
  }
  for (const auto& [label, pos] : info.stages_um) {
    QStringList v;
    for (double x : pos) {
      v << num(x);
    }
    l << QStringLiteral("micromanip.stage.%1_um=%2")
             .arg(QString::fromStdString(label), v.join(QLatin1Char(',')));
  }
  l << QStringLiteral("micromanip.utc=%1").arg(info.utc);
  return l.join(QLatin1Char('\n')) + QLatin1Char('\n');
}

QString writeSnapTiff(const QString& path, const Frame& frame, const SnapInfo& info) {
  const cv::Mat& m = frame.image;
  if (m.empty() || m.channels() != 1 || (m.depth() != CV_8U && m.depth() != CV_16U)) {
    return QStringLiteral("%1: the frame is not Mono8 or Mono16").arg(path);
  }
  TIFF* t = TIFFOpen(QFile::encodeName(path).constData(), "w");
  if (!t) {
    return QStringLiteral("cannot create %1").arg(path);
  }
  const QByteArray desc = imageJDescription(info).toUtf8();
  const QByteArray software =
      QStringLiteral("MicroManip %1").arg(QCoreApplication::applicationVersion()).toUtf8();
  const QByteArray date =
      QDateTime::currentDateTimeUtc().toString(QStringLiteral("yyyy:MM:dd HH:mm:ss")).toUtf8();
  const int bits = m.depth() == CV_16U ? 16 : 8;
  bool ok = TIFFSetField(t, TIFFTAG_IMAGEWIDTH, static_cast<uint32_t>(m.cols)) &&
            TIFFSetField(t, TIFFTAG_IMAGELENGTH, static_cast<uint32_t>(m.rows)) &&
            TIFFSetField(t, TIFFTAG_BITSPERSAMPLE, static_cast<uint16_t>(bits)) &&
            TIFFSetField(t, TIFFTAG_SAMPLESPERPIXEL, static_cast<uint16_t>(1)) &&
            TIFFSetField(t, TIFFTAG_SAMPLEFORMAT, static_cast<uint16_t>(SAMPLEFORMAT_UINT)) &&
            TIFFSetField(t, TIFFTAG_PHOTOMETRIC, static_cast<uint16_t>(PHOTOMETRIC_MINISBLACK)) &&
            TIFFSetField(t, TIFFTAG_PLANARCONFIG, static_cast<uint16_t>(PLANARCONFIG_CONTIG)) &&
            TIFFSetField(t, TIFFTAG_COMPRESSION, static_cast<uint16_t>(COMPRESSION_NONE)) &&
            TIFFSetField(t, TIFFTAG_ROWSPERSTRIP, static_cast<uint32_t>(m.rows)) &&
            TIFFSetField(t, TIFFTAG_IMAGEDESCRIPTION, desc.constData()) &&
            TIFFSetField(t, TIFFTAG_SOFTWARE, software.constData()) &&
            TIFFSetField(t, TIFFTAG_DATETIME, date.constData());
  if (ok && info.um_per_px) {
    // ImageJ's convention: resolution in pixels per unit, the unit in the description.
    const float ppu = static_cast<float>(1.0 / *info.um_per_px);
    ok = TIFFSetField(t, TIFFTAG_XRESOLUTION, ppu) && TIFFSetField(t, TIFFTAG_YRESOLUTION, ppu) &&
         TIFFSetField(t, TIFFTAG_RESOLUTIONUNIT, static_cast<uint16_t>(RESUNIT_NONE));
  }
  for (int r = 0; ok && r < m.rows; ++r) {
    ok = TIFFWriteScanline(t, const_cast<uchar*>(m.ptr(r)), static_cast<uint32_t>(r), 0) == 1;
  }
  TIFFClose(t);  // flushes the directory; a failed write leaves an incomplete file: remove it
  if (!ok) {
    QFile::remove(path);
    return QStringLiteral("cannot write %1").arg(path);
  }
  return {};
}

QStringList snapCameras(const Snapshot& s, const QStringList& cameras, const QString& dir,
                        QStringList* errors) {
  QStringList written;
  if (!QDir().mkpath(dir)) {
    if (errors) {
      *errors << QStringLiteral("cannot create %1").arg(dir);
    }
    return written;
  }
  for (const QString& c : cameras) {
    auto info = snapInfo(s, c.toStdString());
    if (!info) {
      if (errors) {
        *errors << QStringLiteral("no frame from camera '%1'").arg(c);
      }
      continue;
    }
    const QString path = QDir(dir).filePath(
        QStringLiteral("%1-%2s-%3.tif").arg(c).arg(info->t_s, 0, 'f', 3).arg(info->sequence));
    const QString err = writeSnapTiff(path, *s.cameras.at(c.toStdString()).frame, *info);
    if (err.isEmpty()) {
      written << path;
    } else if (errors) {
      *errors << err;
    }
  }
  return written;
}

}  // namespace umanip
