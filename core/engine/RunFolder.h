// SPDX-License-Identifier: GPL-3.0-or-later
// The record of one run: the config it ran with, events as JSON lines, samples as CSV, the result.
// Everything is written as it happens and flushed line by line, so a kill loses at most the line
// being written. Layout of DIR:
//   config.json   the effective configuration (workstation + experiment parameters + seed)
//   events.jsonl  one JSON object a line: {"t_s":..., "type":"...", ...}
//   samples.csv   time series, header first (the engine's: long, t_s,tick,task_id,name,value)
//   result.json   the final result (written last; its absence means the run did not finish)
// No run overwrites another: create() refuses a folder that already holds a run unless asked to
// overwrite it, and createNumbered() picks the first free name. Numbers are written without the
// locale (std::to_chars).
#pragma once

#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "devices/api/Status.h"

namespace umanip {

/// Thread safety: every method may be called from any thread (one internal mutex).
class RunFolder {
 public:
  enum class IfHoldsRun : std::uint8_t { Refuse, Overwrite };
  /// Creates dir (and parents). Fails with Io naming the path when it cannot, and with
  /// InvalidArgument naming the folder and the file found when it already holds a run (unless
  /// Overwrite: that run's files are removed first).
  static Expected<std::unique_ptr<RunFolder>> create(const std::filesystem::path& dir,
                                                     IfHoldsRun if_run = IfHoldsRun::Refuse);
  /// parent/stem, or parent/stem-2, -3, ... : the first that does not exist yet.
  static Expected<std::unique_ptr<RunFolder>> createNumbered(const std::filesystem::path& parent,
                                                             const std::string& stem);
  /// The run file found in dir (config.json, events.jsonl, samples.csv, result.json), or "".
  static std::string runFileIn(const std::filesystem::path& dir);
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
  /// The engine's long samples (columns t_s,tick,task_id,name,value): one row per value, all
  /// flushed together.
  Status appendNamedSamples(double t_s, std::uint64_t tick, std::uint64_t task_id,
                            const std::vector<std::pair<std::string, double>>& values);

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
