// SPDX-License-Identifier: GPL-3.0-or-later
// identify-plant (issue 11): the figures of the simulated stage that no datasheet gives (the
// acceleration of the controller's inner loop, its servo lag) and the image scale of the thesis's
// servo experiments, identified from the thesis's own result: its optimal law (3.7) with its own
// Q and L at 30 Hz, run on candidate plants (servo-step, controller=optimal, at 1x and 4x), must
// settle as it did on the thesis's bench (table 5.1: 0.80 s at 1x, 0.45 s at 4x, 50 px steps).
// Every candidate of the grid is a full servo-step run on the simulated workstation with the
// candidate's figures patched into the config; the one whose worse relative settling error is the
// least is reported, with every row, so the fit can be read and repeated.
#include <cmath>
#include <limits>
#include <sstream>

#include "app/experiments/ServoExperiments.h"
#include "devices/api/Checks.h"

namespace umanip {

namespace {

/// Table 5.1's settling times (s) of the thesis's law, 50 px steps: the data fitted.
constexpr double kThesis1xS = 0.80;
constexpr double kThesis4xS = 0.45;

Expected<std::vector<double>> numberList(const std::string& name, const std::string& text) {
  std::vector<double> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    try {
      std::size_t used = 0;
      const double x = std::stod(item, &used);
      if (used != item.size() || !std::isfinite(x) || x < 0.0) {
        throw std::invalid_argument(item);
      }
      out.push_back(x);
    } catch (const std::exception&) {
      return makeError(ErrorCode::InvalidArgument,
                       name + "=" + text + ": '" + item + "' is not a non-negative number");
    }
  }
  if (out.empty()) {
    return makeError(ErrorCode::InvalidArgument, name + " is empty");
  }
  return out;
}

Expected<ExperimentOutcome> runIdentify(ExperimentContext& ctx) {
  auto accels = numberList("accel_um_s2", ctx.params.text("accel_um_s2"));
  auto lags = numberList("lag_s", ctx.params.text("lag_s"));
  auto scales = numberList("servo_px", ctx.params.text("servo_px"));
  for (auto* l : {&accels, &lags, &scales}) {
    if (!*l) {
      return l->error();
    }
  }
  const std::string tool = ctx.params.text("tool");
  const std::string axis = ctx.params.text("axis");
  const std::size_t n = accels->size() * lags->size() * scales->size();
  std::size_t done = 0;
  nlohmann::json rows = nlohmann::json::array();
  double best_score = std::numeric_limits<double>::infinity();
  nlohmann::json best;
  for (double a : *accels) {
    for (double lag : *lags) {
      for (double k : *scales) {
        nlohmann::json config = ctx.config;
        config["sim"]["stage_defaults"]["acceleration_um_s2"] = a;
        config["sim"]["stage_defaults"]["servo_lag_s"] = lag;
        if (ctx.params.flag("tick_on_frame")) {
          config["session"]["tick_on_frame"] = true;
        }
        nlohmann::json row = {{"acceleration_um_s2", a}, {"servo_lag_s", lag}, {"servo_px", k}};
        double score = 0.0;
        for (const auto& [zoom, thesis_s] :
             {std::pair<double, double>{1.0, kThesis1xS}, {4.0, kThesis4xS}}) {
          auto params = parseParams(servoStepParams(),
                                    {"zoom=" + formatNumber(zoom), "controller=optimal",
                                     "tool=" + tool, "axis=" + axis, "servo_px=" + formatNumber(k),
                                     "band_px=" + formatNumber(ctx.params.number("band_px")),
                                     "q1=" + formatNumber(ctx.params.number("q1")),
                                     "q2=" + formatNumber(ctx.params.number("q2")),
                                     "l1=" + formatNumber(ctx.params.number("l1")),
                                     "l2=" + formatNumber(ctx.params.number("l2"))});
          if (!params) {
            return params.error();
          }
          ExperimentContext sub{config, ctx.seed, *params, nullptr,
                                [&](double f, const std::string&) {
                                  ctx.progress((double(done) + f) / double(2 * n), "candidate");
                                }};
          auto r = runServoStepExperiment(sub);
          ++done;
          if (!r) {
            return r.error().withContext(
                "identify-plant: a=" + formatNumber(a) + " lag=" + formatNumber(lag) +
                " servo_px=" + formatNumber(k) + " zoom=" + formatNumber(zoom));
          }
          const std::string z = zoom == 1.0 ? "1x" : "4x";
          const nlohmann::json& m = r->metrics;
          row["settling_" + z + "_s"] = m["settling_time_s"];
          row["accuracy_" + z + "_um"] = m["accuracy_um"];
          row["precision_" + z + "_um"] = m["precision_um"];
          row["overshoot_" + z + "_px"] = m["overshoot_px"];
          score =
              m["settling_time_s"].is_number()
                  ? std::max(score, std::abs(m["settling_time_s"].get<double>() / thesis_s - 1.0))
                  : std::numeric_limits<double>::infinity();
        }
        row["worst_relative_error"] = std::isfinite(score) ? nlohmann::json(score) : nullptr;
        rows.push_back(row);
        if (score < best_score) {
          best_score = score;
          best = row;
        }
      }
    }
  }
  ExperimentOutcome out;
  out.metrics = {
      {"best", best.is_null() ? nlohmann::json() : best},
      {"worst_relative_error", std::isfinite(best_score) ? nlohmann::json(best_score) : nullptr},
      {"thesis_settling_s", {{"1x", kThesis1xS}, {"4x", kThesis4xS}}}};
  out.ground_truth = {{"candidates", rows}, {"tool", tool}, {"axis", axis}};
  // The tolerance: the thesis's method within 30 % of the thesis's figures.
  out.passed = best_score <= 0.3;
  ctx.progress(1.0, "done");
  return out;
}

}  // namespace

