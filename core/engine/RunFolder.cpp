// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/engine/RunFolder.h"

#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstring>
#include <fstream>

namespace umanip {

namespace fs = std::filesystem;

namespace {
constexpr const char* kRunFiles[] = {"config.json", "events.jsonl", "samples.csv", "result.json"};

/// A number as text without the locale: the shortest form that reads back exactly; "nan" for
/// non-finite values.
void appendNumber(std::string& out, double v) {
  if (!std::isfinite(v)) {
    out += "nan";
    return;
  }
  char buf[32];
  auto r = std::to_chars(buf, buf + sizeof buf, v);
  out.append(buf, r.ptr);
}
}  // namespace

std::string RunFolder::runFileIn(const fs::path& dir) {
  for (const char* f : kRunFiles) {
    std::error_code ec;
    if (fs::exists(dir / f, ec)) {
      return f;
    }
  }
  return {};
}

Expected<std::unique_ptr<RunFolder>> RunFolder::createNumbered(const fs::path& parent,
                                                               const std::string& stem) {
  for (int n = 1; n < 10000; ++n) {
    const fs::path dir = parent / (n == 1 ? stem : stem + "-" + std::to_string(n));
    std::error_code ec;
    if (!fs::exists(dir, ec)) {
      return create(dir);
    }
  }
  return makeError(ErrorCode::Io,
                   "no free run folder name '" + stem + "-N' in '" + parent.string() + "'");
}

Expected<std::unique_ptr<RunFolder>> RunFolder::create(const fs::path& dir, IfHoldsRun if_run) {
  std::error_code ec;
  if (const std::string held = runFileIn(dir); !held.empty()) {
    if (if_run == IfHoldsRun::Refuse) {
      return makeError(ErrorCode::InvalidArgument,
                       "run folder '" + dir.string() + "' already holds a run (" + held +
                           "): choose another folder or pass --overwrite");
    }
    for (const char* f : kRunFiles) {
      fs::remove(dir / f, ec);
      if (ec) {
        return makeError(ErrorCode::Io, "cannot remove '" + (dir / f).string() +
                                            "' to overwrite the run: " + ec.message());
      }
    }
  }
  fs::create_directories(dir, ec);
  if (ec || !fs::is_directory(dir)) {
    return makeError(ErrorCode::Io, "cannot create run folder '" + dir.string() +
                                        "': " + (ec ? ec.message() : "not a directory"));
  }
  return std::unique_ptr<RunFolder>(new RunFolder(dir));
}

RunFolder::~RunFolder() {
  if (m_events) {
    std::fclose(m_events);
  }
  if (m_samples) {
    std::fclose(m_samples);
  }
}

Status RunFolder::writeJson(const std::string& name, const nlohmann::json& value) {
  std::lock_guard lock(m_mutex);
  fs::path final_path = m_dir / name;
  fs::path tmp = m_dir / (name + ".tmp");
  {
    std::ofstream out(tmp, std::ios::trunc);
    if (!out) {
      return makeError(ErrorCode::Io,
                       "cannot write '" + tmp.string() + "': " + std::strerror(errno));
    }
    out << value.dump(2) << '\n';
    out.flush();
    if (!out) {
      return makeError(ErrorCode::Io, "write to '" + tmp.string() + "' failed");
    }
  }
  std::error_code ec;
  fs::rename(tmp, final_path, ec);
  if (ec) {
    return makeError(ErrorCode::Io, "cannot rename '" + tmp.string() + "' to '" +
                                        final_path.string() + "': " + ec.message());
  }
  return {};
}

Status RunFolder::openAppend(const char* name, std::FILE** f) {
  if (*f) {
    return {};
  }
  fs::path p = m_dir / name;
  *f = std::fopen(p.c_str(), "a");
  if (!*f) {
    return makeError(ErrorCode::Io, "cannot open '" + p.string() + "': " + std::strerror(errno));
  }
  return {};
}

Status RunFolder::appendEvent(const nlohmann::json& event) {
  std::lock_guard lock(m_mutex);
  if (Status s = openAppend("events.jsonl", &m_events); !s) {
    return s;
  }
  std::string line = event.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  line += '\n';
  if (std::fwrite(line.data(), 1, line.size(), m_events) != line.size() ||
      std::fflush(m_events) != 0) {
    return makeError(ErrorCode::Io, "cannot append to events.jsonl in '" + m_dir.string() + "'");
  }
  return {};
}

Status RunFolder::startSamples(const std::vector<std::string>& columns) {
  std::lock_guard lock(m_mutex);
  if (m_samples) {
    return makeError(ErrorCode::InvalidState,
                     "samples.csv already started in '" + m_dir.string() + "'");
  }
  if (columns.empty()) {
    return makeError(ErrorCode::InvalidArgument, "samples.csv needs at least one column");
  }
  if (Status s = openAppend("samples.csv", &m_samples); !s) {
    return s;
  }
  std::string header;
  for (std::size_t i = 0; i < columns.size(); ++i) {
    header += (i ? "," : "") + columns[i];
  }
  header += '\n';
  m_columns = columns.size();
  if (std::fputs(header.c_str(), m_samples) < 0 || std::fflush(m_samples) != 0) {
    return makeError(ErrorCode::Io, "cannot write samples.csv in '" + m_dir.string() + "'");
  }
  return {};
}

Status RunFolder::appendSample(const std::vector<double>& row) {
  std::lock_guard lock(m_mutex);
  if (!m_samples) {
    return makeError(ErrorCode::InvalidState, "appendSample before startSamples");
  }
  if (row.size() != m_columns) {
    return makeError(ErrorCode::InvalidArgument, "sample row has " + std::to_string(row.size()) +
                                                     " values for " + std::to_string(m_columns) +
                                                     " columns");
  }
  std::string line;
  for (std::size_t i = 0; i < row.size(); ++i) {
    if (i) {
      line += ',';
    }
    appendNumber(line, row[i]);
  }
  line += '\n';
  if (std::fwrite(line.data(), 1, line.size(), m_samples) != line.size() ||
      std::fflush(m_samples) != 0) {
    return makeError(ErrorCode::Io, "cannot append to samples.csv in '" + m_dir.string() + "'");
  }
  return {};
}

Status RunFolder::appendNamedSamples(double t_s, std::uint64_t tick, std::uint64_t task_id,
                                     const std::vector<std::pair<std::string, double>>& values) {
  std::lock_guard lock(m_mutex);
  if (!m_samples) {
    return makeError(ErrorCode::InvalidState, "appendNamedSamples before startSamples");
  }
  if (m_columns != 5) {
    return makeError(ErrorCode::InvalidState,
                     "appendNamedSamples needs the columns t_s,tick,task_id,name,value");
  }
  std::string prefix;
  appendNumber(prefix, t_s);
  prefix += ',' + std::to_string(tick) + ',' + std::to_string(task_id) + ',';
  std::string text;
  for (const auto& [name, v] : values) {
    if (name.find_first_of(",\n\"") != std::string::npos) {
      return makeError(ErrorCode::InvalidArgument,
                       "sample name '" + name + "' holds a comma, quote or newline");
    }
    text += prefix;
    text += name;
    text += ',';
    appendNumber(text, v);
    text += '\n';
  }
  if (std::fwrite(text.data(), 1, text.size(), m_samples) != text.size() ||
      std::fflush(m_samples) != 0) {
    return makeError(ErrorCode::Io, "cannot append to samples.csv in '" + m_dir.string() + "'");
  }
  return {};
}

}  // namespace umanip
