// SPDX-License-Identifier: GPL-3.0-or-later
#include "core/calibration/CalibrationStore.h"

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fcntl.h>
#include <fstream>
#include <iterator>
#include <limits>
#include <sys/stat.h>
#include <system_error>
#include <unistd.h>
#include <utility>

#include <Eigen/LU>

#include "devices/api/Checks.h"

namespace umanip::calib {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

constexpr const char* kFormat = "micromanip-calibration";
constexpr int kVersion = 1;

Status invalid(std::string message) {
  return makeError(ErrorCode::InvalidArgument, std::move(message));
}

std::string quoted(const std::string& s) {
  return "'" + s + "'";
}

std::string systemReason(int err) {
  return std::generic_category().message(err);
}

// ---- dates -------------------------------------------------------------------------------------

void appendPadded(std::string& out, long long v, int width) {
  char buf[24];
  auto res = std::to_chars(buf, buf + sizeof(buf), v);
  out.append(static_cast<std::size_t>(std::max<std::ptrdiff_t>(0, width - (res.ptr - buf))), '0');
  out.append(buf, res.ptr);
}

std::string utcNow() {
  using namespace std::chrono;
  const auto now = floor<seconds>(system_clock::now());
  const auto day = floor<days>(now);
  const year_month_day ymd(day);
  const hh_mm_ss hms(now - day);
  std::string s;
  appendPadded(s, static_cast<int>(ymd.year()), 4);
  s += '-';
  appendPadded(s, static_cast<unsigned>(ymd.month()), 2);
  s += '-';
  appendPadded(s, static_cast<unsigned>(ymd.day()), 2);
  s += 'T';
  appendPadded(s, hms.hours().count(), 2);
  s += ':';
  appendPadded(s, hms.minutes().count(), 2);
  s += ':';
  appendPadded(s, hms.seconds().count(), 2);
  s += 'Z';
  return s;
}

/// "YYYY-MM-DDTHH:MM:SSZ" with a real calendar day, hour < 24, minute < 60, second <= 60.
bool isIsoUtcSecond(const std::string& d) {
  if (d.size() != 20 || d[4] != '-' || d[7] != '-' || d[10] != 'T' || d[13] != ':' ||
      d[16] != ':' || d[19] != 'Z') {
    return false;
  }
  auto number = [&](std::size_t pos, std::size_t len, int& out) {
    const char* b = d.data() + pos;
    auto res = std::from_chars(b, b + len, out);
    return res.ec == std::errc() && res.ptr == b + len &&
           std::isdigit(static_cast<unsigned char>(*b));
  };
  int y = 0, mo = 0, da = 0, h = 0, mi = 0, s = 0;
  if (!number(0, 4, y) || !number(5, 2, mo) || !number(8, 2, da) || !number(11, 2, h) ||
      !number(14, 2, mi) || !number(17, 2, s)) {
    return false;
  }
  using namespace std::chrono;
  const year_month_day ymd{year(y), month(static_cast<unsigned>(mo)),
                           day(static_cast<unsigned>(da))};
  return ymd.ok() && h < 24 && mi < 60 && s <= 60;
}

// ---- the record's checks -----------------------------------------------------------------------

Status checkNonEmpty(const char* field, const std::string& v) {
  if (v.empty()) {
    return invalid(std::string("field '") + field + "' is empty");
  }
  return {};
}

Status checkFiniteField(const std::string& field, double v) {
  if (!std::isfinite(v)) {
    return invalid("field '" + field + "' = " + formatNumber(v) + " is not finite");
  }
  return {};
}

Status checkPositiveField(const std::string& field, double v) {
  if (!(std::isfinite(v) && v > 0.0)) {
    return invalid("field '" + field + "' = " + formatNumber(v) + " must be finite and > 0");
  }
  return {};
}

Status checkNonNegativeField(const std::string& field, double v) {
  if (!(std::isfinite(v) && v >= 0.0)) {
    return invalid("field '" + field + "' = " + formatNumber(v) + " must be finite and >= 0");
  }
  return {};
}

Status checkModel(const WeakPerspectiveModel& m) {
  for (const auto& [key, v] :
       {std::pair{"model.M", m.M}, std::pair{"model.pixel_um", m.pixel_um}}) {
    if (Status s = checkPositiveField(key, v); !s) {
      return s;
    }
  }
  for (const auto& [key, v] :
       {std::pair{"model.kappa1_per_um2", m.kappa1_per_um2}, std::pair{"model.tx_um", m.tx_um},
        std::pair{"model.ty_um", m.ty_um}, std::pair{"model.cx_px", m.cx_px},
        std::pair{"model.cy_px", m.cy_px}}) {
    if (Status s = checkFiniteField(key, v); !s) {
      return s;
    }
  }
  // The same test as WeakPerspectiveModel::fromJson, so that whatever is saved loads back.
  const double orth = (m.R * m.R.transpose() - Eigen::Matrix3d::Identity()).norm();
  const double det = m.R.determinant();
  if (!m.R.allFinite() || !(orth < 1e-6) || !(det > 0.0)) {
    return invalid("field 'model.R' is not a rotation (|R R^T - I| = " + formatNumber(orth) +
                   ", det = " + formatNumber(det) + ")");
  }
  return {};
}

// ---- reading fields ----------------------------------------------------------------------------

/// The member `key` of obj, or an error naming prefix + key. nullptr (and Ok) when optional and
/// absent or null.
Expected<const json*> member(const json& obj, const std::string& prefix, const char* key,
                             bool required) {
  auto it = obj.find(key);
  if (it == obj.end() || (!required && it->is_null())) {
    if (required) {
      return invalid("field '" + prefix + key + "' is missing");
    }
    return static_cast<const json*>(nullptr);
  }
  return &*it;
}

Expected<std::string> readString(const json& obj, const std::string& prefix, const char* key) {
  auto m = member(obj, prefix, key, true);
  if (!m) {
    return m.error();
  }
  if (!(*m)->is_string()) {
    return invalid("field '" + prefix + key + "' is not a string (" + (*m)->dump() + ")");
  }
  return (*m)->get<std::string>();
}

Expected<double> numberOf(const json& v, const std::string& name) {
  if (!v.is_number()) {
    return invalid("field '" + name + "' is not a number (" + v.dump() + ")");
  }
  return v.get<double>();
}

Expected<double> readNumber(const json& obj, const std::string& prefix, const char* key) {
  auto m = member(obj, prefix, key, true);
  if (!m) {
    return m.error();
  }
  return numberOf(**m, prefix + key);
}

Expected<int> readInt(const json& obj, const std::string& prefix, const char* key) {
  auto m = member(obj, prefix, key, true);
  if (!m) {
    return m.error();
  }
  const json& v = **m;
  if (!v.is_number_integer() ||
      (v.is_number_unsigned() &&
       v.get<std::uint64_t>() > static_cast<std::uint64_t>(std::numeric_limits<int>::max())) ||
      (!v.is_number_unsigned() && (v.get<std::int64_t>() > std::numeric_limits<int>::max() ||
                                   v.get<std::int64_t>() < std::numeric_limits<int>::min()))) {
    return invalid("field '" + prefix + key + "' is not an integer of int's range (" + v.dump() +
                   ")");
  }
  return v.get<int>();
}

Expected<Eigen::Matrix<double, 2, 3>> readJacobian(const json& v) {
  const bool shaped = v.is_array() && v.size() == 2 && std::all_of(v.begin(), v.end(), [](auto& r) {
                        return r.is_array() && r.size() == 3;
                      });
  if (!shaped) {
    return invalid("field 'jacobian_px_per_um' is not a 2x3 array (" + v.dump() + ")");
  }
  Eigen::Matrix<double, 2, 3> J;
  for (int r = 0; r < 2; ++r) {
    for (int c = 0; c < 3; ++c) {
      auto e = numberOf(v[static_cast<std::size_t>(r)][static_cast<std::size_t>(c)],
                        "jacobian_px_per_um[" + std::to_string(r) + "][" + std::to_string(c) + "]");
      if (!e) {
        return e.error();
      }
      J(r, c) = *e;
    }
  }
  return J;
}

Status readFormatAndVersion(const json& j) {
  auto format = member(j, "", "format", true);
  if (!format) {
    return invalid("field 'format' is missing: not a " + std::string(kFormat) + " file");
  }
  if (!(*format)->is_string() || (*format)->get<std::string>() != kFormat) {
    return invalid("field 'format' is " + (*format)->dump() + ", not \"" + kFormat +
                   "\": not a calibration file");
  }
  auto version = member(j, "", "version", true);
  if (!version) {
    return version.error();
  }
  if (!(*version)->is_number_integer()) {
    return invalid("field 'version' is not an integer (" + (*version)->dump() + ")");
  }
  const json& v = **version;
  if (v.is_number_unsigned() ? v.get<std::uint64_t>() > static_cast<std::uint64_t>(kVersion)
                             : v.get<std::int64_t>() > kVersion) {
    return invalid("version " + v.dump() + " was written by a newer program (this one reads " +
                   std::to_string(kVersion) + ")");
  }
  if (v.get<std::int64_t>() < kVersion) {
    return invalid("version " + v.dump() + " is not a known version (this program reads " +
                   std::to_string(kVersion) + ")");
  }
  return {};
}

Status readResiduals(const json& j, CalibrationResiduals& r) {
  auto obj = member(j, "", "residuals", true);
  if (!obj) {
    return obj.error();
  }
  if (!(*obj)->is_object()) {
    return invalid("field 'residuals' is not an object (" + (*obj)->dump() + ")");
  }
  const std::string p = "residuals.";
  for (const auto& [key, dst] : {std::pair{"reprojection_mean_px", &r.reprojection_mean_px},
                                 std::pair{"reprojection_std_px", &r.reprojection_std_px},
                                 std::pair{"reprojection_max_px", &r.reprojection_max_px}}) {
    auto v = readNumber(**obj, p, key);
    if (!v) {
      return v.error();
    }
    *dst = *v;
  }
  auto heldout = member(**obj, p, "heldout_rms_px", false);
  if (!heldout) {
    return heldout.error();
  }
  if (*heldout != nullptr) {
    auto v = numberOf(**heldout, p + "heldout_rms_px");
    if (!v) {
      return v.error();
    }
    r.heldout_rms_px = *v;
  }
  for (const auto& [key, dst] :
       {std::pair{"points_used", &r.points_used}, std::pair{"points_dropped", &r.points_dropped}}) {
    auto v = readInt(**obj, p, key);
    if (!v) {
      return v.error();
    }
    *dst = *v;
  }
  return {};
}

// ---- file names and I/O ------------------------------------------------------------------------

/// A name part from an id: letters, digits, '_' and '-' kept, anything else '_', at most 64.
std::string namePart(const std::string& id) {
  std::string s;
  for (char c : id.substr(0, 64)) {
    const bool keep = std::isalnum(static_cast<unsigned char>(c)) != 0 || c == '_' || c == '-';
    s += keep ? c : '_';
  }
  return s;
}

/// "<camera>-<stage>-z2.000-20261218T134608Z" (the date is checked: isIsoUtcSecond).
std::string baseName(const CalibrationRecord& r) {
  char buf[64];
  const auto fmt = r.zoom < 1e9 ? std::chars_format::fixed : std::chars_format::scientific;
  auto res = std::to_chars(buf, buf + sizeof(buf), r.zoom, fmt, 3);
  std::string stamp;
  for (char c : r.date) {
    if (c != '-' && c != ':') {
      stamp += c;
    }
  }
  return namePart(r.camera) + "-" + namePart(r.stage) + "-z" + std::string(buf, res.ptr) + "-" +
         stamp;
}

/// Sort key of a file name: "<base>-<n>.json" is the n-th file of <base> (the first has none, so
/// n = 1), so the 10th save of a second sorts after the 9th.
std::pair<std::string, unsigned long> nameKey(const fs::path& file) {
  std::string stem = file.stem().string();
  const auto dash = stem.find_last_of('-');
  if (dash != std::string::npos && dash + 1 < stem.size() &&
      std::all_of(stem.begin() + static_cast<std::ptrdiff_t>(dash) + 1, stem.end(),
                  [](char c) { return c >= '0' && c <= '9'; })) {
    unsigned long n = 0;
    auto res = std::from_chars(stem.data() + dash + 1, stem.data() + stem.size(), n);
    if (res.ec == std::errc()) {
      return {stem.substr(0, dash), n};
    }
  }
  return {stem, 1};
}

bool olderThan(const StoredCalibration& a, const StoredCalibration& b) {
  if (a.record.date != b.record.date) {
    return a.record.date < b.record.date;
  }
  return nameKey(a.file.filename()) < nameKey(b.file.filename());
}

/// "path:line:column: what" from nlohmann's parse error (e.byte: 1-based index of the last
/// character read, one past the end at end of input).
std::string describeParseError(const fs::path& file, const std::string& text,
                               const json::parse_error& e) {
  const std::size_t pos = std::min<std::size_t>(e.byte > 0 ? e.byte - 1 : 0, text.size());
  std::size_t line = 1, line_start = 0;
  for (std::size_t i = 0; i < pos; ++i) {
    if (text[i] == '\n') {
      ++line;
      line_start = i + 1;
    }
  }
  const std::size_t column = pos - line_start + 1;
  std::string what = e.what();
  // "[json.exception.parse_error.101] parse error at line 4, column 0: syntax error ...": keep
  // what follows nlohmann's own position (which counts a newline as the next line's column 0).
  if (auto p = what.find("] "); p != std::string::npos) {
    what = what.substr(p + 2);
  }
  if (what.rfind("parse error", 0) == 0) {
    if (auto p = what.find(": "); p != std::string::npos) {
      what = what.substr(p + 2);
    }
  }
  return file.string() + ":" + std::to_string(line) + ":" + std::to_string(column) +
         ": not valid JSON: " + what;
}

/// The record in file, or the message (naming the path) that refuses it.
Expected<CalibrationRecord> loadFile(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in.is_open()) {
    return makeError(ErrorCode::Io, file.string() + ": cannot be opened for reading");
  }
  const std::string text{std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  if (in.bad()) {
    return makeError(ErrorCode::Io, file.string() + ": read error");
  }
  json j;
  try {
    j = json::parse(text);
  } catch (const json::parse_error& e) {
    return invalid(describeParseError(file, text, e));
  }
  auto record = CalibrationRecord::fromJson(j);
  if (!record) {
    return record.error().withContext(file.string());
  }
  return record;
}

/// Writes text to a new hidden temporary file of dir and syncs it. Its path, or an Io error that
/// names the file it was meant for.
Expected<fs::path> writeTemporary(const fs::path& dir, const std::string& base,
                                  const std::string& text) {
  const std::string meant = (dir / (base + ".json")).string();
  std::string tmpl = (dir / ("." + base + "-XXXXXX.tmp")).string();
  const int fd = ::mkostemps(tmpl.data(), 4, O_CLOEXEC);
  if (fd < 0) {
    const int err = errno;
    return makeError(ErrorCode::Io, meant + ": cannot be saved: no temporary file in '" +
                                        dir.string() + "': " + systemReason(err));
  }
  const fs::path tmp = tmpl;
  auto fail = [&](const char* op, int err) -> Status {
    ::close(fd);
    ::unlink(tmp.c_str());
    return makeError(ErrorCode::Io, meant + ": cannot be saved: " + op + " of " +
                                        tmp.filename().string() + ": " + systemReason(err));
  };
  // mkostemps makes the file 0600; a calibration is no secret of its user.
  if (::fchmod(fd, 0644) != 0) {
    return fail("fchmod", errno);
  }
  std::size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::write(fd, text.data() + done, text.size() - done);
    if (n < 0) {
      if (errno == EINTR) {
        continue;
      }
      return fail("write", errno);
    }
    done += static_cast<std::size_t>(n);
  }
  if (::fsync(fd) != 0) {
    return fail("fsync", errno);
  }
  if (::close(fd) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    return makeError(ErrorCode::Io, meant + ": cannot be saved: close of " +
                                        tmp.filename().string() + ": " + systemReason(err));
  }
  return tmp;
}

