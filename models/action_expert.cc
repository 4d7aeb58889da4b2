#include "models/action_expert.h"

#include <cmath>

#include "models/nn/transformer_block.h"

namespace gcvla {
namespace {

// Sinusoidal periods for tau in [0, 1], log-spaced between these bounds.
constexpr double kMinPeriod = 4e-3;
constexpr double kMaxPeriod = 4.0;

}  // namespace

ActionBlockImpl::ActionBlockImpl(const ModelConfig& config) {
  const int64_t d = config.action_hidden_dim;
  ln1 = register_module("ln1", MakeLayerNorm(d));
  self_attn =
      register_module("self_attn", Attention(d, d, config.action_num_heads));
  ln2 = register_module("ln2", MakeLayerNorm(d));
  cross_attn = register_module(
      "cross_attn",
      Attention(d, config.vlm_hidden_dim, config.action_num_heads));
  ln3 = register_module("ln3", MakeLayerNorm(d));
  mlp = register_module("mlp", Mlp(d, config.action_mlp_dim, d));
}

ActionExpertImpl::ActionExpertImpl(const ModelConfig& config)
    : reader_index_(config.action_layers, -1),
      hidden_dim_(config.action_hidden_dim),
      flow_steps_(config.flow_steps) {
  const int64_t d = config.action_hidden_dim;
  in_proj = register_module("in_proj", Linear(config.action_dim, d));
  pos_embed =
      register_parameter("pos_embed", torch::zeros({config.action_horizon, d}));
  time_mlp = register_module("time_mlp", Mlp(d, d, d));
  state_proj = register_module("state_proj", Linear(config.state_dim, d));
  blocks = register_module("blocks", torch::nn::ModuleList());
  for (int i = 0; i < config.action_layers; ++i) {
    blocks->push_back(ActionBlock(config));
  }
  final_norm = register_module("final_norm", MakeLayerNorm(d));
  out_proj = register_module("out_proj", Linear(d, config.action_dim));
  for (size_t i = 0; i < config.reader_blocks.size(); ++i) {
    reader_index_[config.reader_blocks[i]] = static_cast<int>(i);
  }
}

torch::Tensor ActionExpertImpl::TimeEmbeddings(
    const std::vector<double>& taus,
    const torch::TensorOptions& options) const {
  const int64_t half = hidden_dim_ / 2;
  const int64_t rows = static_cast<int64_t>(taus.size());
  const torch::Tensor fraction =
      at::arange(half, options) / double(std::max<int64_t>(half - 1, 1));
  const torch::Tensor period =
      kMinPeriod * at::pow(kMaxPeriod / kMinPeriod, fraction);
  std::vector<float> two_pi_tau;
  for (double tau : taus) two_pi_tau.push_back(float(2.0 * M_PI * tau));
  const torch::Tensor angle = torch::tensor(two_pi_tau, options).unsqueeze(1) /
                              period.unsqueeze(0);  // (rows, half)
  torch::Tensor emb = at::cat({angle.sin(), angle.cos()}, 1);
  if (emb.size(1) < hidden_dim_) {  // odd width: pad one zero
    emb = at::cat({emb, at::zeros({rows, 1}, options)}, 1);
  }
  return emb;
}

ActionPrefix ActionExpertImpl::Prepare(const torch::Tensor& vlm_hidden,
                                       const torch::Tensor& key_bias,
                                       const torch::Tensor& state,
                                       ReaderPrefix reader, bool clean_tokens) {
  ActionPrefix prefix;
  for (const auto& block : *blocks) {
    prefix.cross_kv.push_back(
        block->as<ActionBlockImpl>()->cross_attn->ProjectKeyValue(vlm_hidden));
  }
  prefix.key_bias = key_bias;
  prefix.token_condition = pos_embed + state_proj(state).unsqueeze(1);
  std::vector<double> taus;
  for (int k = 0; k < flow_steps_; ++k) taus.push_back(double(k) / flow_steps_);
  prefix.time_condition = time_mlp(TimeEmbeddings(taus, vlm_hidden.options()));
  if (clean_tokens) {
    // Its own (1, d) pass: batching it with the N step times would change
    // the GEMM those run in, and so their last bits.
    prefix.clean_time_condition =
        time_mlp(TimeEmbeddings({1.0}, vlm_hidden.options()))[0];
  }
  prefix.reader = std::move(reader);
  return prefix;
}

ActionPrefix SelectPrefixRows(const ActionPrefix& prefix,
                              const torch::Tensor& rows) {
  const auto select = [&rows](const torch::Tensor& t) {
    return t.defined() ? t.index_select(0, rows) : t;
  };
  const auto select_kv = [&](const std::vector<KeyValue>& kv) {
    std::vector<KeyValue> out;
    for (const KeyValue& one : kv) {
      out.push_back({select(one.key), select(one.value)});
    }
    return out;
  };
  ActionPrefix out;
  out.cross_kv = select_kv(prefix.cross_kv);
  out.key_bias = select(prefix.key_bias);
  out.token_condition = select(prefix.token_condition);
  out.time_condition = prefix.time_condition;  // per step, not per row
  out.clean_time_condition = prefix.clean_time_condition;
  out.reader.block_kv = select_kv(prefix.reader.block_kv);
  out.reader.gate = select(prefix.reader.gate);
  return out;
}

torch::Tensor ActionExpertImpl::Velocity(const torch::Tensor& x, int step,
                                         const ActionPrefix& prefix,
                                         GeometryReaderImpl& reader,
                                         const torch::Tensor& clean_tokens) {
  // Recorded for backward, h is saved by the layer norms that read it: add
  // out of place then (the same sums).
  const bool recorded = x.requires_grad();
  const auto add = [recorded](torch::Tensor& h, const torch::Tensor& delta) {
    h = recorded ? h + delta : h.add_(delta);
  };
  torch::Tensor time = prefix.time_condition[step];
  if (clean_tokens.defined()) {
    // (B, H_A, d_a); where no token is clean, the values of time_condition
    // [step], so the sums below are today's bit for bit.
    time =
        at::where(clean_tokens.unsqueeze(2), prefix.clean_time_condition, time);
  }
  torch::Tensor h = in_proj(x);
  add(h, prefix.token_condition);
  add(h, time);
  for (size_t b = 0; b < blocks->size(); ++b) {
    auto* block = blocks[b]->as<ActionBlockImpl>();
    add(h, block->self_attn->SelfAttend(block->ln1(h), torch::Tensor()));
    add(h, block->cross_attn->Attend(block->ln2(h), prefix.cross_kv[b],
                                     prefix.key_bias));
    if (reader_index_[b] >= 0) {
      add(h, reader.Update(reader_index_[b], h, prefix.reader));
    }
    add(h, block->mlp(block->ln3(h)));
  }
  return out_proj(final_norm(h));
}

}  // namespace gcvla
