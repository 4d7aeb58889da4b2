#include "models/nn/linear.h"

#include "absl/strings/str_cat.h"
#include "models/nn/fp32_matmul.h"
#include "models/nn/onednn_matmul.h"

namespace gcvla {
namespace {

bool IsBf16(const torch::Tensor& t) { return t.scalar_type() == at::kBFloat16; }

// Whether this product runs on OneDnnMatmul: a bf16 one wherever oneDNN
// runs bf16, an fp32 one where Fp32LinearOnOneDnn says so.
bool OnOneDnn(const torch::Tensor& x, const torch::Tensor& weight,
              const torch::Tensor& bias) {
  if (!OneDnnMatmul::Takes(x, weight, bias)) return false;
  if (IsBf16(weight)) return OneDnnMatmul::RunsAvx512Here();
  const int64_t n = weight.size(0), k = weight.size(1);
  return Fp32LinearOnOneDnn(x.numel() / k, k, n);
}

}  // namespace

torch::Tensor ApplyLinear(const torch::Tensor& x, const torch::Tensor& weight,
                          const torch::Tensor& bias) {
  if (OnOneDnn(x, weight, bias)) {
    return OneDnnMatmul::Shared().Linear(x, weight, bias);
  }
  if (!IsBf16(weight)) return at::linear(x, weight, bias);
  // libtorch's own bf16 kernel (oneDNN below AVX-512 has none): a bf16
  // product, widened, then the bias.
  torch::Tensor y = at::linear(x.to(at::kBFloat16), weight).to(at::kFloat);
  return bias.defined() ? y.add_(bias) : y;
}

torch::Tensor ApplyLinearGelu(const torch::Tensor& x,
                              const torch::Tensor& weight,
                              const torch::Tensor& bias,
                              const torch::Tensor& next_weight) {
  const bool recorded = at::GradMode::is_enabled() && x.requires_grad();
  if (!recorded && IsBf16(weight) && IsBf16(next_weight) &&
      OnOneDnn(x, weight, bias)) {
    return OneDnnMatmul::Shared().LinearGelu(x, weight, bias);
  }
  torch::Tensor hidden = ApplyLinear(x, weight, bias);
  // GELU's backward needs its input: out of place when recorded.
  return recorded ? at::gelu(hidden) : at::gelu_(hidden);
}

void HoldLinearWeightsInBf16(torch::nn::Module& module) {
  torch::NoGradGuard no_grad;
  for (const std::shared_ptr<torch::nn::Module>& child : module.modules()) {
    if (auto* linear = child->as<LinearImpl>()) {
      linear->weight.set_data(linear->weight.to(at::kBFloat16));
    }
  }
}

absl::Status CheckBf16LinearRuns(const torch::Device& device) {
  try {
    c10::InferenceMode inference_mode;
    const auto options = at::TensorOptions().device(device);
    // Large enough for libtorch to hand it to oneDNN (it keeps products
    // under 16^3 multiply-adds on its own kernel); every sum exact.
    const torch::Tensor x = at::ones({2, 32, 64}, options);
    const torch::Tensor w = at::ones({64, 64}, options.dtype(at::kBFloat16));
    const torch::Tensor y = ApplyLinear(x, w, at::zeros({64}, options));
    if (y.sum().item<float>() != 2 * 32 * 64 * 64) {
      return absl::FailedPreconditionError(
          "precision bf16: a bf16 matmul on this machine gave a wrong sum; "
          "serve in fp32");
    }
  } catch (const std::exception& e) {  // c10::Error, or oneDNN's own
    return absl::FailedPreconditionError(absl::StrCat(
        "precision bf16: this machine's libtorch cannot run a bf16 matmul (",
        e.what(),
        "; is ONEDNN_MAX_CPU_ISA below AVX512_CORE?); serve in fp32"));
  }
  return absl::OkStatus();
}

}  // namespace gcvla
