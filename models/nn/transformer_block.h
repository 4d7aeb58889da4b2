// TransformerBlock: one pre-LN self-attention block of the VLM F_Theta
// (backbone and GC extension blocks share this shape):
//   x += attn(ln1(x)) under the key bias;  x += mlp(ln2(x)).
// Thread-safety: read-only forward; safe from several threads.
#ifndef GCVLA_MODELS_NN_TRANSFORMER_BLOCK_H_
#define GCVLA_MODELS_NN_TRANSFORMER_BLOCK_H_

#include "models/nn/attention.h"

namespace gcvla {

class TransformerBlockImpl : public torch::nn::Module {
 public:
  TransformerBlockImpl(int64_t dim, int64_t num_heads, int64_t mlp_dim);
  // x: (B, L, dim); key_bias: KeyBias() of the (B, L) key mask.
  torch::Tensor forward(torch::Tensor x, const torch::Tensor& key_bias);

  torch::nn::LayerNorm ln1{nullptr}, ln2{nullptr};
  Attention attn{nullptr};
  Mlp mlp{nullptr};
};
TORCH_MODULE(TransformerBlock);

torch::nn::LayerNorm MakeLayerNorm(int64_t dim);

}  // namespace gcvla

#endif  // GCVLA_MODELS_NN_TRANSFORMER_BLOCK_H_