/// Moves tmp to target unless target exists: 0, EEXIST, or another errno.
int moveNoReplace(const fs::path& tmp, const fs::path& target) {
  if (::renameat2(AT_FDCWD, tmp.c_str(), AT_FDCWD, target.c_str(), RENAME_NOREPLACE) == 0) {
    return 0;
  }
  const int err = errno;
  if (err != EINVAL && err != ENOSYS) {
    return err;
  }
  // A file system without RENAME_NOREPLACE: link(2) fails on an existing name just as well.
  if (::link(tmp.c_str(), target.c_str()) != 0) {
    return errno;
  }
  ::unlink(tmp.c_str());  // a leftover hidden *.tmp is ignored by the loader
  return 0;
}

int syncDirectory(const fs::path& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) {
    return errno;
  }
  const int rc = ::fsync(fd) == 0 ? 0 : errno;
  ::close(fd);
  return rc;
}

}  // namespace

// ---- the record --------------------------------------------------------------------------------

Status checkCalibrationRecord(const CalibrationRecord& r) {
  for (const auto& [key, v] : {std::pair{"camera", &r.camera}, std::pair{"stage", &r.stage},
                               std::pair{"method", &r.method}}) {
    if (Status s = checkNonEmpty(key, *v); !s) {
      return s;
    }
  }
  if (Status s = checkPositiveField("zoom", r.zoom); !s) {
    return s;
  }
  if (!r.date.empty() && !isIsoUtcSecond(r.date)) {
    return invalid("field 'date' = " + quoted(r.date) +
                   " is not an ISO 8601 UTC time YYYY-MM-DDTHH:MM:SSZ");
  }
  if (Status s = checkModel(r.model); !s) {
    return s;
  }
  if (r.jacobian_px_per_um) {
    for (int row = 0; row < 2; ++row) {
      for (int col = 0; col < 3; ++col) {
        const std::string name =
            "jacobian_px_per_um[" + std::to_string(row) + "][" + std::to_string(col) + "]";
        if (Status s = checkFiniteField(name, (*r.jacobian_px_per_um)(row, col)); !s) {
          return s;
        }
      }
    }
  }
  const CalibrationResiduals& res = r.residuals;
  for (const auto& [key, v] :
       {std::pair{"residuals.reprojection_mean_px", res.reprojection_mean_px},
        std::pair{"residuals.reprojection_std_px", res.reprojection_std_px},
        std::pair{"residuals.reprojection_max_px", res.reprojection_max_px}}) {
    if (Status s = checkNonNegativeField(key, v); !s) {
      return s;
    }
  }
  if (res.heldout_rms_px) {
    if (Status s = checkNonNegativeField("residuals.heldout_rms_px", *res.heldout_rms_px); !s) {
      return s;
    }
  }
  for (const auto& [key, v] : {std::pair{"residuals.points_used", res.points_used},
                               std::pair{"residuals.points_dropped", res.points_dropped}}) {
    if (v < 0) {
      return invalid(std::string("field '") + key + "' = " + std::to_string(v) + " must be >= 0");
    }
  }
  if (!r.notes.is_object()) {
    return invalid("field 'notes' is not a JSON object (" + r.notes.dump() + ")");
  }
  return {};
}

