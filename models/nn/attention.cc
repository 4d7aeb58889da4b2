#include "models/nn/attention.h"

#include <cmath>

namespace gcvla {

AttentionImpl::AttentionImpl(int64_t query_dim, int64_t context_dim,
                             int64_t num_heads)
    : num_heads_(num_heads), head_dim_(query_dim / num_heads) {
  TORCH_CHECK(query_dim % num_heads == 0, "query_dim ", query_dim,
              " not divisible by num_heads ", num_heads);
  q_proj = register_module("q_proj", torch::nn::Linear(query_dim, query_dim));
  k_proj = register_module("k_proj", torch::nn::Linear(context_dim, query_dim));
  v_proj = register_module("v_proj", torch::nn::Linear(context_dim, query_dim));
  out_proj =
      register_module("out_proj", torch::nn::Linear(query_dim, query_dim));
}

torch::Tensor AttentionImpl::SplitHeads(const torch::Tensor& t) const {
  // (B, S, H*Dh) -> (B, H, S, Dh)
  return t.view({t.size(0), t.size(1), num_heads_, head_dim_}).transpose(1, 2);
}

KeyValue AttentionImpl::ProjectKeyValue(const torch::Tensor& context) {
  return {SplitHeads(k_proj(context)), SplitHeads(v_proj(context))};
}

torch::Tensor AttentionImpl::Attend(const torch::Tensor& x, const KeyValue& kv,
                                    const torch::Tensor& key_mask) {
  const torch::Tensor q = SplitHeads(q_proj(x));
  torch::Tensor scores =
      at::matmul(q, kv.key.transpose(-2, -1)) / std::sqrt(double(head_dim_));
  if (key_mask.defined()) {
    scores =
        scores.masked_fill(key_mask.logical_not().unsqueeze(1).unsqueeze(1),
                           -std::numeric_limits<float>::infinity());
  }
  const torch::Tensor attended = at::matmul(scores.softmax(-1), kv.value);
  // (B, H, T, Dh) -> (B, T, H*Dh)
  const torch::Tensor merged =
      attended.transpose(1, 2).reshape({x.size(0), x.size(1), -1});
  return out_proj(merged);
}

MlpImpl::MlpImpl(int64_t dim, int64_t hidden_dim, int64_t out_dim) {
  fc1 = register_module("fc1", torch::nn::Linear(dim, hidden_dim));
  fc2 = register_module("fc2", torch::nn::Linear(hidden_dim, out_dim));
}

torch::Tensor MlpImpl::forward(const torch::Tensor& x) {
  return fc2(at::gelu(fc1(x)));
}

}  // namespace gcvla
