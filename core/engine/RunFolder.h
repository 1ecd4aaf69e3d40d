// SPDX-License-Identifier: GPL-3.0-or-later
// The record of one run: the config it ran with, events as JSON lines, samples as CSV, the result.
// Everything is written as it happens and flushed line by line, so a kill loses at most the line
// being written. Layout of DIR:
//   config.json   the effective configuration (workstation + experiment parameters + seed)
//   events.jsonl  one JSON object a line: {"t_s":..., "type":"...", ...}
//   samples.csv   time series, header first
//   result.json   the final result (written last; its absence means the run did not finish)
#pragma once

#include <cstdio>
#include <filesystem>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "devices/api/Status.h"

namespace umanip {

/// Thread safety: every method may be called from any thread (one internal mutex).
class RunFolder {
 public:
  /// Creates dir (and parents). Fails with Io naming the path when it cannot.
  static Expected<std::unique_ptr<RunFolder>> create(const std::filesystem::path& dir);
  ~RunFolder();
  RunFolder(const RunFolder&) = delete;
  RunFolder& operator=(const RunFolder&) = delete;

  const std::filesystem::path& dir() const noexcept { return m_dir; }

  /// Writes name (e.g. "config.json") atomically: to a temporary file, then renamed.
  Status writeJson(const std::string& name, const nlohmann::json& value);
  /// Appends one event line to events.jsonl and flushes it.
  Status appendEvent(const nlohmann::json& event);
  /// Sets the CSV columns of samples.csv; must be called once before appendSample.
  Status startSamples(const std::vector<std::string>& columns);
  /// Appends one row (same length as the columns) and flushes it.
  Status appendSample(const std::vector<double>& row);

 private:
  explicit RunFolder(std::filesystem::path dir) : m_dir(std::move(dir)) {}
  Status openAppend(const char* name, std::FILE** f);

  std::filesystem::path m_dir;
  std::mutex m_mutex;
  std::FILE* m_events = nullptr;
  std::FILE* m_samples = nullptr;
  std::size_t m_columns = 0;
};

}  // namespace umanip