json CalibrationRecord::toJson() const {
  json jac = nullptr;
  if (jacobian_px_per_um) {
    const auto& J = *jacobian_px_per_um;
    jac = json::array({{J(0, 0), J(0, 1), J(0, 2)}, {J(1, 0), J(1, 1), J(1, 2)}});
  }
  json heldout = nullptr;
  if (residuals.heldout_rms_px) {
    heldout = *residuals.heldout_rms_px;
  }
  return {{"format", kFormat},
          {"version", kVersion},
          {"camera", camera},
          {"stage", stage},
          {"zoom", zoom},
          {"method", method},
          {"date", date},
          {"program_version", program_version},
          {"model", model.toJson()},
          {"jacobian_px_per_um", jac},
          {"residuals",
           {{"reprojection_mean_px", residuals.reprojection_mean_px},
            {"reprojection_std_px", residuals.reprojection_std_px},
            {"reprojection_max_px", residuals.reprojection_max_px},
            {"heldout_rms_px", heldout},
            {"points_used", residuals.points_used},
            {"points_dropped", residuals.points_dropped}}},
          {"notes", notes}};
}

Expected<CalibrationRecord> CalibrationRecord::fromJson(const json& j) {
  if (!j.is_object()) {
    return invalid("not a JSON object: not a calibration file");
  }
  if (Status s = readFormatAndVersion(j); !s) {
    return s;
  }
  CalibrationRecord r;
  for (const auto& [key, dst] : {std::pair{"camera", &r.camera}, std::pair{"stage", &r.stage},
                                 std::pair{"method", &r.method}, std::pair{"date", &r.date},
                                 std::pair{"program_version", &r.program_version}}) {
    auto v = readString(j, "", key);
    if (!v) {
      return v.error();
    }
    *dst = std::move(*v);
  }
  if (r.date.empty()) {
    return invalid("field 'date' is empty");
  }
  auto zoom = readNumber(j, "", "zoom");
  if (!zoom) {
    return zoom.error();
  }
  r.zoom = *zoom;
  auto model = member(j, "", "model", true);
  if (!model) {
    return model.error();
  }
  auto m = WeakPerspectiveModel::fromJson(**model);
  if (!m) {
    return m.error().withContext("field 'model'");
  }
  r.model = *m;
  auto jac = member(j, "", "jacobian_px_per_um", false);
  if (!jac) {
    return jac.error();
  }
  if (*jac != nullptr) {
    auto J = readJacobian(**jac);
    if (!J) {
      return J.error();
    }
    r.jacobian_px_per_um = *J;
  }
  if (Status s = readResiduals(j, r.residuals); !s) {
    return s;
  }
  auto notes = member(j, "", "notes", true);
  if (!notes) {
    return notes.error();
  }
  r.notes = **notes;
  if (Status s = checkCalibrationRecord(r); !s) {
    return s;
  }
  return r;
}

