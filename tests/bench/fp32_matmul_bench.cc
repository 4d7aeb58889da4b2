// fp32 matmul kernels per shape class, one run (issue #29 item 3): for the
// issue's GEMM table and every Linear shape that tiny, small and base run at
// batch 1 and 16 (recorded from OneDnnMatmul's cache while the real model
// acts), the best CPU time of at::linear (OpenBLAS) against OneDnnMatmul's
// primitive on plain row-major memory, bias fused and bias added after,
// interleaved round by round. Primitive creation is timed on its own (a fresh
// cache's first call, wall time, less the steady call's best CPU time).
// Freed memory is kept for reuse, as gcvla_server does. Threads: libtorch's
// intra-op count (--intra_op_threads, the server's default 1); the JSON records
// what oneDNN's OpenMP runtime saw on the calling thread and on a fresh thread.
//
//   build/tests/bench/fp32_matmul_bench > docs/measured/fp32_matmul_<host>.json
#include <omp.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <thread>
#include <tuple>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/str_split.h"
#include "dnnl.hpp"
#include "models/allocator_tuning.h"
#include "models/compute_threads.h"
#include "models/init_package.h"
#include "models/nn/fp32_matmul.h"
#include "models/nn/onednn_matmul.h"
#include "models/synthetic_observation.h"
#include "models/torch_policy_model.h"

ABSL_FLAG(std::string, configs, "tiny,small,base", "models/configs/ names");
ABSL_FLAG(std::string, batch_sizes, "1,16", "batch sizes whose shapes count");
ABSL_FLAG(int, rounds, 7, "interleaved rounds per shape; the best counts");
ABSL_FLAG(double, min_round_s, 0.02, "CPU seconds per kernel per round");
ABSL_FLAG(int, intra_op_threads, 1, "libtorch intra-op threads");

namespace gcvla {
namespace {

struct Shape {
  int64_t m, k, n;
  bool bias;
  bool operator<(const Shape& o) const {
    return std::tie(m, k, n, bias) < std::tie(o.m, o.k, o.n, o.bias);
  }
};

double ProcessCpuSeconds() {
  timespec now = {};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &now);
  return static_cast<double>(now.tv_sec) +
         1e-9 * static_cast<double>(now.tv_nsec);
}

ModelConfig ReadConfig(const std::string& name) {
  std::ifstream in(std::string(GCVLA_SOURCE_DIR) + "/models/configs/" + name +
                   ".json");
  std::stringstream text;
  text << in.rdbuf();
  return ModelConfig::FromJson(text.str()).value();
}

// The (M, K, N, bias) of every Linear that `name` runs at each batch size,
// as OneDnnMatmul::Shared() caches them, each tagged where it was first seen
// (a shape an earlier config or batch already ran keeps that tag).
void RecordModelShapes(const std::string& name, const std::vector<int>& batches,
                       std::map<Shape, std::vector<std::string>>& seen) {
  const ModelConfig config = ReadConfig(name);
  const std::string dir = "/tmp/gcvla_fp32_matmul_bench_" + name;
  InitPackage(config, /*seed=*/0, dir).IgnoreError();  // Load reports it
  TorchPolicyModel::Options options;
  options.intra_op_threads = absl::GetFlag(FLAGS_intra_op_threads);
  std::unique_ptr<TorchPolicyModel> model =
      TorchPolicyModel::Load(dir, options).value();
  for (int batch : batches) {
    std::vector<ActInput> inputs;
    for (int i = 0; i < batch; ++i)
      inputs.push_back(SyntheticActInput(config, i));
    std::set<Shape> before;
    for (const OneDnnMatmul::CachedShape& c : OneDnnMatmul::Shared().Cached()) {
      before.insert({c.m, c.k, c.n, c.bias});
    }
    for (const auto& row : model->Act(inputs)) row.value();
    for (const OneDnnMatmul::CachedShape& c : OneDnnMatmul::Shared().Cached()) {
      const Shape shape = {c.m, c.k, c.n, c.bias};
      if (before.count(shape) == 0) {
        seen[shape].push_back(name + " batch " + std::to_string(batch));
      }
    }
  }
}

// Best CPU seconds per call of `run` over the rounds, each round at least
// min_round_s; the kernels of one shape take turns within each round.
template <typename... Runs>
std::vector<double> BestSeconds(Runs&&... runs) {
  std::vector<std::function<void()>> kernels = {runs...};
  std::vector<double> best(kernels.size(), 1e30);
  for (auto& k : kernels) k();  // warm
  const double min_s = absl::GetFlag(FLAGS_min_round_s);
  for (int r = 0; r < absl::GetFlag(FLAGS_rounds); ++r) {
    for (size_t i = 0; i < kernels.size(); ++i) {
      int calls = 0;
      const double start = ProcessCpuSeconds();
      double took = 0;
      do {
        kernels[i]();
        ++calls;
        took = ProcessCpuSeconds() - start;
      } while (took < min_s);
      best[i] = std::min(best[i], took / calls);
    }
  }
  return best;
}

nlohmann::json MeasureShape(const Shape& s) {
  c10::InferenceMode inference_mode;
  const at::Tensor x = at::randn({s.m, s.k});
  const at::Tensor w = at::randn({s.n, s.k});
  const at::Tensor b = s.bias ? at::randn({s.n}) : at::Tensor();
  std::unique_ptr<OneDnnMatmul> fresh = OneDnnMatmul::Create({}).value();
  const auto start = std::chrono::steady_clock::now();
  fresh->Linear(x, w, b);
  const double first_call_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start)
          .count();
  // Both allocate their result, as ApplyLinear's callers get it.
  const std::vector<double> best =
      BestSeconds([&] { at::linear(x, w, b); }, [&] { fresh->Linear(x, w, b); },
                  [&] {
                    at::Tensor y = fresh->Linear(x, w, at::Tensor());
                    if (s.bias) y.add_(b);
                  });
  const double flop = 2.0 * s.m * s.k * s.n;
  const double max_abs_diff =
      (fresh->Linear(x, w, b) - at::linear(x, w, b)).abs().max().item<double>();
  return {{"m", s.m},
          {"k", s.k},
          {"n", s.n},
          {"bias", s.bias},
          {"openblas_gflops", flop / best[0] * 1e-9},
          {"onednn_fused_bias_gflops", flop / best[1] * 1e-9},
          {"onednn_bias_after_gflops", flop / best[2] * 1e-9},
          {"onednn_over_openblas", best[0] / best[1]},
          {"openblas_us", best[0] * 1e6},
          {"onednn_us", best[1] * 1e6},
          {"first_call_us", first_call_s * 1e6},
          {"primitive_creation_us", (first_call_s - best[1]) * 1e6},
          {"onednn_implementation", fresh->Cached().front().implementation},
          {"max_abs_diff", max_abs_diff}};
}

