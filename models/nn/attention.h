// Attention: multi-head (cross- or self-) attention with separate q/k/v/out
// projections, split so that keys/values of a fixed context (the VLM prefix,
// the reader's pooled GC states) are projected once and reused.
// Thread-safety: forward calls are read-only on the weights; safe to call
// from several threads at once under InferenceMode.
#ifndef GCVLA_MODELS_NN_ATTENTION_H_
#define GCVLA_MODELS_NN_ATTENTION_H_

#include "models/nn/torch_includes.h"

namespace gcvla {

// Projected keys and values, (B, heads, S, head_dim) each.
struct KeyValue {
  torch::Tensor key;
  torch::Tensor value;
};

class AttentionImpl : public torch::nn::Module {
 public:
  // Queries come from `query_dim` features, keys/values from `context_dim`
  // features; the inner width is query_dim, split over num_heads.
  AttentionImpl(int64_t query_dim, int64_t context_dim, int64_t num_heads);

  KeyValue ProjectKeyValue(const torch::Tensor& context);
  // x: (B, T, query_dim); key_mask: (B, S) bool, true = may attend, or an
  // undefined tensor for no mask. Every row must keep at least one key.
  torch::Tensor Attend(const torch::Tensor& x, const KeyValue& kv,
                       const torch::Tensor& key_mask);
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& context,
                        const torch::Tensor& key_mask) {
    return Attend(x, ProjectKeyValue(context), key_mask);
  }

  torch::nn::Linear q_proj{nullptr}, k_proj{nullptr}, v_proj{nullptr},
      out_proj{nullptr};

 private:
  torch::Tensor SplitHeads(const torch::Tensor& t) const;
  int64_t num_heads_;
  int64_t head_dim_;
};
TORCH_MODULE(Attention);

// Mlp: fc1 -> GELU (tanh approximation off) -> fc2.
class MlpImpl : public torch::nn::Module {
 public:
  MlpImpl(int64_t dim, int64_t hidden_dim, int64_t out_dim);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Linear fc1{nullptr}, fc2{nullptr};
};
TORCH_MODULE(Mlp);

}  // namespace gcvla

#endif  // GCVLA_MODELS_NN_ATTENTION_H_
