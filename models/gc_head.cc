#include "models/gc_head.h"

namespace gcvla {

GcHeadImpl::GcHeadImpl(const ModelConfig& config) {
  proj = register_module(
      "proj", Linear(config.vlm_hidden_dim, config.gc_codebook_size));
  if (config.gc_codebook_dim > 0) {
    codebook = register_parameter(
        "codebook",
        torch::zeros({config.gc_codebook_size, config.gc_codebook_dim}));
  }
}

GcPrediction GcHeadImpl::forward(const torch::Tensor& gc_hidden) {
  const torch::Tensor probs = proj(gc_hidden).softmax(-1);
  auto [confidence, tokens] = probs.max(-1);
  GcPrediction out{tokens, confidence, torch::Tensor()};
  if (codebook.defined()) {
    out.magnitude = at::matmul(probs, codebook).norm(2, -1);
  }
  return out;
}

}  // namespace gcvla
