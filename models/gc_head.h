// GcHead: g_GC, Linear(d -> K) over the 300 GC hidden states. Predicted GC
// tokens are the argmax code, confidence the max softmax probability. When
// the package ships a K x d_gc codebook, the expected change
// sum_k p_k * codebook_k per slot gives a change magnitude (its L2 norm).
// Thread-safety: read-only forward.
#ifndef GCVLA_MODELS_GC_HEAD_H_
#define GCVLA_MODELS_GC_HEAD_H_

#include "models/model_config.h"
#include "models/nn/linear.h"
#include "models/nn/torch_includes.h"

namespace gcvla {

struct GcPrediction {
  torch::Tensor tokens;      // (B, 300) int64
  torch::Tensor confidence;  // (B, 300) float
  torch::Tensor magnitude;   // (B, 300) float; undefined without a codebook
};

class GcHeadImpl : public torch::nn::Module {
 public:
  explicit GcHeadImpl(const ModelConfig& config);
  GcPrediction forward(const torch::Tensor& gc_hidden);

  Linear proj{nullptr};
  torch::Tensor codebook;  // (K, d_gc); undefined when codebook_dim == 0
};
TORCH_MODULE(GcHead);

}  // namespace gcvla

#endif  // GCVLA_MODELS_GC_HEAD_H_
