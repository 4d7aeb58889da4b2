#include "models/nn/transformer_block.h"

namespace gcvla {

torch::nn::LayerNorm MakeLayerNorm(int64_t dim) {
  return torch::nn::LayerNorm(
      torch::nn::LayerNormOptions({dim}).eps(1e-5).elementwise_affine(true));
}

TransformerBlockImpl::TransformerBlockImpl(int64_t dim, int64_t num_heads,
                                           int64_t mlp_dim) {
  ln1 = register_module("ln1", MakeLayerNorm(dim));
  attn = register_module("attn", Attention(dim, dim, num_heads));
  ln2 = register_module("ln2", MakeLayerNorm(dim));
  mlp = register_module("mlp", Mlp(dim, mlp_dim, dim));
}

torch::Tensor TransformerBlockImpl::forward(torch::Tensor x,
                                            const torch::Tensor& key_bias) {
  x = x + attn->SelfAttend(ln1(x), key_bias);
  return x.add_(mlp(ln2(x)));
}

}  // namespace gcvla