Expected<fs::path> defaultStoreDirectory() {
  const fs::path tail = fs::path("micromanip") / "calibrations";
  if (const char* xdg = std::getenv("XDG_DATA_HOME");
      xdg != nullptr && fs::path(xdg).is_absolute()) {
    return fs::path(xdg) / tail;
  }
  if (const char* home = std::getenv("HOME"); home != nullptr && fs::path(home).is_absolute()) {
    return fs::path(home) / ".local" / "share" / tail;
  }
  return invalid(
      "neither XDG_DATA_HOME nor HOME is set to an absolute path: there is no default directory "
      "for the calibration store");
}

// ---- the store ---------------------------------------------------------------------------------

Expected<CalibrationStore> CalibrationStore::open(fs::path dir) {
  CalibrationStore store(std::move(dir));
  if (Status s = store.reload(); !s) {
    return s;
  }
  return store;
}

Status CalibrationStore::reload() {
  std::vector<StoredCalibration> records;
  std::vector<RefusedCalibrationFile> problems;
  std::error_code ec;
  const fs::file_status st = fs::status(m_dir, ec);
  if (st.type() == fs::file_type::not_found) {
    m_records.clear();
    m_problems.clear();
    return {};
  }
  if (ec) {
    return makeError(ErrorCode::Io, "calibration store '" + m_dir.string() + "': " + ec.message());
  }
  if (st.type() != fs::file_type::directory) {
    return makeError(ErrorCode::Io,
                     "calibration store '" + m_dir.string() + "' exists and is not a directory");
  }
  fs::directory_iterator it(m_dir, ec);
  for (; !ec && it != fs::directory_iterator(); it.increment(ec)) {
    const fs::path& file = it->path();
    std::error_code fec;
    if (file.extension() != ".json" || !it->is_regular_file(fec)) {
      continue;  // temporary files (*.tmp), subdirectories, notes of the operator
    }
    auto record = loadFile(file);
    if (record) {
      records.push_back({std::move(*record), file});
    } else {
      problems.push_back({file, record.error().message()});
    }
  }
  if (ec) {
    return makeError(ErrorCode::Io, "calibration store '" + m_dir.string() +
                                        "' cannot be listed: " + ec.message());
  }
  std::sort(records.begin(), records.end(), olderThan);
  std::sort(problems.begin(), problems.end(),
            [](const auto& a, const auto& b) { return a.file < b.file; });
  m_records = std::move(records);
  m_problems = std::move(problems);
  return {};
}

