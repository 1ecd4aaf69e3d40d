// SPDX-License-Identifier: GPL-3.0-or-later
#include "ui/VideoRecorder.h"

#include <cmath>

#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <QDateTime>
#include <QDir>

namespace umanip {

std::unique_ptr<VideoFile> VideoFile::open(const QString& path, int width, int height, double fps,
                                           QString* error) {
  auto fail = [&](const QString& why) -> std::unique_ptr<VideoFile> {
    if (error) {
      *error = why;
    }
    return nullptr;
  };
  if (width <= 0 || height <= 0 || !(fps > 0.0) || !std::isfinite(fps)) {
    return fail(QObject::tr("video: no frame size or frame rate yet"));
  }
  std::unique_ptr<VideoFile> f(new VideoFile);
  f->m_path = path;
  f->m_width = width;
  f->m_height = height;
  f->m_writer = std::make_unique<cv::VideoWriter>();
  // OpenCV's own Motion-JPEG encoder: present in every OpenCV build. Its one-channel path writes
  // frames its own reader misdecodes (OpenCV 4.6), so grey frames go in as three equal channels.
  const bool ok =
      f->m_writer->open(path.toStdString(), cv::CAP_OPENCV_MJPEG,
                        cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), fps, cv::Size(width, height),
                        /*isColor=*/true);
  if (!ok || !f->m_writer->isOpened()) {
    return fail(QObject::tr("video: OpenCV could not open %1 for writing").arg(path));
  }
  f->m_thread = std::thread([p = f.get()] { p->run(); });
  return f;
}

VideoFile::~VideoFile() {
  (void)close();
}

bool VideoFile::add(const FramePtr& frame, DisplayLevels levels) {
  if (!frame || frame->image.cols != m_width || frame->image.rows != m_height) {
    return false;
  }
  {
    std::lock_guard lock(m_mutex);
    if (m_closing || m_queue.size() >= kMaxQueue) {
      ++m_dropped;
      return false;
    }
    m_queue.emplace_back(frame, levels);
  }
  m_cv.notify_one();
  return true;
}

void VideoFile::run() {
  for (;;) {
    std::pair<FramePtr, DisplayLevels> next;
    {
      std::unique_lock lock(m_mutex);
      m_cv.wait(lock, [this] { return m_closing || !m_queue.empty(); });
      if (m_queue.empty()) {
        return;  // closing, and everything queued is written
      }
      next = std::move(m_queue.front());
      m_queue.pop_front();
    }
    const cv::Mat& img = next.first->image;
    cv::Mat grey;
    if (img.type() == CV_8UC1) {
      grey = img;
    } else {
      // black -> 0, white -> 255, linear between, saturated outside.
      const double span = std::max(1e-9, next.second.white - next.second.black);
      img.convertTo(grey, CV_8U, 255.0 / span, -next.second.black * 255.0 / span);
    }
    cv::Mat bgr;
    cv::cvtColor(grey, bgr, cv::COLOR_GRAY2BGR);
    m_writer->write(bgr);
    std::lock_guard lock(m_mutex);
    ++m_written;
  }
}

std::uint64_t VideoFile::close() {
  {
    std::lock_guard lock(m_mutex);
    m_closing = true;
  }
  m_cv.notify_one();
  if (m_thread.joinable()) {
    m_thread.join();
  }
  if (m_writer) {
    m_writer->release();
  }
  return written();
}

std::uint64_t VideoFile::written() const {
  std::lock_guard lock(m_mutex);
  return m_written;
}

VideoRecorder::VideoRecorder(QString dir, std::function<DisplayLevels(const QString&)> levels,
                             QObject* parent)
    : QObject(parent), m_dir(std::move(dir)), m_levels(std::move(levels)) {}

VideoRecorder::~VideoRecorder() {
  for (auto& [cam, r] : m_files) {
    r.file->close();
  }
}

QStringList VideoRecorder::recording() const {
  QStringList out;
  for (const auto& [cam, r] : m_files) {
    out << cam;
  }
  return out;
}

std::uint64_t VideoRecorder::skipped(const QString& camera) const {
  auto it = m_files.find(camera);
  return it == m_files.end() ? 0 : it->second.skipped;
}

QString VideoRecorder::start(const QString& camera, const SnapshotPtr& snapshot) {
  if (isRecording(camera)) {
    return m_files.at(camera).file->path();
  }
  const CameraView* view = nullptr;
  if (snapshot) {
    auto it = snapshot->cameras.find(camera.toStdString());
    view = it == snapshot->cameras.end() ? nullptr : &it->second;
  }
  if (!view || !view->frame) {
    emit message(tr("record %1: no frame yet").arg(camera));
    return {};
  }
  if (!QDir().mkpath(m_dir)) {
    emit message(tr("record %1: cannot create %2").arg(camera, m_dir));
    return {};
  }
  const QString path = QDir(m_dir).filePath(
      QStringLiteral("%1-%2.avi")
          .arg(camera,
               QDateTime::currentDateTime().toString(QStringLiteral("yyyyMMdd-HHmmss-zzz"))));
  QString error;
  auto file = VideoFile::open(path, view->frame->image.cols, view->frame->image.rows,
                              view->frame_rate_hz, &error);
  if (!file) {
    emit message(tr("record %1: %2").arg(camera, error));
    return {};
  }
  // The frame on screen now is the video's first.
  Recording r;
  r.file = std::move(file);
  r.file->add(view->frame, m_levels ? m_levels(camera) : DisplayLevels{});
  r.last_sequence = view->frame->sequence;
  m_files[camera] = std::move(r);
  emit recordingChanged(camera, true);
  emit message(tr("recording %1 to %2 (%3 Hz)").arg(camera, path).arg(view->frame_rate_hz));
  return path;
}

std::optional<std::uint64_t> VideoRecorder::stop(const QString& camera) {
  auto it = m_files.find(camera);
  if (it == m_files.end()) {
    return std::nullopt;
  }
  const QString path = it->second.file->path();
  const std::uint64_t skipped = it->second.skipped;
  const std::uint64_t dropped = it->second.file->dropped();
  const std::uint64_t written = it->second.file->close();
  m_files.erase(it);
  emit recordingChanged(camera, false);
  emit message(tr("recorded %1: %2 frames to %3%4")
                   .arg(camera)
                   .arg(written)
                   .arg(path)
                   .arg(skipped + dropped > 0
                            ? tr(" (%1 frames the window did not see, %2 the encoder dropped)")
                                  .arg(skipped)
                                  .arg(dropped)
                            : QString()));
  return written;
}

void VideoRecorder::showSnapshot(umanip::SnapshotPtr snapshot) {
  if (!snapshot) {
    return;
  }
  for (auto& [cam, r] : m_files) {
    auto it = snapshot->cameras.find(cam.toStdString());
    if (it == snapshot->cameras.end() || !it->second.frame) {
      continue;
    }
    const FramePtr& f = it->second.frame;
    if (f->sequence <= r.last_sequence) {
      continue;  // seen already
    }
    r.skipped += f->sequence - r.last_sequence - 1;
    r.last_sequence = f->sequence;
    r.file->add(f, m_levels ? m_levels(cam) : DisplayLevels{});
  }
}

}  // namespace umanip
