// SPDX-License-Identifier: GPL-3.0-or-later
#include "devices/pigcs/PiStage.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <thread>

#include "devices/api/Checks.h"

namespace umanip::pigcs {

PiStage::PiStage(std::string label) : Stage({std::move(label), "stage", "PI", "", ""}) {}

PiStage::~PiStage() {
  (void)shutdown();
}

std::string PiStage::axisIds() const {
  std::string s;
  for (const auto& id : m_ids) {
    s += (s.empty() ? "" : " ") + id;
  }
  return s;
}

std::string PiStage::axisArgs(std::span<const double> values_um) const {
  std::string s;
  for (std::size_t i = 0; i < m_ids.size(); ++i) {
    s += (i ? " " : "") + m_ids[i] + " " + formatGcsNumber(values_um[i] * m_units_per_um);
  }
  return s;
}

Status PiStage::check(const Status& s) const {
  if (s.code() == ErrorCode::NotConnected || s.code() == ErrorCode::Timeout) {
    return const_cast<PiStage*>(this)->reportFault(s);
  }
  return s.withContext(describe());
}

Status PiStage::stopAfterRefusal(const Status& s) {
  if (s.ok() || s.code() == ErrorCode::NotConnected || s.code() == ErrorCode::Timeout) {
    return check(s);
  }
  // GCS executes nothing of a refused line, so the axes go on toward the previous target (in
  // velocity mode, the look-ahead target): stop them, and clear the stop's own error 10.
  const bool stopped = m_client->sendChar(24).ok();
  (void)m_client->lastError();
  return makeError(s.code(), describe() + " (" + m_identity + "): " + s.message() +
                                 (stopped ? "; motion stopped (#24)" : "; the stop (#24) failed"));
}

Expected<std::vector<double>> PiStage::queryAxesUm(const std::string& q) const {
  if (!m_client) {
    return makeError(ErrorCode::InvalidState, describe() + ": not connected");
  }
  auto values = m_client->queryAxisValues(q + " " + axisIds());
  if (!values) {
    return check(values.error());
  }
  std::vector<double> out;
  for (const auto& id : m_ids) {
    auto it = values->find(id);
    if (it == values->end()) {
      return makeError(ErrorCode::HardwareFault,
                       describe() + ": '" + q + "' did not answer for axis " + id);
    }
    out.push_back(it->second / m_units_per_um);
  }
  return out;
}

const std::vector<FieldSpec>& PiStage::configFields() {
  using namespace field;
  static const std::vector<FieldSpec> fields = {
      text("driver", {"pigcs"}),
      text("transport", {"tcp", "serial"}),
      text("host"),
      integer("port", 1, 65535),
      text("device"),
      integer("baud", 300, 4'000'000),
      integer("timeout_ms", 10, 60000),
      number("units_per_um", 0.0, 1e6, false, true),
      number("velocity_lookahead_s", 0.01, 2.0),
      number("reference_timeout_s", 0.1, 3600),
      // Reference the axes (FRF) when the stage is activated.
      flag("reference_on_activate"),
      objectList("axes",
                 {text("name", {}, true), text("id", {}, true),
                  number("max_velocity_um_s", 0.0, 1e6, false, true),
                  number("min_increment_um", 0.0, 1e4, false, true),
                  number("acceleration_um_s2", 0.0, 1e9), number("servo_lag_s", 0.0, 10.0)},
                 true),
  };
  return fields;
}

Status PiStage::onConfigure(const DeviceConfig& config) {
  const std::string who = describe();
  if (Status s = checkFields(config, "", configFields()); !s) {
    return s.withContext(who);
  }
  const int timeout_ms = config.value("timeout_ms", 2000);
  if (timeout_ms < 10 || timeout_ms > 60000) {
    return makeError(ErrorCode::OutOfRange, who + ": timeout_ms=" + std::to_string(timeout_ms) +
                                                " is outside [10, 60000]");
  }
  m_units_per_um = config.value("units_per_um", 0.001);
  m_lookahead_s = config.value("velocity_lookahead_s", 0.1);
  m_reference_timeout_s = config.value("reference_timeout_s", 60.0);
  m_reference_on_activate = config.value("reference_on_activate", false);  // a bool: checked above
  if (Status s = checkPositive(who, "units_per_um", m_units_per_um); !s) {
    return s;
  }
  if (Status s = checkInRange(who, "velocity_lookahead_s", m_lookahead_s, 0.01, 2.0); !s) {
    return s;
  }
  auto axes = config.find("axes");
  if (axes == config.end() || !axes->is_array() || axes->empty()) {
    return makeError(ErrorCode::InvalidArgument,
                     who + ": config needs \"axes\": [{\"name\", \"id\", \"max_velocity_um_s\"}]");
  }
  std::vector<AxisInfo> infos;
  std::vector<std::string> ids;
  for (const auto& a : *axes) {
    AxisInfo info;
    info.name = a.value("name", std::string());
    std::string id = a.value("id", std::string());
    info.max_velocity_um_s = a.value("max_velocity_um_s", 1500.0);
    info.min_increment_um = a.value("min_increment_um", 0.05);
    // The axis's dynamics as the lab measured or the datasheet gives them (the servo's predictive
    // law plans its braking with them); 0 = not known (the law then assumes a linear ramp).
    info.acceleration_um_s2 = a.value("acceleration_um_s2", 0.0);
    info.servo_lag_s = a.value("servo_lag_s", 0.0);
    if (info.name.empty() || id.empty() || id.find(' ') != std::string::npos) {
      return makeError(
          ErrorCode::InvalidArgument,
          who + ": every axis needs a \"name\" and a GCS \"id\" without spaces, got " + a.dump());
    }
    if (Status s =
            checkPositive(who, "axes." + info.name + ".max_velocity_um_s", info.max_velocity_um_s);
        !s) {
      return s;
    }
    infos.push_back(info);
    ids.push_back(id);
  }

  std::string transport = config.value("transport", std::string("tcp"));
  Expected<std::unique_ptr<GcsTransport>> t = makeError(ErrorCode::Internal, "no transport");
  if (transport == "tcp") {
    t = connectTcp(config.value("host", std::string("127.0.0.1")), config.value("port", 50000),
                   std::chrono::milliseconds(timeout_ms));
  } else if (transport == "serial") {
    t = openSerial(config.value("device", std::string("/dev/ttyUSB0")),
                   config.value("baud", 115200), std::chrono::milliseconds(timeout_ms));
  } else {
    return makeError(ErrorCode::InvalidArgument,
                     who + ": transport=" + transport + " (expected tcp or serial)");
  }
  if (!t) {
    return t.error().withContext(who);
  }
  std::lock_guard lock(m_io);
  m_client = std::make_unique<GcsClient>(std::move(*t), std::chrono::milliseconds(timeout_ms));
  m_ids = ids;
  auto idn = m_client->query("*IDN?");
  if (!idn) {
    m_client.reset();
    return idn.error().withContext(who + ": identification");
  }
  m_identity = idn->front();
  (void)m_client->lastError();  // start from a clean error state
  // Check the configured axis ids against the controller's before asking anything per axis: a
  // query naming an unknown axis gets no answer at all, only error 15.
  auto sai = m_client->query("SAI?");
  if (!sai) {
    m_client.reset();
    return sai.error().withContext(who + ": axis list");
  }
  std::string known;
  for (const auto& k : *sai) {
    known += (known.empty() ? "" : " ") + k;
  }
  for (const auto& id : ids) {
    if (std::find(sai->begin(), sai->end(), id) == sai->end()) {
      m_client.reset();
      return makeError(ErrorCode::InvalidArgument,
                       who + ": the controller has no axis '" + id + "' (it has: " + known + ")");
    }
  }
  auto tmn = m_client->queryAxisValues("TMN? " + axisIds());
  auto tmx = m_client->queryAxisValues("TMX? " + axisIds());
  if (!tmn || !tmx) {
    m_client.reset();
    return (tmn ? tmx.error() : tmn.error()).withContext(who + ": travel limits");
  }
  for (std::size_t i = 0; i < ids.size(); ++i) {
    if (!tmn->count(ids[i]) || !tmx->count(ids[i])) {
      m_client.reset();
      return makeError(ErrorCode::InvalidArgument,
                       who + ": the controller has no axis '" + ids[i] + "' (" + m_identity + ")");
    }
    infos[i].min_um = tmn->at(ids[i]) / m_units_per_um;
    infos[i].max_um = tmx->at(ids[i]) / m_units_per_um;
  }
  m_axes = infos;
  auto frf = m_client->queryAxisValues("FRF? " + axisIds());
  m_referenced = frf && std::all_of(m_ids.begin(), m_ids.end(), [&](const std::string& id) {
                   return frf->count(id) && frf->at(id) == 1.0;
                 });
  return {};
}

Status PiStage::onActivate() {
  std::lock_guard lock(m_io);
  std::string args;
  for (const auto& id : m_ids) {
    args += (args.empty() ? "" : " ") + id + " 1";
  }
  if (Status s = check(m_client->command("SVO " + args)); !s) {
    return s;
  }
  if (m_reference_on_activate && !m_referenced) {
    return referenceLocked().withContext("reference_on_activate");
  }
  return {};
}

Status PiStage::onDeactivate() {
  std::lock_guard lock(m_io);
  if (!m_client) {
    return {};
  }
  (void)m_client->command("HLT " + axisIds());  // answers error 10 when something was moving
  std::string args;
  for (const auto& id : m_ids) {
    args += (args.empty() ? "" : " ") + id + " 0";
  }
  return check(m_client->command("SVO " + args));
}

Status PiStage::onCleanup() {
  std::lock_guard lock(m_io);
  m_client.reset();
  return {};
}

Status PiStage::onShutdown() {
  std::lock_guard lock(m_io);
  m_client.reset();
  return {};
}

Expected<std::vector<double>> PiStage::positionUm() const {
  std::lock_guard lock(m_io);
  return queryAxesUm("POS?");
}

Expected<std::vector<double>> PiStage::targetUm() const {
  std::lock_guard lock(m_io);
  return queryAxesUm("MOV?");
}

Expected<bool> PiStage::onTarget() const {
  std::lock_guard lock(m_io);
  auto ont = queryAxesUm("ONT?");
  if (!ont) {
    return ont.error();
  }
  // queryAxesUm scaled the 0/1 flags by 1/units_per_um; only their sign matters.
  return std::all_of(ont->begin(), ont->end(), [](double v) { return v > 0.0; });
}

Status PiStage::doMoveAbsoluteUm(std::span<const double> target_um) {
  std::lock_guard lock(m_io);
  std::vector<double> vmax;
  for (const auto& a : m_axes) {
    vmax.push_back(a.max_velocity_um_s);
  }
  if (Status s = stopAfterRefusal(m_client->command("VEL " + axisArgs(vmax))); !s) {
    return s;
  }
  return stopAfterRefusal(m_client->command("MOV " + axisArgs(target_um)));
}

Status PiStage::doSetVelocityUmS(std::span<const double> v_um_s) {
  std::lock_guard lock(m_io);
  auto pos = queryAxesUm("POS?");
  if (!pos) {
    return pos.error();
  }
  std::vector<double> target(m_axes.size()), speed(m_axes.size());
  for (std::size_t i = 0; i < m_axes.size(); ++i) {
    target[i] = std::clamp((*pos)[i] + v_um_s[i] * m_lookahead_s, m_axes[i].min_um,
                           m_axes[i].max_um);  // the move stops at the travel limit
    // A zero velocity holds the current position; VEL 0 is refused by the controller.
    speed[i] = std::max(std::abs(v_um_s[i]), m_axes[i].min_increment_um);
  }
  if (Status s = check(m_client->commandNoCheck("VEL " + axisArgs(speed))); !s) {
    return s;
  }
  // One ERR? for both lines: a rejected VEL or MOV shows up here.
  return stopAfterRefusal(m_client->command("MOV " + axisArgs(target)));
}

Status PiStage::doStop() {
  std::lock_guard lock(m_io);
  if (Status s = m_client->sendChar(24); !s) {  // #24 StopAll: abrupt, sets error 10
    return check(s);
  }
  auto err = m_client->lastError();
  if (!err) {
    return check(err.error());
  }
  return (*err == 0 || *err == 10)
             ? Status()
             : makeError(gcsErrorCode(*err),
                         describe() + ": stop: controller error " + std::to_string(*err));
}

Status PiStage::doHalt() {
  std::lock_guard lock(m_io);
  Status s = m_client->command("HLT " + axisIds());
  return s.code() == ErrorCode::Cancelled ? Status() : check(s);  // error 10 is the halt itself
}

Status PiStage::doReference() {
  std::lock_guard lock(m_io);
  return referenceLocked();
}

Status PiStage::referenceLocked() {
  if (Status s = check(m_client->command("FRF " + axisIds())); !s) {
    return s;
  }
  // The controller is busy while referencing: poll #7 (0xB1 ready, 0xB0 busy), bounded.
  auto deadline = std::chrono::steady_clock::now() +
                  std::chrono::milliseconds(static_cast<int>(m_reference_timeout_s * 1000));
  for (;;) {
    auto ready = m_client->queryChar(7);
    if (!ready) {
      return check(ready.error());
    }
    if (!ready->empty() && static_cast<unsigned char>(ready->back()) == 0xB1) {
      break;
    }
    if (std::chrono::steady_clock::now() > deadline) {
      return makeError(ErrorCode::Timeout, describe() + ": reference move not done after " +
                                               formatNumber(m_reference_timeout_s) + " s");
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  auto frf = m_client->queryAxisValues("FRF? " + axisIds());
  if (!frf) {
    return check(frf.error());
  }
  m_referenced = std::all_of(m_ids.begin(), m_ids.end(), [&](const std::string& id) {
    return frf->count(id) && frf->at(id) == 1.0;
  });
  return m_referenced ? Status()
                      : makeError(ErrorCode::HardwareFault, describe() + ": referencing failed");
}

}  // namespace umanip::pigcs
