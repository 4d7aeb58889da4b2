// Vlm: F_Theta, the GC-VLM backbone plus its GC extension blocks. Embeds the
// instruction tokens, the robot state (one token), the patches of each
// present view, and the 300 learned GC query tokens; runs backbone_layers
// then gc_layers pre-LN blocks under one key mask that hides PAD tokens and
// missing-view patches and GC slots (as an additive bias built once).
// Thread-safety: read-only forward.
#ifndef GCVLA_MODELS_VLM_H_
#define GCVLA_MODELS_VLM_H_

#include "models/model_config.h"
#include "models/nn/transformer_block.h"

namespace gcvla {

struct VlmOutput {
  torch::Tensor hidden;     // (B, L, d): final-normed states h_t, all tokens
  torch::Tensor key_bias;   // (B, 1, 1, L): KeyBias() of the key mask
  torch::Tensor gc_hidden;  // (B, 300, d): h_t^GC, the GC query states
  torch::Tensor gc_valid;   // (B, 300) bool: m_GC (slot's view present)
};

class VlmImpl : public torch::nn::Module {
 public:
  explicit VlmImpl(const ModelConfig& config);

  // images: (B, 3 views, 3, S, S) float in [-1, 1]; view_present: (B, 3)
  // bool; text_tokens: (B, T) int64; state: (B, state_dim) normalized.
  VlmOutput forward(const torch::Tensor& images,
                    const torch::Tensor& view_present,
                    const torch::Tensor& text_tokens,
                    const torch::Tensor& state);

  torch::nn::Embedding text_embed{nullptr};
  torch::Tensor text_pos;  // (T, d)
  Linear state_proj{nullptr};
  torch::nn::Conv2d patch_embed{nullptr};
  torch::Tensor patch_pos;   // (P, d)
  torch::Tensor view_embed;  // (3, d)
  torch::Tensor gc_queries;  // (300, d)
  torch::nn::ModuleList blocks{nullptr};
  torch::nn::ModuleList gc_blocks{nullptr};
  torch::nn::LayerNorm final_norm{nullptr};

 private:
  torch::Tensor EmbedPatches(const torch::Tensor& images);
  ModelConfig config_;
};
TORCH_MODULE(Vlm);

}  // namespace gcvla

#endif  // GCVLA_MODELS_VLM_H_
