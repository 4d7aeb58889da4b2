// inprocess_bench: TorchPolicyModel::Act called directly (no RPC, no decoding
// or resizing) at batch sizes 1..64 on SyntheticActInput observations, so that
// served numbers (gcvla_loadgen) can be read against what the model alone
// does, and achieved FLOP/s against a dense sgemm run in the same process
// under the same thread settings. Prints one JSON object on stdout:
//   {"config": str, "fingerprint": str, "intra_op_threads": int,
//    "flops_per_request": {"prefix": num, "gc_head": num, "flow_step": num,
//                          "flow_steps": int, "gcrf": num, "total": num},
//    "precisions": [str, ...],
//    "sgemm_probe_gflops": num,
//    "sgemm_probe": {"size": int, "before": {"best_gflops": num,
//                    "median_gflops": num}, "after": {...}},
//    "bf16_probe_gflops": num, "bf16_probe": {...}   (with bf16)
//    "isa_peak": {"widest_fp32_fma": str, "avx512_bf16": bool,
//                 "clock_ghz": num, "fma_pipes": int,
//                 "fp32_flop_per_cycle": int, "bf16_flop_per_cycle": int,
//                 "fp32_peak_gflops": num, "bf16_peak_gflops": num},
//    "results": [{"precision": str, "batch_size": int, "iterations": int,
//                 "mean_batch_ms": num, "p50_batch_ms": num,
//                 "p99_batch_ms": num, "requests_per_s": num,
//                 "us_per_request": num, "cpu_us_per_request": num,
//                 "gflops": num, "fraction_of_probe": num,
//                 "fraction_of_isa_peak": num}, ...],
//    "rtc": {"executed_steps": int, "delay_steps": int,
//            "max_guidance_weight": num, "rounds": int,
//            "rows_per_batch": int (0: all),
//            "prefix_trained_for_bench": bool,
//            "results": [{<the keys of a results row>, "mode": str,
//                         "rounds_us_per_request": [num, ...],
//                         "ratio_to_off": num, "cpu_ratio_to_off": num},
//                        ...]}}   (with --rtc_modes)
// flops_per_request: matmul FLOPs of one request (models/model_flops.h;
// gc_head is included in prefix). gflops = requests_per_s x total / 1e9.
// cpu_us_per_request: the process's CPU time over the same calls (steadier
// than wall time when other jobs share the cores).
// sgemm_probe_gflops: the best 1024^3 float32 matmul, over runs before and
// after the batches (tests/bench/sgemm_probe.h); bf16_probe_gflops the same
// in bf16; fraction_of_probe = gflops / the probe of the row's precision;
// fraction_of_isa_peak = gflops / (intra_op_threads or cores) x that
// precision's one-core peak (tests/bench/isa_peak.h).
// --precisions fp32,bf16 loads the package once per precision and measures
// each batch size in each precision in turn, so the ratios are same-run.
// rtc: tests/bench/rtc_rows.h, measured after the plain rows, which are the
// same with or without it. prefix_trained_for_bench: the package made from
// --config was marked trained for RTC_MODE_PREFIX (its weights are not; the
// cost is what these rows measure, not the answers).
// Run: build/tests/bench/inprocess_bench --config tiny (or --model_dir DIR);
// RTC rows: --batch_sizes= --rtc_modes off,guided,guided_hard,prefix.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "models/allocator_tuning.h"
#include "models/init_package.h"
#include "models/model_flops.h"
#include "models/nn/fp32_matmul.h"
#include "models/synthetic_observation.h"
#include "models/torch_policy_model.h"
#include "tests/bench/isa_peak.h"
#include "tests/bench/rtc_rows.h"
#include "tests/bench/sgemm_probe.h"

ABSL_FLAG(bool, keep_freed_memory, true,
          "glibc malloc tuning as gcvla_server applies it by default; false "
          "measures glibc's defaults");
ABSL_FLAG(std::string, model_dir, "", "package directory (overrides config)");
ABSL_FLAG(std::string, config, "tiny",
          "shipped config name; its package is written to /tmp once");
ABSL_FLAG(std::string, batch_sizes, "1,2,4,8,16,32,64",
          "comma-separated; empty: no plain rows");
