// TorchPolicyModel::Act per request for the tiny and small configs at batch 1,
// 4, 16, 64, and the split of one replan into the prefix encode and the N flow
// steps. Run: build/tests/bench/model_bench (see docs/BENCHMARKS.md).
// Counters besides the times: requests_per_s and us_per_request (google
// benchmark's rates, which divide by the main thread's CPU time), and from
// this file's own wall clock over the timed loop: gflops (matmul FLOPs of
// what the benchmark runs, models/model_flops.h, per wall second / 1e9),
// probe_gflops (the best 1024^3 float32 matmul in this process,
// tests/bench/sgemm_probe.h, measured once after the first model loads) and
// fraction_of_probe = gflops / probe_gflops.
#include <benchmark/benchmark.h>

#include <chrono>
#include <fstream>
#include <map>
#include <sstream>

#include "models/allocator_tuning.h"
#include "models/model_flops.h"
#include "models/model_weights.h"
#include "models/policy_batch.h"
#include "models/synthetic_observation.h"
#include "models/torch_policy_model.h"
#include "tests/bench/sgemm_probe.h"

namespace gcvla {
namespace {

const char* const kConfigs[] = {"tiny", "small"};

std::vector<ActInput> Inputs(const ModelConfig& config, int batch) {
  std::vector<ActInput> inputs;
  for (int i = 0; i < batch; ++i) {
    ActInput in = SyntheticActInput(config, i);
    in.options.seed = i;
    inputs.push_back(std::move(in));
  }
  return inputs;
}

// One package per config, written once to /tmp and loaded once.
TorchPolicyModel& Model(const std::string& name) {
  static std::map<std::string, std::unique_ptr<TorchPolicyModel>> models;
  auto& model = models[name];
  if (!model) {
    std::ifstream in(std::string(GCVLA_SOURCE_DIR) + "/models/configs/" + name +
                     ".json");
    std::stringstream text;
    text << in.rdbuf();
    const ModelConfig config = ModelConfig::FromJson(text.str()).value();
    const std::string dir = "/tmp/gcvla_bench_" + name;
    if (!InitPackage(config, /*seed=*/0, dir).ok()) std::abort();
    // The server's default threads (TorchPolicyModel::Options: one libtorch
    // thread, OpenBLAS on one; models/compute_threads.h).
    model = TorchPolicyModel::Load(dir, {}).value();
    // Warm-up: first calls pay for thread pools and kernel selection.
    for (int i = 0; i < 3; ++i) {
      for (const auto& row : model->Act(Inputs(config, 4))) row.value();
    }
  }
  return *model;
}

// The probe runs once, in the benchmark thread, after the first model has
// loaded and warmed up, so both see the same thread pools.
double ProbeGflops() {
  static const double gflops = MeasureSgemm().best_gflops;
  return gflops;
}

// Wall-clock time of the timed loop: google benchmark's rate counters divide
// by the main thread's CPU time, which misses libtorch's intra-op threads.
class WallTimer {
 public:
  WallTimer() : start_(std::chrono::steady_clock::now()) {}
  double seconds() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() -
                                         start_)
        .count();
  }

 private:
  std::chrono::steady_clock::time_point start_;
};

void SetFlopCounters(benchmark::State& state, double flops_per_iteration,
                     const WallTimer& timer) {
  const double seconds = timer.seconds();
  const double gflops =
      seconds > 0 ? flops_per_iteration * state.iterations() / seconds * 1e-9
                  : 0;
  state.counters["gflops"] = gflops;
  state.counters["probe_gflops"] = ProbeGflops();
  state.counters["fraction_of_probe"] = gflops / ProbeGflops();
}

void SetPerRequestCounter(benchmark::State& state, int batch) {
  state.counters["us_per_request"] = benchmark::Counter(
      double(batch) * 1e-6, benchmark::Counter::kIsIterationInvariantRate |
                                benchmark::Counter::kInvert);
  state.counters["requests_per_s"] = benchmark::Counter(
      double(batch), benchmark::Counter::kIsIterationInvariantRate);
}

void BM_Act(benchmark::State& state, const char* config_name) {
  TorchPolicyModel& model = Model(config_name);
  const int batch = state.range(0);
  const std::vector<ActInput> inputs = Inputs(model.config(), batch);
  ProbeGflops();
  const WallTimer timer;
  for (auto _ : state) {
    benchmark::DoNotOptimize(model.Act(inputs));
  }
  SetFlopCounters(state, batch * CountRequestFlops(model.config()).total(),
                  timer);
  SetPerRequestCounter(state, batch);
}

// The two halves of a replan on the same prepared batch. The GC head, part
// of the prefix in RequestFlops, runs in Integrate, so its FLOPs count there.
void BM_PrefixEncode(benchmark::State& state, const char* config_name) {
  TorchPolicyModel& model = Model(config_name);
  const PolicyBatch batch =
      BuildPolicyBatch(model.config(), Inputs(model.config(), state.range(0)));
  const RequestFlops flops = CountRequestFlops(model.config());
  ProbeGflops();
  const WallTimer timer;
  for (auto _ : state) {
    benchmark::DoNotOptimize(model.policy()->EncodePrefix(batch));
  }
  SetFlopCounters(state, state.range(0) * (flops.prefix - flops.gc_head),
                  timer);
  SetPerRequestCounter(state, state.range(0));
}

void BM_FlowSteps(benchmark::State& state, const char* config_name) {
  TorchPolicyModel& model = Model(config_name);
  const PolicyBatch batch =
      BuildPolicyBatch(model.config(), Inputs(model.config(), state.range(0)));
  const auto prefix = model.policy()->EncodePrefix(batch);
  const RequestFlops flops = CountRequestFlops(model.config());
  ProbeGflops();
  const WallTimer timer;
  for (auto _ : state) {
    benchmark::DoNotOptimize(model.policy()->Integrate(batch, prefix));
  }
  SetFlopCounters(
      state,
      state.range(0) *
          (flops.gc_head + flops.flow_steps * flops.flow_step + flops.gcrf),
      timer);
  SetPerRequestCounter(state, state.range(0));
}

void Register() {
  for (const char* name : kConfigs) {
    benchmark::RegisterBenchmark((std::string("BM_Act/") + name).c_str(),
                                 BM_Act, name)
        ->Arg(1)
        ->Arg(4)
        ->Arg(16)
        ->Arg(64)
        ->Unit(benchmark::kMillisecond);
    benchmark::RegisterBenchmark(
        (std::string("BM_PrefixEncode/") + name).c_str(), BM_PrefixEncode, name)
        ->Arg(1)
        ->Arg(16)
        ->Unit(benchmark::kMillisecond);
    benchmark::RegisterBenchmark((std::string("BM_FlowSteps/") + name).c_str(),
                                 BM_FlowSteps, name)
        ->Arg(1)
        ->Arg(16)
        ->Unit(benchmark::kMillisecond);
  }
}

}  // namespace
}  // namespace gcvla

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  // As gcvla_server does by default (--keep_freed_memory).
  gcvla::KeepFreedMemoryForReuse();
  gcvla::Register();
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
