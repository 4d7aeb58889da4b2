// ActionExpert: A_Psi, the flow-velocity transformer over the H_A action
// tokens (each an action_dim-wide transport row). Every block runs
// self-attention over the chunk, cross-attention to the VLM hidden states
// h_t (keys/values projected once per request into an ActionPrefix), an
// optional GeometryReader update, and an MLP. Conditioning on flow time tau
// (sinusoidal embedding) and state q_t is added to every action token;
// both are computed once per replan. A token may instead be conditioned as
// clean, at flow time 1 (training-time RTC's prefix). Under grad mode, with
// x requiring grad, the forward runs out of place so that autograd can
// record it; the values are the same.
// Thread-safety: read-only forward.
#ifndef GCVLA_MODELS_ACTION_EXPERT_H_
#define GCVLA_MODELS_ACTION_EXPERT_H_

#include <vector>

#include "models/geometry_reader.h"
#include "models/model_config.h"
#include "models/nn/attention.h"

namespace gcvla {

// Everything the 10 velocity evaluations of one replan share.
struct ActionPrefix {
  std::vector<KeyValue> cross_kv;  // one per ActionExpert block, over h_t
  torch::Tensor key_bias;          // (B, 1, 1, L): KeyBias() from the VLM
  // What every step adds to the embedded action tokens: the position and
  // state condition (B, H_A, d_a), and the flow-time condition of each
  // step k, time_mlp(embed(k / N)), (N, d_a).
  torch::Tensor token_condition;
  torch::Tensor time_condition;
  // time_mlp(embed(1)), (d_a): the condition of a clean token (training-time
  // RTC's prefix); defined only when Prepare was asked for it.
  torch::Tensor clean_time_condition;
  ReaderPrefix reader;
};

// The prefix of the batch rows `rows` (int64 indices), in their order: what
// Velocity needs to integrate those rows as a batch of their own.
ActionPrefix SelectPrefixRows(const ActionPrefix& prefix,
                              const torch::Tensor& rows);

class ActionBlockImpl : public torch::nn::Module {
 public:
  explicit ActionBlockImpl(const ModelConfig& config);
  torch::nn::LayerNorm ln1{nullptr}, ln2{nullptr}, ln3{nullptr};
  Attention self_attn{nullptr}, cross_attn{nullptr};
  Mlp mlp{nullptr};
};
TORCH_MODULE(ActionBlock);

class ActionExpertImpl : public torch::nn::Module {
 public:
  explicit ActionExpertImpl(const ModelConfig& config);

  // The per-request part: project h_t into each block's cross-attention
  // keys/values, embed the (normalized) state, and embed the flow times
  // tau_k = k / N of the N steps, and tau = 1 when `clean_tokens`.
  ActionPrefix Prepare(const torch::Tensor& vlm_hidden,
                       const torch::Tensor& key_bias,
                       const torch::Tensor& state, ReaderPrefix reader,
                       bool clean_tokens = false);
  // v_base(x, tau | o_t) at flow step k in [0, N): x (B, H_A, action_dim);
  // every token at tau_k = k / N, except where `clean_tokens` (B, H_A) bool
  // (undefined: none) is set: those at tau = 1 (Prepare's clean_tokens).
  torch::Tensor Velocity(const torch::Tensor& x, int step,
                         const ActionPrefix& prefix, GeometryReaderImpl& reader,
                         const torch::Tensor& clean_tokens = torch::Tensor());

  Linear in_proj{nullptr};
  torch::Tensor pos_embed;  // (H_A, d_a)
  Mlp time_mlp{nullptr};
  Linear state_proj{nullptr};
  torch::nn::ModuleList blocks{nullptr};
  torch::nn::LayerNorm final_norm{nullptr};
  Linear out_proj{nullptr};

 private:
  // Sinusoidal embeddings of the flow times `taus`: (taus.size(), d_a).
  torch::Tensor TimeEmbeddings(const std::vector<double>& taus,
                               const torch::TensorOptions& options) const;
  // reader_index_[b] = index into reader_blocks for ActionExpert block b,
  // or -1 when block b has no reader update.
  std::vector<int> reader_index_;
  int64_t hidden_dim_;
  int flow_steps_;
};
TORCH_MODULE(ActionExpert);

}  // namespace gcvla

#endif  // GCVLA_MODELS_ACTION_EXPERT_H_