ABSL_FLAG(std::string, rtc_modes, "",
          "comma-separated RTC modes (off, guided, guided_hard, prefix) for "
          "the rtc rows, off included as their reference; empty: none");
ABSL_FLAG(std::string, rtc_batch_sizes, "1,16", "batch sizes of the rtc rows");
ABSL_FLAG(int, rtc_executed_steps, 5, "s of the rtc rows");
ABSL_FLAG(int, rtc_delay_steps, 2, "d of the rtc rows");
ABSL_FLAG(double, rtc_max_guidance_weight, 0,
          "beta of the rtc rows; 0: the package default");
ABSL_FLAG(int, rtc_rows_per_batch, 0,
          "rows of each rtc batch in the mode, the rest off; 0: all");
ABSL_FLAG(int, rtc_rounds, 3,
          "alternating rounds over the modes; each mode's median is kept");
ABSL_FLAG(double, min_time_s, 1.0, "measured seconds per batch size");
ABSL_FLAG(int, min_iterations, 5,
          "measured Act calls per batch size, at least");
ABSL_FLAG(std::string, precisions, "fp32",
          "comma-separated: fp32, bf16 (--precision of gcvla_server)");
ABSL_FLAG(std::string, fp32_matmuls, "",
          "comma list of auto, openblas, onednn (--fp32_matmul): each batch "
          "size of an fp32 model measured under each in turn, same run; "
          "empty: auto only");
ABSL_FLAG(int, intra_op_threads, 1,
          "libtorch threads (0: one per core); the default is gcvla_server's");