Expected<StoredCalibration> CalibrationStore::save(CalibrationRecord record) {
  if (Status s = checkCalibrationRecord(record); !s) {
    return s.withContext("calibration record");
  }
  if (record.date.empty()) {
    record.date = utcNow();
  }
  std::string text;
  try {
    text = record.toJson().dump(2) + "\n";
  } catch (const json::type_error& e) {  // a string that is not UTF-8
    std::string what = e.what();         // "[json.exception.type_error.316] invalid UTF-8 ..."
    if (auto p = what.find("] "); p != std::string::npos) {
      what = what.substr(p + 2);
    }
    return invalid("calibration record: " + what);
  }
  std::error_code ec;
  fs::create_directories(m_dir, ec);
  if (ec) {
    return makeError(ErrorCode::Io, "cannot create the calibration store '" + m_dir.string() +
                                        "': " + ec.message());
  }
  const std::string base = baseName(record);
  auto tmp = writeTemporary(m_dir, base, text);
  if (!tmp) {
    return tmp.error();
  }
  auto refused = [&](const fs::path& p) {
    return std::any_of(m_problems.begin(), m_problems.end(),
                       [&](const auto& r) { return r.file == p; });
  };
  constexpr int kMaxCounter = 10000;
  for (int n = 1; n <= kMaxCounter; ++n) {
    const fs::path target =
        m_dir / (n == 1 ? base + ".json" : base + "-" + std::to_string(n) + ".json");
    if (refused(target)) {
      continue;
    }
    const int err = moveNoReplace(*tmp, target);
    if (err == EEXIST) {
      continue;
    }
    if (err != 0) {
      ::unlink(tmp->c_str());
      return makeError(ErrorCode::Io,
                       target.string() + ": cannot be created: " + systemReason(err));
    }
    if (const int derr = syncDirectory(m_dir); derr != 0) {
      // Not known to be on disk: take it back, so that an error always means "not saved".
      ::unlink(target.c_str());
      return makeError(ErrorCode::Io, m_dir.string() + ": fsync of the directory after writing " +
                                          target.filename().string() + ": " + systemReason(derr));
    }
    StoredCalibration stored{std::move(record), target};
    m_records.insert(std::upper_bound(m_records.begin(), m_records.end(), stored, olderThan),
                     stored);
    return stored;
  }
  ::unlink(tmp->c_str());
  return makeError(ErrorCode::Io, (m_dir / base).string() + ".json: " +
                                      std::to_string(kMaxCounter) + " files of that name exist");
}

