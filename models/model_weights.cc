#include "models/model_weights.h"

#include <algorithm>
#include <cmath>

#include "absl/container/flat_hash_set.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace gcvla {
namespace {

std::vector<std::pair<std::string, torch::Tensor>> SortedParameters(
    GcvlaPolicyImpl& policy) {
  std::vector<std::pair<std::string, torch::Tensor>> params;
  for (const auto& item : policy.named_parameters(/*recurse=*/true)) {
    params.emplace_back(item.key(), item.value());
  }
  std::sort(params.begin(), params.end(),
            [](const auto& a, const auto& b) { return a.first < b.first; });
  return params;
}

bool IsReaderOutputProjection(const std::string& name) {
  return absl::StartsWith(name, "reader.blocks.") &&
         absl::StrContains(name, ".attn.out_proj.");
}

// Names of the LayerNorm scale parameters (found by module type, not name).
absl::flat_hash_set<std::string> LayerNormScales(GcvlaPolicyImpl& policy) {
  absl::flat_hash_set<std::string> names;
  for (const auto& item : policy.named_modules()) {
    if (dynamic_cast<const torch::nn::LayerNormImpl*>(item.value().get())) {
      names.insert(absl::StrCat(item.key(), ".weight"));
    }
  }
  return names;
}

void InitializeOne(const std::string& name, bool is_layer_norm_scale,
                   torch::Tensor& param, at::Generator& gen) {
  if (IsReaderOutputProjection(name) || absl::EndsWith(name, ".bias")) {
    param.zero_();
  } else if (is_layer_norm_scale) {
    param.fill_(1.0);
  } else if (absl::EndsWith(name, "gc_head.codebook")) {
    param.normal_(0.0, 1.0, gen);
  } else if (param.dim() >= 2 && absl::EndsWith(name, ".weight") &&
             !absl::StrContains(name, "text_embed")) {
    const double fan_in = double(param.numel() / param.size(0));
    const double bound = 1.0 / std::sqrt(fan_in);
    param.uniform_(-bound, bound, gen);
  } else {
    param.normal_(0.0, 0.02, gen);
  }
}

}  // namespace

std::vector<ExpectedTensor> ExpectedTensors(GcvlaPolicyImpl& policy) {
  std::vector<ExpectedTensor> expected;
  for (const auto& [name, param] : SortedParameters(policy)) {
    expected.push_back({name, param.sizes().vec()});
  }
  return expected;
}

absl::Status LoadWeights(const SafetensorsFile& weights,
                         GcvlaPolicyImpl& policy) {
  const std::vector<ExpectedTensor> expected = ExpectedTensors(policy);
  if (absl::Status s = ValidateTensors(weights, expected); !s.ok()) return s;
  torch::NoGradGuard no_grad;
  for (auto& [name, param] : SortedParameters(policy)) {
    const TensorEntry& entry = *weights.Find(name);
    // BF16 and F16 tensors are widened (exactly) to the fp32 parameter;
    // SetMatmulPrecision narrows the serving ones afterwards.
    const std::vector<float> widened =
        entry.dtype == "F32" ? std::vector<float>() : weights.ToF32(entry);
    const absl::Span<const float> data = entry.dtype == "F32"
                                             ? weights.F32(entry)
                                             : absl::MakeConstSpan(widened);
    const torch::Tensor source = torch::from_blob(
        const_cast<float*>(data.data()), param.sizes(), torch::kFloat32);
    param.copy_(source);
  }
  return absl::OkStatus();
}

void InitializeWeights(uint64_t seed, GcvlaPolicyImpl& policy) {
  torch::NoGradGuard no_grad;
  at::Generator gen = at::detail::createCPUGenerator(seed);
  const absl::flat_hash_set<std::string> scales = LayerNormScales(policy);
  for (auto& [name, param] : SortedParameters(policy)) {
    InitializeOne(name, scales.contains(name), param, gen);
  }
}

std::vector<TensorToWrite> ExportWeights(GcvlaPolicyImpl& policy) {
  std::vector<TensorToWrite> tensors;
  for (const auto& [name, param] : SortedParameters(policy)) {
    // A bf16 parameter (SetMatmulPrecision) is written BF16: its values
    // widened here are exactly what the file then holds.
    const bool bf16 = param.scalar_type() == torch::kBFloat16;
    const torch::Tensor cpu =
        param.detach().to(torch::kCPU).to(torch::kFloat32).contiguous();
    const float* begin = cpu.data_ptr<float>();
    tensors.push_back({name, cpu.sizes().vec(),
                       std::vector<float>(begin, begin + cpu.numel()),
                       bf16 ? "BF16" : "F32"});
  }
  return tensors;
}

absl::Status InitPackage(const ModelConfig& config, uint64_t seed,
                         const std::string& out_dir) {
  GcvlaPolicy policy(config);
  InitializeWeights(seed, *policy);
  return WriteModelPackage(out_dir, config, ExportWeights(*policy));
}

}  // namespace gcvla
