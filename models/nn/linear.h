// Linear: torch::nn::Linear whose weight may be held in bfloat16. With an
// fp32 weight, forward is at::linear (OpenBLAS) or, where Fp32LinearOnOneDnn
// says so, OneDnnMatmul (models/nn/fp32_matmul.h; within fp32 rounding
// of at::linear, not bit for bit);
// with a bf16 one (HoldLinearWeightsInBf16), the input is rounded to bf16
// and multiplied in bf16 with fp32 accumulation, the product written in
// fp32 with the bias, which stays fp32, added in fp32 (OneDnnMatmul, one
// oneDNN call, where oneDNN runs bf16: AVX-512; elsewhere libtorch's bf16
// kernel, whose product is rounded to bf16 before it is widened and
// biased).
// Thread-safety: read-only forward; the weights change only at load.
#ifndef GCVLA_MODELS_NN_LINEAR_H_
#define GCVLA_MODELS_NN_LINEAR_H_

#include "absl/status/status.h"
#include "models/nn/torch_includes.h"

namespace gcvla {

// y = x W^T + b in W's precision (fp32 or bf16, as above); y fp32, x fp32
// or, with a bf16 W, bf16 (ApplyLinearGelu's).
torch::Tensor ApplyLinear(const torch::Tensor& x, const torch::Tensor& weight,
                          const torch::Tensor& bias);
// GELU(ApplyLinear(x, W, b)) for an MLP's first layer whose hidden
// activation feeds a Linear of `next_weight`. Where both weights are bf16,
// oneDNN runs bf16 and nothing is recorded, one fused call returns the
// activation in bf16 (OneDnnMatmul::LinearGelu: GELU in fp32, rounded to
// the bf16 the next product would round it to, in half the memory);
// otherwise fp32, GELU applied in place unless recorded.
torch::Tensor ApplyLinearGelu(const torch::Tensor& x,
                              const torch::Tensor& weight,
                              const torch::Tensor& bias,
                              const torch::Tensor& next_weight);

class LinearImpl : public torch::nn::LinearImpl {
 public:
  using torch::nn::LinearImpl::LinearImpl;
  torch::Tensor forward(const torch::Tensor& x) {
    return ApplyLinear(x, weight, bias);
  }
};
TORCH_MODULE(Linear);

// Converts the weight (not the bias) of every Linear in `module` to bf16.
// Attention's fused projections must be re-fused afterwards
// (FuseAttentionProjections).
void HoldLinearWeightsInBf16(torch::nn::Module& module);

// OK when a bf16 ApplyLinear runs on `device` in this process;
// FAILED_PRECONDITION quoting libtorch's error otherwise. (libtorch sends
// bf16 matmuls to oneDNN on any AVX-512 CPU, and oneDNN capped below
// AVX-512 by ONEDNN_MAX_CPU_ISA has no bf16 matmul.)
absl::Status CheckBf16LinearRuns(const torch::Device& device);

}  // namespace gcvla

#endif  // GCVLA_MODELS_NN_LINEAR_H_