namespace gcvla {
namespace {

std::vector<std::string> RtcModeNames() {
  const std::string modes = absl::GetFlag(FLAGS_rtc_modes);
  if (modes.empty()) return {};
  return absl::StrSplit(modes, ',');
}

bool WantsPrefixRows() {
  const std::vector<std::string> modes = RtcModeNames();
  return std::find(modes.begin(), modes.end(), "prefix") != modes.end();
}

// With prefix rows, the package made from --config says it was trained for
// RTC_MODE_PREFIX (up to d = H / 2), so that the mode runs at all.
absl::StatusOr<std::string> PackageDir() {
  const std::string dir = absl::GetFlag(FLAGS_model_dir);
  if (!dir.empty()) return dir;
  const std::string name = absl::GetFlag(FLAGS_config);
  std::ifstream in(std::string(GCVLA_SOURCE_DIR) + "/models/configs/" + name +
                   ".json");
  std::stringstream text;
  text << in.rdbuf();
  absl::StatusOr<ModelConfig> config = ModelConfig::FromJson(text.str());
  if (!config.ok()) return config.status();
  std::string out = "/tmp/gcvla_inprocess_bench_" + name;
  if (WantsPrefixRows()) {
    RtcConfig rtc = config->rtc_settings();
    rtc.prefix_trained = true;
    rtc.prefix_max_delay_steps = config->action_horizon / 2;
    config->rtc = rtc;
    out += "_rtc_prefix";
  }
  if (absl::Status s = InitPackage(*config, /*seed=*/0, out); !s.ok()) {
    return s;
  }
  return out;
}

std::vector<ActInput> Inputs(const ModelConfig& config, int batch) {
  std::vector<ActInput> inputs;
  for (int i = 0; i < batch; ++i) {
    ActInput in = SyntheticActInput(config, i % 8);  // as loadgen: 8 frames
    in.options.seed = i;
    inputs.push_back(std::move(in));
  }
  return inputs;
}

double Percentile(std::vector<double> sorted_ms, double percent) {
  std::sort(sorted_ms.begin(), sorted_ms.end());
  const size_t rank = std::clamp<size_t>(
      static_cast<size_t>(std::ceil(percent / 100.0 * sorted_ms.size())), 1,
      sorted_ms.size());
  return sorted_ms[rank - 1];  // nearest rank, as gcvla_loadgen
}

// One Act() call; aborts (via StatusOr::value) if any row fails.
void ActAll(PolicyModel& model, const std::vector<ActInput>& inputs) {
  for (const absl::StatusOr<ActResult>& row : model.Act(inputs)) row.value();
}

// CPU time of the whole process: on a VM shared with other jobs it moves
// less than wall time (one libtorch and one OpenBLAS thread do the work).
double ProcessCpuSeconds() {
  timespec now = {};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &now);
  return static_cast<double>(now.tv_sec) +
         1e-9 * static_cast<double>(now.tv_nsec);
}

nlohmann::json MeasureInputs(PolicyModel& model,
                             const std::vector<ActInput>& inputs,
                             double flops_per_request) {
  const int batch = static_cast<int>(inputs.size());
  for (int i = 0; i < 2; ++i) ActAll(model, inputs);  // warm-up
  std::vector<double> batch_ms;
  double total_s = 0;
  const double cpu_start_s = ProcessCpuSeconds();
  const double min_time_s = absl::GetFlag(FLAGS_min_time_s);
  const int min_iterations = absl::GetFlag(FLAGS_min_iterations);
  while (total_s < min_time_s ||
         static_cast<int>(batch_ms.size()) < min_iterations) {
    const auto start = std::chrono::steady_clock::now();
    ActAll(model, inputs);
    const std::chrono::duration<double> took =
        std::chrono::steady_clock::now() - start;
    total_s += took.count();
    batch_ms.push_back(took.count() * 1e3);
  }
  const double cpu_s = ProcessCpuSeconds() - cpu_start_s;
  const double n = static_cast<double>(batch_ms.size());
  const double requests_per_s = n * batch / total_s;
  return {{"batch_size", batch},
          {"iterations", batch_ms.size()},
          {"mean_batch_ms", total_s * 1e3 / n},
          {"p50_batch_ms", Percentile(batch_ms, 50)},
          {"p99_batch_ms", Percentile(batch_ms, 99)},
          {"requests_per_s", requests_per_s},
          {"us_per_request", total_s * 1e6 / (n * batch)},
          {"cpu_us_per_request", cpu_s * 1e6 / (n * batch)},
          {"gflops", requests_per_s * flops_per_request * 1e-9}};
}

nlohmann::json MeasureBatch(PolicyModel& model, int batch,
                            double flops_per_request) {
  return MeasureInputs(model, Inputs(model.config(), batch), flops_per_request);
}

absl::StatusOr<std::vector<int>> BatchSizes(const std::string& text,
                                            const char* flag) {
  std::vector<int> batches;
  if (text.empty()) return batches;
  for (absl::string_view part : absl::StrSplit(text, ',')) {
    int b = 0;
    if (!absl::SimpleAtoi(part, &b) || b < 1) {
      return absl::InvalidArgumentError(
          absl::StrCat(flag, ": bad batch size \"", part, "\""));
    }
    batches.push_back(b);
  }
  return batches;
}

// The rtc rows (tests/bench/rtc_rows.h); their gflops would count the
// plain request's FLOPs only, so they have none.
nlohmann::json RtcJson(PolicyModel& model, const std::vector<int>& batches,
                       double flops_per_request) {
  RtcBenchOptions options;
  options.modes = RtcModeNames();
  options.batch_sizes = batches;
  options.executed_steps = absl::GetFlag(FLAGS_rtc_executed_steps);
  options.delay_steps = absl::GetFlag(FLAGS_rtc_delay_steps);
  options.max_guidance_weight =
      static_cast<float>(absl::GetFlag(FLAGS_rtc_max_guidance_weight));
  options.rounds = std::max(1, absl::GetFlag(FLAGS_rtc_rounds));
  options.rows_per_batch = absl::GetFlag(FLAGS_rtc_rows_per_batch);
  nlohmann::json rows = MeasureRtcRows(
      model, options, [&](int batch) { return Inputs(model.config(), batch); },
      [&](const std::vector<ActInput>& inputs) {
        nlohmann::json row = MeasureInputs(model, inputs, flops_per_request);
        row.erase("gflops");
        return row;
      });
  return {{"executed_steps", options.executed_steps},
          {"delay_steps", options.delay_steps},
          {"max_guidance_weight", options.max_guidance_weight},
          {"rounds", options.rounds},
          {"rows_per_batch", options.rows_per_batch},
          {"prefix_trained_for_bench",
           WantsPrefixRows() && absl::GetFlag(FLAGS_model_dir).empty()},
          {"results", std::move(rows)}};
}

nlohmann::json FlopsJson(const RequestFlops& flops) {
  return {{"prefix", flops.prefix},       {"gc_head", flops.gc_head},
          {"flow_step", flops.flow_step}, {"flow_steps", flops.flow_steps},
          {"gcrf", flops.gcrf},           {"total", flops.total()}};
}

nlohmann::json ProbeJson(const SgemmProbeResult& probe) {
  return {{"best_gflops", probe.best_gflops},
          {"median_gflops", probe.median_gflops}};
}

absl::StatusOr<std::vector<Precision>> Precisions() {
  std::vector<Precision> precisions;
  for (absl::string_view name :
       absl::StrSplit(absl::GetFlag(FLAGS_precisions), ',')) {
    absl::StatusOr<Precision> p = ParsePrecision(name);
    if (!p.ok()) return p.status();
    precisions.push_back(*p);
  }
  return precisions;
}

nlohmann::json IsaPeakJson(const IsaPeak& peak) {
  return {{"widest_fp32_fma", peak.widest_fp32_fma},
          {"avx512_bf16", peak.avx512_bf16},
          {"clock_ghz", peak.clock_ghz},
          {"fma_pipes", kFmaPipes},
          {"fp32_flop_per_cycle", peak.fp32_flop_per_cycle},
          {"bf16_flop_per_cycle", peak.bf16_flop_per_cycle},
          {"fp32_peak_gflops", peak.fp32_peak_gflops},
          {"bf16_peak_gflops", peak.bf16_peak_gflops}};
}

// The probe of one precision, best of runs before and after the batches.
struct Probe {
  SgemmProbeResult before, after;
  double best() const {
    return std::max(before.best_gflops, after.best_gflops);
  }
  nlohmann::json Json(int size) const {
    return {{"size", size},
            {"before", ProbeJson(before)},
            {"after", ProbeJson(after)}};
  }
};

absl::StatusOr<std::vector<Fp32Matmul>> Fp32Matmuls() {
  std::vector<Fp32Matmul> kernels;
  const std::string text = absl::GetFlag(FLAGS_fp32_matmuls);
  if (text.empty()) return std::vector<Fp32Matmul>{Fp32Matmul::kAuto};
  for (absl::string_view part : absl::StrSplit(text, ',')) {
    absl::StatusOr<Fp32Matmul> kernel = ParseFp32Matmul(part);
    if (!kernel.ok()) return kernel.status();
    kernels.push_back(*kernel);
  }
  return kernels;
}

absl::StatusOr<std::vector<std::unique_ptr<TorchPolicyModel>>> LoadModels(
    const std::vector<Precision>& precisions) {
  absl::StatusOr<std::string> dir = PackageDir();
  if (!dir.ok()) return dir.status();
  std::vector<std::unique_ptr<TorchPolicyModel>> models;
  for (Precision precision : precisions) {
    TorchPolicyModel::Options options;
    options.intra_op_threads = absl::GetFlag(FLAGS_intra_op_threads);
    options.precision = precision;
    absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
        TorchPolicyModel::Load(*dir, options);
    if (!model.ok()) return model.status();
    models.push_back(*std::move(model));
  }
  return models;
}

// Each row's fractions of its precision's probe and ISA peak.
void AddFractions(const Probe& fp32, const Probe& bf16, const IsaPeak& peak,
                  nlohmann::json& results) {
  const int threads = absl::GetFlag(FLAGS_intra_op_threads);
  const double cores =
      threads > 0 ? threads : std::thread::hardware_concurrency();
  for (nlohmann::json& r : results) {
    const bool is_bf16 = r["precision"] == "bf16";
    const double gflops = r["gflops"].get<double>();
    r["fraction_of_probe"] = gflops / (is_bf16 ? bf16.best() : fp32.best());
    const double core_peak =
        is_bf16 ? peak.bf16_peak_gflops : peak.fp32_peak_gflops;
    if (core_peak > 0) r["fraction_of_isa_peak"] = gflops / (cores * core_peak);
  }
}

int Run() {
  absl::StatusOr<std::vector<int>> batches =
      BatchSizes(absl::GetFlag(FLAGS_batch_sizes), "--batch_sizes");
  absl::StatusOr<std::vector<int>> rtc_batches =
      BatchSizes(absl::GetFlag(FLAGS_rtc_batch_sizes), "--rtc_batch_sizes");
  absl::StatusOr<std::vector<Precision>> precisions = Precisions();
  absl::StatusOr<std::vector<Fp32Matmul>> kernels = Fp32Matmuls();
  absl::Status flags = !batches.ok()      ? batches.status()
                       : !precisions.ok() ? precisions.status()
                       : !kernels.ok()    ? kernels.status()
                                          : rtc_batches.status();
  for (const std::string& mode : RtcModeNames()) {
    if (flags.ok()) flags = RtcModeFromName(mode).status();
  }
  if (!flags.ok()) {
    std::fprintf(stderr, "inprocess_bench: %s\n", flags.ToString().c_str());
    return 2;
  }
  absl::StatusOr<std::vector<std::unique_ptr<TorchPolicyModel>>> models =
      LoadModels(*precisions);
  if (!models.ok()) {
    std::fprintf(stderr, "inprocess_bench: %s\n",
                 models.status().ToString().c_str());
    return 1;
  }
  TorchPolicyModel& first = *models->front();
  const bool with_bf16 =
      std::count(precisions->begin(), precisions->end(), Precision::kBf16) > 0;
  const RequestFlops flops = CountRequestFlops(first.config());
  // Probed on both sides of the batches: the machine is shared, and the
  // best of the two is the ceiling this run could have reached.
  const SgemmProbeOptions fp32_options;
  SgemmProbeOptions bf16_options;
  bf16_options.dtype = at::kBFloat16;
  Probe fp32, bf16;
  fp32.before = MeasureSgemm(fp32_options);
  if (with_bf16) bf16.before = MeasureSgemm(bf16_options);
  const IsaPeak peak = MeasureIsaPeak();
  nlohmann::json results = nlohmann::json::array();
  for (int b : *batches) {
    for (size_t p = 0; p < models->size(); ++p) {
      const bool fp32 = (*precisions)[p] == Precision::kFp32;
      for (Fp32Matmul kernel : *kernels) {
        if (!fp32 && kernel != kernels->front()) continue;  // no fp32 matmul
        nlohmann::json row = {
            {"precision", std::string(PrecisionName((*precisions)[p]))}};
        if (fp32) {
          row["fp32_matmul"] =
              std::string(Fp32MatmulName(SetFp32Matmul(kernel)));
        }
        row.update(MeasureBatch(*(*models)[p], b, flops.total()));
        results.push_back(std::move(row));
        std::fprintf(stderr, "inprocess_bench: %s\n",
                     results.back().dump().c_str());
      }
    }
  }
  SetFp32Matmul(Fp32Matmul::kAuto);
  nlohmann::json rtc = nullptr;
  if (!RtcModeNames().empty()) {
    rtc = RtcJson(first, *rtc_batches, flops.total());
  }
  fp32.after = MeasureSgemm(fp32_options);
  if (with_bf16) bf16.after = MeasureSgemm(bf16_options);
  AddFractions(fp32, bf16, peak, results);
  nlohmann::json precision_names = nlohmann::json::array();
  for (Precision p : *precisions) precision_names.push_back(PrecisionName(p));
  nlohmann::json out = {
      {"config", first.config().name},
      {"fingerprint", first.fingerprint()},
      {"intra_op_threads", absl::GetFlag(FLAGS_intra_op_threads)},
      {"precisions", precision_names},
      {"flops_per_request", FlopsJson(flops)},
      {"sgemm_probe_gflops", fp32.best()},
      {"sgemm_probe", fp32.Json(fp32_options.size)},
      {"isa_peak", IsaPeakJson(peak)},
      {"results", results}};
  if (with_bf16) {
    out["bf16_probe_gflops"] = bf16.best();
    out["bf16_probe"] = bf16.Json(bf16_options.size);
  }
  if (!rtc.is_null()) out["rtc"] = std::move(rtc);
  std::printf("%s\n", out.dump(2).c_str());
  return 0;
}

}  // namespace
}  // namespace gcvla

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  // As gcvla_server does by default, so the baseline compares.
  if (absl::GetFlag(FLAGS_keep_freed_memory)) gcvla::KeepFreedMemoryForReuse();
  return gcvla::Run();
}
