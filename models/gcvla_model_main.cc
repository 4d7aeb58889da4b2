// gcvla-model: create, describe, verify and try out GC-VLA model packages.
//   gcvla-model init --config models/configs/tiny.json --seed 0 --out DIR
//   gcvla-model inspect DIR
//   gcvla-model verify DIR
//   gcvla-model act DIR [--batch 4] [--precision bf16]
//                                     (one batched replan on synthetic input)
//   gcvla-model convert DIR --precision bf16 --out DIR2
//     bf16: the tensors served in bf16 (SetMatmulPrecision) stored BF16,
//     rounded to nearest even, the rest F32; fp32: every tensor F32.
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <sstream>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "models/gcvla_policy.h"
#include "models/model_weights.h"
#include "models/synthetic_observation.h"
#include "models/torch_policy_model.h"

ABSL_FLAG(std::string, config, "", "init: path of a config.json");
ABSL_FLAG(uint64_t, seed, 0, "init: weight seed; act: first request seed");
ABSL_FLAG(std::string, out, "", "init, convert: package directory to write");
ABSL_FLAG(int, batch, 4, "act: number of requests in the batch");
ABSL_FLAG(std::string, precision, "fp32",
          "act: the precision to serve in; convert: the package's precision "
          "(fp32: every tensor F32; bf16: the matmul weights served in bf16 "
          "stored BF16, the rest F32)");