// What oneDNN's OpenMP runtime sees: omp_get_max_threads on a thread the
// server would start (fresh std::thread) before and after one Linear call.
nlohmann::json ThreadingJson() {
  nlohmann::json out;
  std::thread([&] {
    out["fresh_thread_omp_max_threads_before"] = omp_get_max_threads();
    c10::InferenceMode inference_mode;
    OneDnnMatmul::Shared().Linear(at::randn({64, 64}), at::randn({64, 64}),
                                  at::Tensor());
    out["fresh_thread_omp_max_threads_after"] = omp_get_max_threads();
  }).join();
  out["main_thread_omp_max_threads"] = omp_get_max_threads();
  out["at_get_num_threads"] = at::get_num_threads();
  return out;
}

int Run() {
  SetComputeThreads(absl::GetFlag(FLAGS_intra_op_threads));
  if (SetFp32Matmul(Fp32Matmul::kOneDnn) != Fp32Matmul::kOneDnn) return 1;
  std::vector<int> batches;
  for (absl::string_view b :
       absl::StrSplit(absl::GetFlag(FLAGS_batch_sizes), ','))
    batches.push_back(std::stoi(std::string(b)));
  std::map<Shape, std::vector<std::string>> seen = {
      {{1024, 1024, 1024, true}, {"issue: the probe"}},
      {{380, 64, 192, true}, {"issue: tiny QKV, batch 1"}},
      {{6080, 64, 256, true}, {"issue: tiny MLP, batch 16"}},
      {{16000, 128, 512, true}, {"issue: small MLP, batch 16"}},
      {{950, 512, 2048, true}, {"issue: base MLP, batch 1"}},
      {{10, 384, 1536, true}, {"issue: base expert MLP, batch 1"}},
      {{160, 384, 1536, true}, {"issue: base expert MLP, batch 16"}}};
  for (absl::string_view name :
       absl::StrSplit(absl::GetFlag(FLAGS_configs), ','))
    RecordModelShapes(std::string(name), batches, seen);
  const nlohmann::json threading = ThreadingJson();
  nlohmann::json rows = nlohmann::json::array();
  for (const auto& [shape, where] : seen) {
    nlohmann::json row = MeasureShape(shape);
    row["first_seen_in"] = where;
    std::fprintf(stderr, "fp32_matmul_bench: %s\n", row.dump().c_str());
    rows.push_back(std::move(row));
  }
  const dnnl_version_t* v = dnnl_version();
  nlohmann::json out = {
      {"onednn_version", std::to_string(v->major) + "." +
                             std::to_string(v->minor) + "." +
                             std::to_string(v->patch)},
      {"onednn_cpu_runtime", v->cpu_runtime == DNNL_RUNTIME_OMP
                                 ? "OpenMP"
                                 : std::to_string(v->cpu_runtime)},
      {"onednn_effective_isa", static_cast<int>(dnnl::get_effective_cpu_isa())},
      {"onednn_wins_here_rule", OneDnnFp32MatmulWinsHere()},
      {"intra_op_threads", absl::GetFlag(FLAGS_intra_op_threads)},
      {"rounds", absl::GetFlag(FLAGS_rounds)},
      {"threading", threading},
      {"shapes", rows}};
  std::printf("%s\n", out.dump(2).c_str());
  return 0;
}

}  // namespace
}  // namespace gcvla

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  gcvla::KeepFreedMemoryForReuse();  // as gcvla_server does by default
  return gcvla::Run();
}
