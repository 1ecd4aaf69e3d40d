// SPDX-License-Identifier: GPL-3.0-or-later
// Video of the camera views through OpenCV's cv::VideoWriter: Motion-JPEG in an AVI container by
// OpenCV's own encoder (no FFmpeg needed, plays in VLC, Fiji and napari; grey as three equal
// channels), one file per camera,
// at the camera's frame rate. Every new frame (a new Frame::sequence) the window sees is written
// once, by a thread of the recorder's own, so neither the engine nor the window waits on the
// encoder. Mono8 frames are written as they are; Mono16 frames (an 8-bit video cannot hold them:
// snap a TIFF for the data) through the view's display levels.
// A frame the window never saw (the camera runs faster than the window polls) is missing from the
// video and counted (skipped); a frame the encoder could not keep up with is dropped and counted.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <thread>

#include <QObject>
#include <QString>
#include <QStringList>

#include "core/engine/Snapshot.h"
#include "ui/EngineBridge.h"  // Q_DECLARE_METATYPE(SnapshotPtr), before a slot takes one
#include "ui/ImageConvert.h"

namespace cv {
class VideoWriter;
}

namespace umanip {

/// One video file being written. Thread safety: add() and the getters from one thread (the GUI's);
/// the encoding runs on the recorder's thread.
class VideoFile {
 public:
  /// Opens path for frames of width x height at fps; the error says why it could not.
  static std::unique_ptr<VideoFile> open(const QString& path, int width, int height, double fps,
                                         QString* error);
  ~VideoFile();
  VideoFile(const VideoFile&) = delete;
  VideoFile& operator=(const VideoFile&) = delete;

  /// Queues a frame (8-bit; 16-bit ones mapped by levels). False when it was dropped (the queue
  /// full) or has the wrong size.
  bool add(const FramePtr& frame, DisplayLevels levels);
  /// Writes what is queued and closes the file; the frames written.
  std::uint64_t close();
  std::uint64_t written() const;
  std::uint64_t dropped() const { return m_dropped; }
  const QString& path() const { return m_path; }

  static constexpr std::size_t kMaxQueue = 64;

 private:
  VideoFile() = default;
  void run();

  QString m_path;
  int m_width = 0, m_height = 0;
  std::unique_ptr<cv::VideoWriter> m_writer;
  mutable std::mutex m_mutex;
  std::condition_variable m_cv;
  std::deque<std::pair<FramePtr, DisplayLevels>> m_queue;
  bool m_closing = false;
  std::uint64_t m_written = 0;  ///< m_mutex
  std::uint64_t m_dropped = 0;  ///< GUI thread
  std::thread m_thread;
};

/// The window's recordings: at most one file per camera, fed from the bridge's snapshots. GUI
/// thread only.
class VideoRecorder : public QObject {
  Q_OBJECT
 public:
  /// levels: the display levels of a camera's view (for Mono16 frames); may be empty (full range).
  VideoRecorder(QString dir, std::function<DisplayLevels(const QString&)> levels,
                QObject* parent = nullptr);
  ~VideoRecorder() override;

  /// Starts recording camera into dir/<camera>-<time>.avi; the path, or empty (message says why).
  QString start(const QString& camera, const SnapshotPtr& snapshot);
  /// Stops recording camera; the frames written (nullopt when it was not recording).
  std::optional<std::uint64_t> stop(const QString& camera);
  bool isRecording(const QString& camera) const { return m_files.count(camera) > 0; }
  QStringList recording() const;
  const QString& dir() const { return m_dir; }
  /// Frames of camera the window never saw since recording began (sequence gaps).
  std::uint64_t skipped(const QString& camera) const;

 public slots:
  void showSnapshot(umanip::SnapshotPtr snapshot);

 signals:
  /// A line for the status bar (started, stopped with its counts, an error).
  void message(const QString& text);
  void recordingChanged(const QString& camera, bool on);

 private:
  struct Recording {
    std::unique_ptr<VideoFile> file;
    std::uint64_t last_sequence = 0;
    std::uint64_t skipped = 0;
  };
  QString m_dir;
  std::function<DisplayLevels(const QString&)> m_levels;
  std::map<QString, Recording> m_files;
};

}  // namespace umanip