namespace gcvla {
namespace {

int Fail(const absl::Status& status) {
  std::fprintf(stderr, "gcvla-model: %s\n",
               std::string(status.message()).c_str());
  return 1;
}

absl::StatusOr<std::string> ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

int Init() {
  const std::string config_path = absl::GetFlag(FLAGS_config);
  const std::string out = absl::GetFlag(FLAGS_out);
  if (config_path.empty() || out.empty()) {
    return Fail(absl::InvalidArgumentError("init needs --config and --out"));
  }
  absl::StatusOr<std::string> text = ReadFile(config_path);
  if (!text.ok()) return Fail(text.status());
  absl::StatusOr<ModelConfig> config = ModelConfig::FromJson(*text);
  if (!config.ok()) {
    return Fail(absl::InvalidArgumentError(
        absl::StrCat(config_path, ": ", config.status().message())));
  }
  if (absl::Status s = InitPackage(*config, absl::GetFlag(FLAGS_seed), out);
      !s.ok()) {
    return Fail(s);
  }
  std::printf("wrote %s (config %s, seed %llu)\n", out.c_str(),
              config->name.c_str(),
              static_cast<unsigned long long>(absl::GetFlag(FLAGS_seed)));
  return 0;
}

void PrintParameterCounts(GcvlaPolicyImpl& policy) {
  std::map<std::string, int64_t> per_module;
  int64_t total = 0;
  for (const auto& item : policy.named_parameters()) {
    const std::string top = item.key().substr(0, item.key().find('.'));
    per_module[top] += item.value().numel();
    total += item.value().numel();
  }
  for (const auto& [name, count] : per_module) {
    std::printf("  %-14s %12lld\n", name.c_str(),
                static_cast<long long>(count));
  }
  std::printf("  %-14s %12lld\n", "total", static_cast<long long>(total));
}

int Inspect(const std::string& dir) {
  absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
      TorchPolicyModel::Load(dir, {});
  if (!model.ok()) return Fail(model.status());
  const ModelConfig& c = (*model)->config();
  std::printf("package      %s\n", dir.c_str());
  std::printf("config       %s\n", c.name.c_str());
  std::printf("fingerprint  %s\n", (*model)->fingerprint().c_str());
  std::printf("images       3 views x %dx%d RGB, patch %d (%d patches/view)\n",
              c.image_size, c.image_size, c.patch_size,
              c.num_patches_per_view());
  std::printf(
      "vlm          d=%d heads=%d, %d backbone + %d GC blocks, %d tokens\n",
      c.vlm_hidden_dim, c.vlm_num_heads, c.backbone_layers, c.gc_layers,
      c.vlm_sequence_length());
  std::printf("gc head      K=%d codebook_dim=%d over %d slots\n",
              c.gc_codebook_size, c.gc_codebook_dim, kGcSlots);
  std::printf("action       H_A=%d x %d (%zu physical), %d flow steps\n",
              c.action_horizon, c.action_dim, c.physical_dims.size(),
              c.flow_steps);
  std::printf("gcrf         epsilon=%g margin=%g router_threshold=%g\n",
              c.residual_scale_epsilon, c.selection_margin, c.router_threshold);
  std::printf("parameters\n");
  PrintParameterCounts(*(*model)->policy());
  return 0;
}

int Verify(const std::string& dir) {
  absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
      TorchPolicyModel::Load(dir, {});
  if (!model.ok()) return Fail(model.status());
  std::printf("OK %s %s\n", dir.c_str(), (*model)->fingerprint().c_str());
  return 0;
}

// The package at `dir` loaded in --precision.
absl::StatusOr<std::unique_ptr<TorchPolicyModel>> LoadInPrecision(
    const std::string& dir) {
  absl::StatusOr<Precision> precision =
      ParsePrecision(absl::GetFlag(FLAGS_precision));
  if (!precision.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--precision: ", precision.status().message()));
  }
  TorchPolicyModel::Options options;
  options.precision = *precision;
  return TorchPolicyModel::Load(dir, options);
}

int Convert(const std::string& dir) {
  const std::string out = absl::GetFlag(FLAGS_out);
  if (out.empty()) {
    return Fail(absl::InvalidArgumentError("convert needs --out"));
  }
  absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
      LoadInPrecision(dir);
  if (!model.ok()) return Fail(model.status());
  if (absl::Status s = WriteModelPackage(out, (*model)->config(),
                                         ExportWeights(*(*model)->policy()));
      !s.ok()) {
    return Fail(s);
  }
  absl::StatusOr<ModelPackage> written = ReadModelPackage(out);
  if (!written.ok()) return Fail(written.status());
  std::printf("wrote %s (%s) fingerprint %s\n", out.c_str(),
              std::string(PrecisionName((*model)->precision())).c_str(),
              written->fingerprint.c_str());
  return 0;
}

int Act(const std::string& dir) {
  absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
      LoadInPrecision(dir);
  if (!model.ok()) return Fail(model.status());
  const ModelConfig& c = (*model)->config();
  std::vector<ActInput> batch;
  for (int r = 0; r < absl::GetFlag(FLAGS_batch); ++r) {
    ActInput in = SyntheticActInput(c, /*scene=*/r);
    in.options.seed = absl::GetFlag(FLAGS_seed) + r;
    batch.push_back(std::move(in));
  }
  const std::vector<absl::StatusOr<ActResult>> results = (*model)->Act(batch);
  for (size_t r = 0; r < results.size(); ++r) {
    if (!results[r].ok()) return Fail(results[r].status());
    const ActResult& res = *results[r];
    std::printf(
        "row %zu: router p=%.3f router_decision=%d intervened=%d "
        "Q(c,mu)=%.3f Q(c,0)=%.3f selected=%d |d|inf=%.4f\n  first action:",
        r, res.router_probability, res.router_decision, res.intervened,
        res.q_mu, res.q_zero, res.mu_selected, res.correction_inf_norm);
    for (size_t i = 0; i < c.physical_dims.size(); ++i) {
      std::printf(" %s=%+.4f", c.dim_names[i].c_str(),
                  res.action_chunk[c.physical_dims[i]]);
    }
    std::printf("\n");
  }
  return 0;
}

}  // namespace
}  // namespace gcvla

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "gcvla-model init --config FILE --seed N --out DIR | inspect DIR | "
      "verify DIR | act DIR [--batch N] [--precision P] | "
      "convert DIR --precision fp32|bf16 --out DIR2");
  std::vector<char*> args = absl::ParseCommandLine(argc, argv);
  const std::string verb = args.size() > 1 ? args[1] : "";
  if (verb == "init" && args.size() == 2) return gcvla::Init();
  if (args.size() == 3) {
    if (verb == "inspect") return gcvla::Inspect(args[2]);
    if (verb == "verify") return gcvla::Verify(args[2]);
    if (verb == "act") return gcvla::Act(args[2]);
    if (verb == "convert") return gcvla::Convert(args[2]);
  }
  std::fprintf(stderr, "usage: %s\n",
               std::string(absl::ProgramUsageMessage()).c_str());
  return 2;
}
