// inprocess_bench: TorchPolicyModel::Act called directly (no RPC, no decoding
// or resizing) at batch sizes 1..64 on SyntheticActInput observations, so that
// served numbers (gcvla_loadgen) can be read against what the model alone
// does, and achieved FLOP/s against a dense sgemm run in the same process
// under the same thread settings. Prints one JSON object on stdout:
//   {"config": str, "fingerprint": str, "intra_op_threads": int,
//    "flops_per_request": {"prefix": num, "gc_head": num, "flow_step": num,
//                          "flow_steps": int, "gcrf": num, "total": num},
//    "sgemm_probe_gflops": num,
//    "sgemm_probe": {"size": int, "before": {"best_gflops": num,
//                    "median_gflops": num}, "after": {...}},
//    "results": [{"batch_size": int, "iterations": int,
//                 "mean_batch_ms": num, "p50_batch_ms": num,
//                 "p99_batch_ms": num, "requests_per_s": num,
//                 "us_per_request": num, "gflops": num,
//                 "fraction_of_probe": num}, ...]}
// flops_per_request: matmul FLOPs of one request (models/model_flops.h;
// gc_head is included in prefix). gflops = requests_per_s x total / 1e9.
// sgemm_probe_gflops: the best 1024^3 float32 matmul, over runs before and
// after the batches (tests/bench/sgemm_probe.h); fraction_of_probe = gflops
// / sgemm_probe_gflops.
// Run: build/tests/bench/inprocess_bench --config tiny (or --model_dir DIR).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "models/allocator_tuning.h"
#include "models/init_package.h"
#include "models/model_flops.h"
#include "models/synthetic_observation.h"
#include "models/torch_policy_model.h"
#include "tests/bench/sgemm_probe.h"

ABSL_FLAG(bool, keep_freed_memory, true,
          "glibc malloc tuning as gcvla_server applies it by default; false "
          "measures glibc's defaults");
ABSL_FLAG(std::string, model_dir, "", "package directory (overrides config)");
ABSL_FLAG(std::string, config, "tiny",
          "shipped config name; its package is written to /tmp once");
ABSL_FLAG(std::string, batch_sizes, "1,2,4,8,16,32,64", "comma-separated");
ABSL_FLAG(double, min_time_s, 1.0, "measured seconds per batch size");
ABSL_FLAG(int, min_iterations, 5,
          "measured Act calls per batch size, at least");
ABSL_FLAG(int, intra_op_threads, 1,
          "libtorch threads (0: one per core); the default is gcvla_server's");

namespace gcvla {
namespace {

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
  const std::string out = "/tmp/gcvla_inprocess_bench_" + name;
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

nlohmann::json MeasureBatch(PolicyModel& model, int batch,
                            double flops_per_request) {
  const std::vector<ActInput> inputs = Inputs(model.config(), batch);
  for (int i = 0; i < 2; ++i) ActAll(model, inputs);  // warm-up
  std::vector<double> batch_ms;
  double total_s = 0;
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
  const double n = static_cast<double>(batch_ms.size());
  const double requests_per_s = n * batch / total_s;
  return {{"batch_size", batch},
          {"iterations", batch_ms.size()},
          {"mean_batch_ms", total_s * 1e3 / n},
          {"p50_batch_ms", Percentile(batch_ms, 50)},
          {"p99_batch_ms", Percentile(batch_ms, 99)},
          {"requests_per_s", requests_per_s},
          {"us_per_request", total_s * 1e6 / (n * batch)},
          {"gflops", requests_per_s * flops_per_request * 1e-9}};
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

int Run() {
  std::vector<int> batches;
  for (absl::string_view part :
       absl::StrSplit(absl::GetFlag(FLAGS_batch_sizes), ',')) {
    int b = 0;
    if (!absl::SimpleAtoi(part, &b) || b < 1) {
      std::fprintf(stderr, "inprocess_bench: bad batch size \"%s\"\n",
                   std::string(part).c_str());
      return 2;
    }
    batches.push_back(b);
  }
  absl::StatusOr<std::string> dir = PackageDir();
  TorchPolicyModel::Options options;
  options.intra_op_threads = absl::GetFlag(FLAGS_intra_op_threads);
  absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
      dir.ok()
          ? TorchPolicyModel::Load(*dir, options)
          : absl::StatusOr<std::unique_ptr<TorchPolicyModel>>(dir.status());
  if (!model.ok()) {
    std::fprintf(stderr, "inprocess_bench: %s\n",
                 model.status().ToString().c_str());
    return 1;
  }
  const RequestFlops flops = CountRequestFlops((*model)->config());
  // Probed on both sides of the batches: the machine is shared, and the
  // best of the two is the ceiling this run could have reached.
  const SgemmProbeOptions probe_options;
  const SgemmProbeResult before = MeasureSgemm(probe_options);
  nlohmann::json results = nlohmann::json::array();
  for (int b : batches) {
    results.push_back(MeasureBatch(**model, b, flops.total()));
    std::fprintf(stderr, "inprocess_bench: %s\n",
                 results.back().dump().c_str());
  }
  const SgemmProbeResult after = MeasureSgemm(probe_options);
  const double probe_gflops = std::max(before.best_gflops, after.best_gflops);
  for (nlohmann::json& r : results) {
    r["fraction_of_probe"] = r["gflops"].get<double>() / probe_gflops;
  }
  const nlohmann::json out = {{"config", (*model)->config().name},
                              {"fingerprint", (*model)->fingerprint()},
                              {"intra_op_threads", options.intra_op_threads},
                              {"flops_per_request", FlopsJson(flops)},
                              {"sgemm_probe_gflops", probe_gflops},
                              {"sgemm_probe",
                               {{"size", probe_options.size},
                                {"before", ProbeJson(before)},
                                {"after", ProbeJson(after)}}},
                              {"results", results}};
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