std::optional<StoredCalibration> CalibrationStore::latest(const std::string& camera,
                                                          const std::string& stage, double zoom,
                                                          double zoom_tolerance) const {
  for (auto it = m_records.rbegin(); it != m_records.rend(); ++it) {
    const CalibrationRecord& r = it->record;
    if (r.camera == camera && r.stage == stage && std::abs(r.zoom - zoom) <= zoom_tolerance) {
      return *it;
    }
  }
  return std::nullopt;
}

std::optional<NearestCalibration> CalibrationStore::nearest(const std::string& camera,
                                                            const std::string& stage, double zoom,
                                                            double zoom_tolerance) const {
  if (!std::isfinite(zoom)) {
    return std::nullopt;
  }
  if (auto exact = latest(camera, stage, zoom, zoom_tolerance)) {
    const double d = exact->record.zoom - zoom;
    return NearestCalibration{std::move(*exact), d};
  }
  double best = std::numeric_limits<double>::infinity();
  for (const StoredCalibration& s : m_records) {
    if (s.record.camera == camera && s.record.stage == stage) {
      best = std::min(best, std::abs(s.record.zoom - zoom));
    }
  }
  if (!std::isfinite(best)) {
    return std::nullopt;
  }
  for (auto it = m_records.rbegin(); it != m_records.rend(); ++it) {
    const CalibrationRecord& r = it->record;
    if (r.camera == camera && r.stage == stage &&
        std::abs(r.zoom - zoom) <= best + zoom_tolerance) {
      return NearestCalibration{*it, r.zoom - zoom};
    }
  }
  return std::nullopt;  // not reached: the nearest record itself qualifies
}

json CalibrationStore::toJson() const {
  json calibrations = json::array();
  for (const StoredCalibration& s : m_records) {
    calibrations.push_back({{"file", s.file.string()}, {"calibration", s.record.toJson()}});
  }
  json problems = json::array();
  for (const RefusedCalibrationFile& p : m_problems) {
    problems.push_back({{"file", p.file.string()}, {"message", p.message}});
  }
  return {{"directory", m_dir.string()},
          {"calibrations", std::move(calibrations)},
          {"problems", std::move(problems)}};
}

}  // namespace umanip::calib
