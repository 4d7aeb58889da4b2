#include "models/vlm.h"

namespace gcvla {

VlmImpl::VlmImpl(const ModelConfig& config) : config_(config) {
  const int64_t d = config.vlm_hidden_dim;
  const int64_t p = config.patch_size;
  text_embed =
      register_module("text_embed", torch::nn::Embedding(kTextVocab, d));
  text_pos =
      register_parameter("text_pos", torch::zeros({config.max_text_tokens, d}));
  state_proj = register_module("state_proj", Linear(config.state_dim, d));
  patch_embed = register_module(
      "patch_embed",
      torch::nn::Conv2d(torch::nn::Conv2dOptions(3, d, p).stride(p)));
  patch_pos = register_parameter(
      "patch_pos", torch::zeros({config.num_patches_per_view(), d}));
  view_embed = register_parameter("view_embed", torch::zeros({kNumViews, d}));
  gc_queries = register_parameter("gc_queries", torch::zeros({kGcSlots, d}));
  blocks = register_module("blocks", torch::nn::ModuleList());
  for (int i = 0; i < config.backbone_layers; ++i) {
    blocks->push_back(
        TransformerBlock(d, config.vlm_num_heads, config.vlm_mlp_dim));
  }
  gc_blocks = register_module("gc_blocks", torch::nn::ModuleList());
  for (int i = 0; i < config.gc_layers; ++i) {
    gc_blocks->push_back(
        TransformerBlock(d, config.vlm_num_heads, config.vlm_mlp_dim));
  }
  final_norm = register_module("final_norm", MakeLayerNorm(d));
}

torch::Tensor VlmImpl::EmbedPatches(const torch::Tensor& images) {
  // (B, V, 3, S, S) -> (B*V, d, S/p, S/p) -> (B, V, P, d)
  const int64_t batch = images.size(0);
  const int64_t s = images.size(3);
  torch::Tensor x = patch_embed(images.reshape({batch * kNumViews, 3, s, s}));
  x = x.flatten(2).transpose(1, 2);  // (B*V, P, d)
  x = x.reshape({batch, kNumViews, x.size(1), x.size(2)});
  return x + patch_pos + view_embed.unsqueeze(1);
}

VlmOutput VlmImpl::forward(const torch::Tensor& images,
                           const torch::Tensor& view_present,
                           const torch::Tensor& text_tokens,
                           const torch::Tensor& state) {
  const int64_t batch = images.size(0);
  const int64_t d = config_.vlm_hidden_dim;
  const int64_t patches = config_.num_patches_per_view();

  const torch::Tensor text = text_embed(text_tokens) + text_pos;
  const torch::Tensor state_token = state_proj(state).unsqueeze(1);
  const torch::Tensor patch_tokens =
      EmbedPatches(images).reshape({batch, kNumViews * patches, d});
  const torch::Tensor gc_tokens =
      (gc_queries.view({kNumViews, kGcSlotsPerView, d}) +
       view_embed.unsqueeze(1))
          .reshape({1, kGcSlots, d})
          .expand({batch, kGcSlots, d});
  torch::Tensor x = at::cat({text, state_token, patch_tokens, gc_tokens}, 1);

  const torch::Tensor text_mask = text_tokens.ne(kTextPad);
  const torch::Tensor state_mask = at::ones({batch, 1}, view_present.options());
  const torch::Tensor patch_mask = view_present.unsqueeze(2)
                                       .expand({batch, kNumViews, patches})
                                       .reshape({batch, kNumViews * patches});
  const torch::Tensor gc_valid =
      view_present.unsqueeze(2)
          .expand({batch, kNumViews, kGcSlotsPerView})
          .reshape({batch, kGcSlots});
  const torch::Tensor key_bias =
      KeyBias(at::cat({text_mask, state_mask, patch_mask, gc_valid}, 1));

  for (const auto& block : *blocks) {
    x = block->as<TransformerBlock>()->forward(x, key_bias);
  }
  for (const auto& block : *gc_blocks) {
    x = block->as<TransformerBlock>()->forward(x, key_bias);
  }
  x = final_norm(x);
  const int64_t gc_begin = x.size(1) - kGcSlots;
  return {x, key_bias, x.narrow(1, gc_begin, kGcSlots), gc_valid};
}

}  // namespace gcvla
