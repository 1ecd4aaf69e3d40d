// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/engine/RunFolder.h"

#include <cerrno>
#include <cmath>
#include <cstring>
#include <fstream>

namespace umanip {

namespace fs = std::filesystem;

Expected<std::unique_ptr<RunFolder>> RunFolder::create(const fs::path& dir) {
  std::error_code ec;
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
  char buf[32];
  for (std::size_t i = 0; i < row.size(); ++i) {
    if (i) {
      line += ',';
    }
    if (std::isfinite(row[i])) {
      std::snprintf(buf, sizeof buf, "%.9g", row[i]);
      line += buf;
    } else {
      line += "nan";
    }
  }
  line += '\n';
  if (std::fwrite(line.data(), 1, line.size(), m_samples) != line.size() ||
      std::fflush(m_samples) != 0) {
    return makeError(ErrorCode::Io, "cannot append to samples.csv in '" + m_dir.string() + "'");
  }
  return {};
}

}  // namespace umanip
