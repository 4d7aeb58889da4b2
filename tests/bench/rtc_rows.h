// The real-time chunking rows of inprocess_bench: every row of a batch (or
// its first rtc_rows_per_batch, the rest with RTC off) in one RTC mode
// (off, guided, guided_hard, prefix), each row at the second
// step of its episode (its history is the answer of a first Act, so RTC is
// applied), timed as the plain rows are. The modes alternate over rounds
// and each mode's median round is kept, so a shared VM's drift lands on all
// of them alike; ratio_to_off divides by mode off in the same run.
// Single-threaded; used by inprocess_bench.cc only.
#ifndef GCVLA_TESTS_BENCH_RTC_ROWS_H_
#define GCVLA_TESTS_BENCH_RTC_ROWS_H_

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "models/policy_model.h"

namespace gcvla {

struct RtcBenchOptions {
  std::vector<std::string> modes;  // names as on the wire, "off" first
  std::vector<int> batch_sizes;
  int executed_steps = 5;         // s
  int delay_steps = 2;            // d
  float max_guidance_weight = 0;  // beta; 0: the package default
  int rounds = 3;                 // alternations over the modes
  // Rows of each batch in the mode, the others off; 0: all (a mixed batch
  // shows what one guided row costs its batch mates).
  int rows_per_batch = 0;
};

// Whether row `i` of a batch runs the mode (else RTC off).
inline bool RowInMode(const RtcBenchOptions& options, size_t i) {
  return options.rows_per_batch <= 0 ||
         i < static_cast<size_t>(options.rows_per_batch);
}

inline absl::StatusOr<RtcMode> RtcModeFromName(const std::string& name) {
  static const std::map<std::string, RtcMode> kModes = {
      {"off", RtcMode::kOff},
      {"guided", RtcMode::kGuided},
      {"guided_hard", RtcMode::kGuidedHard},
      {"prefix", RtcMode::kPrefix}};
  const auto it = kModes.find(name);
  if (it == kModes.end()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--rtc_modes: unknown mode \"", name,
                     "\"; expected off, guided, guided_hard or prefix"));
  }
  return it->second;
}

// `inputs` as the second step of their episodes, in `mode`: each row's
// history is what a first Act answered it.
inline std::vector<ActInput> SecondStepInputs(PolicyModel& model,
                                              std::vector<ActInput> inputs,
                                              RtcMode mode,
                                              const RtcBenchOptions& options) {
  std::vector<absl::StatusOr<ActResult>> first = model.Act(inputs);
  for (size_t i = 0; i < inputs.size(); ++i) {
    inputs[i].history = first[i].value().next_history;
    inputs[i].options.rtc.mode = RowInMode(options, i) ? mode : RtcMode::kOff;
    inputs[i].options.rtc.executed_steps = options.executed_steps;
    inputs[i].options.rtc.delay_steps = options.delay_steps;
    inputs[i].options.rtc.max_guidance_weight = options.max_guidance_weight;
  }
  return inputs;
}

// measure(inputs) -> one plain row's JSON (us_per_request and
// cpu_us_per_request among its keys); "off" must come first in the modes
// for the ratios.
// Returns the rows, mode by mode within each batch size, each with "mode",
// "rounds_us_per_request", "ratio_to_off" (us_per_request over off's) and
// "cpu_ratio_to_off" (the same for cpu_us_per_request) added; every answer is
// checked to say RTC was applied exactly where the row's mode is not off.
template <typename Inputs, typename Measure>
nlohmann::json MeasureRtcRows(PolicyModel& model,
                              const RtcBenchOptions& options,
                              const Inputs& make_inputs,
                              const Measure& measure) {
  nlohmann::json rows = nlohmann::json::array();
  for (int batch : options.batch_sizes) {
    std::vector<std::vector<ActInput>> inputs;
    for (const std::string& name : options.modes) {
      const RtcMode mode = RtcModeFromName(name).value();
      inputs.push_back(
          SecondStepInputs(model, make_inputs(batch), mode, options));
      const std::vector<absl::StatusOr<ActResult>> answers =
          model.Act(inputs.back());
      for (size_t i = 0; i < answers.size(); ++i) {
        const bool expected = mode != RtcMode::kOff && RowInMode(options, i);
        if (answers[i].value().rtc.applied != expected) {
          std::fprintf(stderr, "inprocess_bench: %s row not applied\n",
                       name.c_str());
          std::exit(1);
        }
      }
    }
    std::vector<std::vector<nlohmann::json>> rounds(options.modes.size());
    for (int round = 0; round < options.rounds; ++round) {
      for (size_t m = 0; m < options.modes.size(); ++m) {
        rounds[m].push_back(measure(inputs[m]));
      }
    }
    double off_us = 0, off_cpu_us = 0;
    for (size_t m = 0; m < options.modes.size(); ++m) {
      std::vector<nlohmann::json> r = rounds[m];
      std::sort(r.begin(), r.end(), [](const auto& a, const auto& b) {
        return a["us_per_request"] < b["us_per_request"];
      });
      nlohmann::json row = r[r.size() / 2];  // the median round
      std::vector<double> cpu;
      for (const nlohmann::json& one : r)
        cpu.push_back(one["cpu_us_per_request"]);
      std::sort(cpu.begin(), cpu.end());
      row["cpu_us_per_request"] = cpu[cpu.size() / 2];  // its own median
      row["mode"] = options.modes[m];
      row["rounds_us_per_request"] = nlohmann::json::array();
      for (const nlohmann::json& one : rounds[m]) {
        row["rounds_us_per_request"].push_back(one["us_per_request"]);
      }
      const double us = row["us_per_request"].get<double>();
      const double cpu_us = row["cpu_us_per_request"].get<double>();
      if (options.modes[m] == "off") {
        off_us = us;
        off_cpu_us = cpu_us;
      }
      row["ratio_to_off"] = off_us > 0 ? nlohmann::json(us / off_us) : nullptr;
      row["cpu_ratio_to_off"] =
          off_cpu_us > 0 ? nlohmann::json(cpu_us / off_cpu_us) : nullptr;
      std::fprintf(stderr, "inprocess_bench: rtc %s\n", row.dump().c_str());
      rows.push_back(std::move(row));
    }
  }
  return rows;
}

}  // namespace gcvla

#endif  // GCVLA_TESTS_BENCH_RTC_ROWS_H_