void registerIdentifyExperiment(ExperimentRegistry& registry) {
  Experiment e;
  e.name = "identify-plant";
  e.summary =
      "fit the stage's acceleration and servo lag and the servo image's scale so that the "
      "thesis's law (3.7) settles as in table 5.1 (a grid of servo-step runs)";
  e.params = {
      {"accel_um_s2",
       ParamType::Text,
       "10000,50000,100000,200000",
       0,
       0,
       {},
       "um/s^2",
       "candidate accelerations of the stages' inner loop (comma separated)"},
      {"lag_s",
       ParamType::Text,
       "0.005",
       0,
       0,
       {},
       "s",
       "candidate servo lags of the inner loop (comma separated)"},
      {"servo_px",
       ParamType::Text,
       "3.8,4.26,4.7",
       0,
       0,
       {},
       "px",
       "candidate sizes of the thesis's servo-image pixel in fine pixels (comma separated)"},
      {"tool",
       ParamType::Text,
       "gripper",
       0,
       0,
       {"probe", "gripper"},
       "",
       "what is servoed (the thesis: the gripper opening's centre)"},
      {"axis", ParamType::Text, "x", 0, 0, {"x", "y"}, "", "step direction"},
      {"band_px",
       ParamType::Number,
       2.5,
       0.01,
       100.0,
       {},
       "px",
       "settling band in servo-image pixels (2.5: 5 % of the 50 px step)"},
      {"tick_on_frame",
       ParamType::Bool,
       true,
       0,
       0,
       {},
       "",
       "the loop ticks on the servo frame's arrival, as a bench's loop that waits on its "
       "camera (session.tick_on_frame)"},
      {"q1", ParamType::Number, 0.9, 1e-6, 1e6, {}, "", "Q's first entry (thesis 0.9)"},
      {"q2", ParamType::Number, 0.9, 1e-6, 1e6, {}, "", "Q's second entry (thesis 0.9)"},
      {"l1", ParamType::Number, 0.025, 1e-9, 1e6, {}, "px^2/um^2", "L's x entry (thesis 0.025)"},
      {"l2", ParamType::Number, 0.05, 1e-9, 1e6, {}, "px^2/um^2", "L's y entry (thesis 0.05)"}};
  e.run = runIdentify;
  (void)registry.add(std::move(e));
}

}  // namespace umanip
