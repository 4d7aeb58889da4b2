// TorchPolicyModel::Act per request for the tiny and small configs at batch 1,
// 4, 16, 64, and the split of one replan into the prefix encode and the N flow
// steps. Run: build/tests/bench/model_bench (see docs/BENCHMARKS.md).
#include <benchmark/benchmark.h>

#include <fstream>
#include <map>
#include <sstream>

#include "models/allocator_tuning.h"
#include "models/model_weights.h"
#include "models/policy_batch.h"
#include "models/synthetic_observation.h"
#include "models/torch_policy_model.h"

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
    // libtorch's default threads: forcing 2 here made OpenMP spin-wait and
    // ran 8-10x slower on the shared 2-core machine (docs/BENCHMARKS.md).
    model = TorchPolicyModel::Load(dir, {}).value();
    // Warm-up: first calls pay for thread pools and kernel selection.
    for (int i = 0; i < 3; ++i) {
      for (const auto& row : model->Act(Inputs(config, 4))) row.value();
    }
  }
  return *model;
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
  for (auto _ : state) {
    benchmark::DoNotOptimize(model.Act(inputs));
  }
  SetPerRequestCounter(state, batch);
}

// The two halves of a replan on the same prepared batch.
void BM_PrefixEncode(benchmark::State& state, const char* config_name) {
  TorchPolicyModel& model = Model(config_name);
  const PolicyBatch batch =
      BuildPolicyBatch(model.config(), Inputs(model.config(), state.range(0)));
  for (auto _ : state) {
    benchmark::DoNotOptimize(model.policy()->EncodePrefix(batch));
  }
  SetPerRequestCounter(state, state.range(0));
}

void BM_FlowSteps(benchmark::State& state, const char* config_name) {
  TorchPolicyModel& model = Model(config_name);
  const PolicyBatch batch =
      BuildPolicyBatch(model.config(), Inputs(model.config(), state.range(0)));
  const auto prefix = model.policy()->EncodePrefix(batch);
  for (auto _ : state) {
    benchmark::DoNotOptimize(model.policy()->Integrate(batch, prefix));
  }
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
