// SgemmProbe: what one dense float32 GEMM achieves in this process, under
// the libtorch thread settings already in force, as the FLOP ceiling that a
// benchmark's achieved GFLOP/s is read against (model work is many small
// GEMMs, so its fraction of this probe is the headroom left). Header-only,
// shared by model_bench and inprocess_bench. Call it from the benchmark's
// own thread after the model is loaded (TorchPolicyModel::Load applies
// intra_op_threads). Not thread-safe against a concurrent benchmark: it
// would measure the contention, not the machine.
#ifndef GCVLA_TESTS_BENCH_SGEMM_PROBE_H_
#define GCVLA_TESTS_BENCH_SGEMM_PROBE_H_

#include <algorithm>
#include <chrono>
#include <vector>

#include "models/nn/torch_includes.h"

namespace gcvla {

struct SgemmProbeResult {
  double best_gflops = 0;    // the fastest run: the reference ceiling
  double median_gflops = 0;  // how steady the machine was
};

struct SgemmProbeOptions {
  int size = 1024;  // n of the n x n x n torch::mm
  // kBFloat16: the bf16 probe (libtorch hands it to oneDNN, fp32
  // accumulation), the ceiling of --precision bf16.
  at::ScalarType dtype = at::kFloat;
  int warmups = 2;  // untimed runs (thread pools, page faults)
  int runs = 9;     // timed runs; best and median are reported
};

inline SgemmProbeResult MeasureSgemm(const SgemmProbeOptions& options = {}) {
  c10::InferenceMode inference_mode;
  const int64_t n = options.size;
  const at::Tensor a = at::randn({n, n}, at::kFloat).to(options.dtype);
  const at::Tensor b = at::randn({n, n}, at::kFloat).to(options.dtype);
  at::Tensor c = at::empty({n, n}, at::TensorOptions(options.dtype));
  for (int i = 0; i < options.warmups; ++i) at::mm_out(c, a, b);
  std::vector<double> gflops;
  const double flop = 2.0 * n * n * n;
  for (int i = 0; i < std::max(options.runs, 1); ++i) {
    const auto start = std::chrono::steady_clock::now();
    at::mm_out(c, a, b);
    const std::chrono::duration<double> took =
        std::chrono::steady_clock::now() - start;
    gflops.push_back(flop / took.count() * 1e-9);
  }
  std::sort(gflops.begin(), gflops.end());
  return {gflops.back(), gflops[gflops.size() / 2]};
}

}  // namespace gcvla

#endif  // GCVLA_TESTS_BENCH_SGEMM_PROBE_H_
